"""Physical parameters of the motor-shaft-gear-load drive train (paper, Table 1).

Symbols follow the paper: ``J_m``, ``J_l`` inertias of motor and load; ``b_m``,
``b_l`` their viscous friction; ``c``, ``b`` shaft stiffness and damping;
``alpha`` half the backlash gap 2*alpha.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

from .validation import ConfigError, check_keys, check_real, load_yaml

#: tau, the sampling period of every controller and node of the stack (paper, sec. 4.3).
SAMPLE_PERIOD = 250e-6
#: the shortest sampling period accepted (a 1 MHz loop): every stamp is k whole nanoseconds
MIN_PERIOD = 1e-6


@dataclass(frozen=True)
class PlantParams:
    """Table 1 of the paper, validated on construction.

    Raises ConfigError naming the field and its allowed range for a
    non-physical value (non-positive inertia, stiffness, shaft damping or
    gap; negative friction; NaN; wrong type).
    """

    J_m: float = 1e-3        #: motor inertia [kg m^2]
    J_l: float = 4e-3        #: load inertia [kg m^2]
    b_m: float = 1e-4        #: motor viscous friction [N m s/rad]
    b_l: float = 2e-4        #: load viscous friction [N m s/rad]
    c: float = 2.0213e4      #: shaft stiffness [N m/rad]
    b: float = 8.042e-1      #: shaft damping [N m s/rad]; > 0, since c/b enters eq. 6
    alpha: float = 8.7e-3    #: half backlash gap [rad]

    _RANGES = {
        "J_m": dict(gt=0.0, unit="kg m^2"), "J_l": dict(gt=0.0, unit="kg m^2"),
        "b_m": dict(ge=0.0, unit="N m s/rad"), "b_l": dict(ge=0.0, unit="N m s/rad"),
        "c": dict(gt=0.0, unit="N m/rad"), "b": dict(gt=0.0, unit="N m s/rad"),
        "alpha": dict(gt=0.0, lt=3.14159, unit="rad"),
    }

    def __post_init__(self) -> None:
        for name, rng in self._RANGES.items():
            object.__setattr__(self, name, check_real("PlantParams", name, getattr(self, name), **rng))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "PlantParams":
        """Table 1 overridden by the fields in ``data``; unknown keys are refused."""
        if data is None:
            return cls()
        check_keys("PlantParams", data, cls)
        return cls(**dict(data))

    @classmethod
    def from_yaml(cls, path: str | Path) -> "PlantParams":
        """Load from a YAML mapping (optionally under a top-level ``plant:`` key)."""
        data = load_yaml(path, "PlantParams")
        if isinstance(data, Mapping) and set(data) == {"plant"}:
            data = data["plant"]
        if data is not None and not isinstance(data, Mapping):
            raise ConfigError(f"PlantParams: {path} must hold a mapping of fields")
        return cls.from_dict(data)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

"""Discrete PI speed controller, the paper's baseline (sec. 5).

``u_k = K_p e_k + K_i tau sum_{j<=k} e_j`` with ``e = w_ref - w_l`` (paper, sec. 5),
clamped to ``[u_clamp_min, u_clamp_max]`` with a selectable anti-windup.
Parameter names follow control_toolbox's PID (``p``, ``i``, ``u_clamp_max``,
``u_clamp_min``, ``antiwindup_strategy``, ``tracking_time_constant``).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Mapping

from backlash_plant.validation import (ConfigError, check_choice, check_keys, check_real,
                                       load_yaml)

ANTIWINDUP = ("conditional", "back_calculation", "none")


@dataclass(frozen=True)
class PIParams:
    """PI gains and limits; defaults are the paper's K_p = 2.5, K_i = 75, clipped at +-10 N m.

    ``antiwindup_strategy``: "conditional" (integrate only while not pushing
    further into saturation; default), "back_calculation" (integrator driven
    back by ``(u_sat - u)/tracking_time_constant``; 0 means p/i), or "none".
    ``u_clamp_max = inf, u_clamp_min = -inf`` is the unsaturated form as printed.
    """

    p: float = 2.5
    i: float = 75.0
    u_clamp_max: float = 10.0
    u_clamp_min: float = -10.0
    antiwindup_strategy: str = "conditional"
    tracking_time_constant: float = 0.0

    def __post_init__(self):
        o = "PIParams"
        object.__setattr__(self, "p", check_real(o, "p", self.p, ge=0.0, unit="N m s/rad"))
        object.__setattr__(self, "i", check_real(o, "i", self.i, ge=0.0, unit="N m/rad"))
        for name in ("u_clamp_max", "u_clamp_min"):
            v = getattr(self, name)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isinf(v):
                object.__setattr__(self, name, float(v))
            else:
                object.__setattr__(self, name, check_real(o, name, v, unit="N m"))
        if not self.u_clamp_min < self.u_clamp_max:
            raise ConfigError(f"{o}.u_clamp_min = {self.u_clamp_min!r}: must be < u_clamp_max = "
                              f"{self.u_clamp_max!r}")
        check_choice(o, "antiwindup_strategy", self.antiwindup_strategy, ANTIWINDUP)
        object.__setattr__(self, "tracking_time_constant",
                           check_real(o, "tracking_time_constant", self.tracking_time_constant,
                                      ge=0.0, unit="s"))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "PIParams":
        if data is None:
            return cls()
        check_keys("PIParams", data, cls)
        return cls(**dict(data))

    @classmethod
    def from_yaml(cls, path: str | Path) -> "PIParams":
        data = load_yaml(path, "PIParams")
        if isinstance(data, Mapping) and set(data) == {"pi"}:
            data = data["pi"]
        return cls.from_dict(data)

    def unsaturated(self) -> "PIParams":
        """The form as printed in the paper: no clamp, hence no anti-windup."""
        return replace(self, u_clamp_max=math.inf, u_clamp_min=-math.inf, antiwindup_strategy="none")

    def to_dict(self) -> dict:
        return asdict(self)


class PIInfo:
    __slots__ = ("mode", "mode_code", "fallback", "saturated")

    def __init__(self):
        self.mode = "pi"
        self.mode_code = 0
        self.fallback = False
        self.saturated = False


class PIController:
    """Controller interface of docs/INTERFACES.md around the discrete PI of sec. 5."""

    def __init__(self, params: PIParams | None = None):
        self.params = params if params is not None else PIParams()
        self.info = PIInfo()
        self.fallback_count = 0
        self.reset()

    def reset(self, u_prev: float = 0.0) -> None:
        """Clear the memory; the integrator holds ``u_prev`` so that u = u_prev at zero error."""
        u_prev = float(u_prev)
        if not math.isfinite(u_prev):
            raise ValueError(f"u_prev = {u_prev!r}: must be finite [N m]")
        self.integral = u_prev
        self.fallback_count = 0

    def update(self, time: float, period: float, w_m: float, w_l: float, dtheta: float,
               w_ref: float, T_l: float) -> float:
        """One sample: return T_m [N m]. Only ``w_l`` and ``w_ref`` are used."""
        if not (period > 0.0 and math.isfinite(period)):
            raise ValueError(f"period = {period!r}: must be a finite time > 0 s")
        if not (math.isfinite(w_l) and math.isfinite(w_ref)):
            raise ValueError(f"w_l = {w_l!r}, w_ref = {w_ref!r}: must be finite [rad/s]")
        q = self.params
        e = w_ref - w_l
        integral = self.integral + q.i * period * e
        u = q.p * e + integral
        hi, lo = q.u_clamp_max, q.u_clamp_min
        u_sat = hi if u > hi else lo if u < lo else u
        strategy = q.antiwindup_strategy
        if strategy == "conditional":
            if (u > hi and e > 0.0) or (u < lo and e < 0.0):
                integral = self.integral
                u = q.p * e + integral
                u_sat = hi if u > hi else lo if u < lo else u
        elif strategy == "back_calculation" and u_sat != u:
            t_t = q.tracking_time_constant or (q.p / q.i if q.i > 0 else math.inf)
            integral += period / t_t * (u_sat - u)
        self.integral = integral
        self.info.saturated = u_sat != u
        return u_sat


#: named PI variants (``--config`` of the CLI when ``--controller pi``)
PI_CONFIGS = ("conditional", "back_calculation", "none", "unsaturated")


def pi_params_for(config: str | None, base: PIParams | None = None) -> PIParams:
    """``base`` (default PIParams()) with the anti-windup variant ``config``.

    ``unsaturated`` is the form as printed (no clamp); the others clamp at the
    base's limits with that anti-windup strategy; None keeps ``base``.
    """
    base = base if base is not None else PIParams()
    if config is None:
        return base
    check_choice("pi", "config", config, PI_CONFIGS)
    if config == "unsaturated":
        return base.unsaturated()
    return replace(base, antiwindup_strategy=config)

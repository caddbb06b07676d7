"""Scenario files: initial condition, reference and load-torque profiles, duration,
plant and controller configuration (``scenarios/*.yaml``).

A malformed file is refused by ``Scenario.from_yaml`` before anything runs, with
the field and the reason. Profile changes must land on sample instants.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .pi_params import PIParams
from .plant_params import MIN_PERIOD, SAMPLE_PERIOD, PlantParams
from .sensing_params import EstimatorParams, SensorParams
from .steady_state import steady_state
from .validation import ConfigError, check_choice, check_int, check_real, load_yaml

_TOP_KEYS = {"name", "description", "duration", "period", "initial", "reference",
             "load_torque", "plant", "controller_model", "mpc", "pi", "control_delay", "sensors",
             "estimator"}
#: the largest computational delay a scenario may ask for [samples]
MAX_CONTROL_DELAY = 100
#: the longest run (duration), and the latest breakpoint of a profile [s]
MAX_DURATION = 3600.0
_INITIAL_TYPES = ("rest", "steady", "state")


@dataclass(frozen=True)
class Profile:
    """Piecewise profile: at each breakpoint ``t`` the value ``value`` starts, and is held
    (``interp: step``, default) or ramps linearly to the next breakpoint's value
    (``interp: linear``)."""

    name: str
    times: tuple            # breakpoint times [s], strictly increasing, first 0
    values: tuple
    interps: tuple          # "step" | "linear" per breakpoint

    @classmethod
    def from_list(cls, name: str, data: Any, period: float) -> "Profile":
        if not isinstance(data, list) or not data:
            raise ConfigError(f"scenario.{name}: must be a non-empty list of {{t, value}} breakpoints")
        times, values, interps = [], [], []
        for i, item in enumerate(data):
            where = f"scenario.{name}[{i}]"
            if not isinstance(item, Mapping):
                raise ConfigError(f"{where}: must be a mapping with keys t, value (and optional interp)")
            unknown = set(item) - {"t", "value", "interp"}
            if unknown:
                raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: interp, t, value")
            if "t" not in item or "value" not in item:
                raise ConfigError(f"{where}: needs both t [s] and value")
            t = check_real(where, "t", item["t"], ge=0.0, le=MAX_DURATION, unit="s")
            v = check_real(where, "value", item["value"])
            interp = check_choice(where, "interp", item.get("interp", "step"), ("step", "linear"))
            k = t / period
            if abs(k - round(k)) > 1e-6:
                raise ConfigError(f"{where}.t = {t!r}: must lie on a sample instant "
                                  f"(a multiple of period = {period!r} s)")
            if i == 0 and t != 0.0:
                raise ConfigError(f"{where}.t = {t!r}: the first breakpoint must be at t = 0")
            if i > 0 and not t > times[-1]:
                raise ConfigError(f"{where}.t = {t!r}: must be > the previous breakpoint ({times[-1]!r})")
            times.append(t)
            values.append(v)
            interps.append(interp)
        if interps[-1] == "linear":
            raise ConfigError(f"scenario.{name}[{len(data) - 1}].interp = 'linear': the last "
                              f"breakpoint has no successor to ramp to; use step")
        return cls(name, tuple(times), tuple(values), tuple(interps))

    def sample(self, n: int, period: float) -> np.ndarray:
        """Values at sample instants k*period, k = 0..n-1."""
        ks = np.round(np.array(self.times) / period).astype(np.int64)
        out = np.empty(n)
        for j, k0 in enumerate(ks):
            k1 = ks[j + 1] if j + 1 < len(ks) else n
            if k0 >= n:
                break
            idx = np.arange(k0, min(k1, n))
            if self.interps[j] == "linear":
                frac = (idx - k0) / float(k1 - k0)
                out[idx] = self.values[j] + frac * (self.values[j + 1] - self.values[j])
            else:
                out[idx] = self.values[j]
        return out

    def change_times(self) -> list[float]:
        """Breakpoint times after t = 0 (where a step or a ramp begins)."""
        return list(self.times[1:])


@dataclass(frozen=True)
class Initial:
    """Initial condition: at rest mid-gap, steady state on a flank, or an explicit state."""

    type: str = "rest"
    speed: float = 0.0
    load_torque: float = 0.0
    flank: int | None = None
    x0: tuple | None = None
    u_prev: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    duration: float
    period: float
    initial: Initial
    reference: Profile
    load_torque: Profile
    plant: PlantParams = field(default_factory=PlantParams)
    mpc: Mapping = field(default_factory=dict)      # {config:, solver:} defaults for the CLI
    pi: PIParams = field(default_factory=PIParams)
    description: str = ""
    source: str = ""
    #: the model the controllers are designed with (PlantParams overrides of Table 1, like
    #: ``plant``); None: the simulated ``plant`` itself (no model mismatch)
    controller_model: PlantParams | None = None
    #: N samples of computational delay: the command computed from sample k acts over
    #: [t_{k+N}, t_{k+N+1}) (0: the paper's idealisation, u_k acts from t_k)
    control_delay: int = 0
    #: what the drive measures (default: ideal sensors, the exact state) and the estimator in front
    #: of the controllers (default: none with ideal sensors, switched_kf with encoders)
    sensors: SensorParams = field(default_factory=SensorParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)

    @property
    def design_model(self) -> PlantParams:
        """The PlantParams the controllers design with: ``controller_model``, else ``plant``."""
        return self.plant if self.controller_model is None else self.controller_model

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.period))

    @property
    def period_ns(self) -> int:
        return int(round(self.period * 1e9))

    def reference_samples(self) -> np.ndarray:
        """w_ref at samples 0..n_steps (rad/s)."""
        return self.reference.sample(self.n_steps + 1, self.period)

    def load_torque_samples(self) -> np.ndarray:
        """T_l at samples 0..n_steps (N m)."""
        return self.load_torque.sample(self.n_steps + 1, self.period)

    def initial_state(self):
        """(x0, u_init): the plant state and the torque holding it (controller memory)."""
        ini = self.initial
        if ini.type == "rest":
            return np.zeros(5), 0.0
        if ini.type == "steady":
            x0, T_m = steady_state(self.plant, ini.speed, ini.load_torque, ini.flank)
            return np.asarray(x0, dtype=float), float(T_m)
        return np.asarray(ini.x0, dtype=float), float(ini.u_prev)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "Scenario":
        data = load_yaml(path, f"scenario {path}")
        sc = cls.from_dict(data, source=str(path))
        return sc

    @classmethod
    def from_dict(cls, data: Any, source: str = "") -> "Scenario":
        if not isinstance(data, Mapping):
            raise ConfigError("scenario: must be a mapping with keys " + ", ".join(sorted(_TOP_KEYS)))
        unknown = sorted(set(data) - _TOP_KEYS)
        if unknown:
            raise ConfigError(f"scenario: unknown key(s) {unknown}; allowed: {', '.join(sorted(_TOP_KEYS))}")
        for key in ("name", "duration", "reference", "load_torque"):
            if key not in data:
                raise ConfigError(f"scenario.{key}: required")
        name = data["name"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"scenario.name = {name!r}: must be a non-empty string")
        period = check_real("scenario", "period", data.get("period", SAMPLE_PERIOD), ge=MIN_PERIOD, le=1.0, unit="s")
        duration = check_real("scenario", "duration", data["duration"], gt=0.0, le=MAX_DURATION, unit="s")
        if abs(duration / period - round(duration / period)) > 1e-6:
            raise ConfigError(f"scenario.duration = {duration!r}: must be a multiple of period = {period!r} s")
        plant = PlantParams.from_dict(_mapping(data.get("plant"), "plant"))
        model = None
        if "controller_model" in data:
            raw = data["controller_model"]
            if raw is not None and not isinstance(raw, Mapping):
                raise ConfigError(f"scenario.controller_model: must be a mapping of PlantParams "
                                  f"overrides of Table 1, got {type(raw).__name__}")
            try:
                model = PlantParams.from_dict(raw or {})
            except ConfigError as exc:
                raise ConfigError(f"scenario.controller_model: {exc}") from None
        pi = PIParams.from_dict(_mapping(data.get("pi"), "pi"))
        mpc = _mapping(data.get("mpc"), "mpc") or {}
        for k in mpc:
            if k not in ("config", "solver"):
                raise ConfigError(f"scenario.mpc: unknown key {k!r}; allowed: config, solver")
            if not isinstance(mpc[k], str):
                raise ConfigError(f"scenario.mpc.{k} = {mpc[k]!r}: must be a string")
        initial = _initial(data.get("initial", {"type": "rest"}), plant)
        sensors = SensorParams.from_dict(data.get("sensors"))
        estimator = EstimatorParams.from_dict(data.get("estimator"), sensors)
        sc = cls(name=name, duration=duration, period=period, initial=initial,
                 reference=Profile.from_list("reference", data["reference"], period),
                 load_torque=Profile.from_list("load_torque", data["load_torque"], period),
                 plant=plant, mpc=dict(mpc), pi=pi,
                 description=str(data.get("description", "")), source=source,
                 controller_model=model,
                 control_delay=check_int("scenario", "control_delay", data.get("control_delay", 0),
                                         ge=0, le=MAX_CONTROL_DELAY),
                 sensors=sensors, estimator=estimator)
        sc.initial_state()   # a steady state that cannot exist is refused now
        return sc


def _mapping(value, key):
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise ConfigError(f"scenario.{key}: must be a mapping, got {type(value).__name__}")
    return value


def _initial(data, plant: PlantParams) -> Initial:
    if not isinstance(data, Mapping):
        raise ConfigError("scenario.initial: must be a mapping with a type (rest, steady or state)")
    typ = check_choice("scenario.initial", "type", data.get("type", "rest"), _INITIAL_TYPES)
    allowed = {"rest": {"type"}, "steady": {"type", "speed", "load_torque", "flank"},
               "state": {"type", "x0", "u_prev"}}[typ]
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"scenario.initial: unknown key(s) {unknown} for type {typ!r}; "
                          f"allowed: {', '.join(sorted(allowed))}")
    o = "scenario.initial"
    if typ == "steady":
        flank = data.get("flank")
        if flank is not None:
            flank = check_int(o, "flank", flank, ge=-1, le=1)
            if flank == 0:
                raise ConfigError(f"{o}.flank = 0: must be +1 or -1 (or omitted)")
        return Initial(type=typ, speed=check_real(o, "speed", data.get("speed", 0.0), ge=-1e4, le=1e4, unit="rad/s"),
                       load_torque=check_real(o, "load_torque", data.get("load_torque", 0.0), unit="N m"),
                       flank=flank)
    if typ == "state":
        x0 = data.get("x0")
        if (not isinstance(x0, list) or len(x0) != 5):
            raise ConfigError(f"{o}.x0 = {x0!r}: must be a list of 5 numbers [w_m, w_l, th_m, th_l, th_b]")
        vals = tuple(check_real(o, f"x0[{i}]", v) for i, v in enumerate(x0))
        if abs(vals[4]) > plant.alpha:
            raise ConfigError(f"{o}.x0[4] = {vals[4]!r}: th_b must lie in [-alpha, alpha] = "
                              f"[{-plant.alpha:g}, {plant.alpha:g}] rad")
        return Initial(type=typ, x0=vals, u_prev=check_real(o, "u_prev", data.get("u_prev", 0.0), unit="N m"))
    return Initial(type=typ)


def load_scenario(path: str | Path) -> Scenario:
    """``Scenario.from_yaml``; also accepts a bare name of a file in ``scenarios/``."""
    p = Path(path)
    if not p.exists() and not p.suffix:
        cand = Path(__file__).resolve().parents[3] / "scenarios" / f"{p.name}.yaml"
        if cand.exists():
            p = cand
    if not p.exists():
        raise ConfigError(f"scenario {path}: no such file")
    return Scenario.from_yaml(p)

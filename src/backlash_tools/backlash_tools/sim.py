"""Offline closed-loop simulator: the plant and a controller at the sampling rate, no ROS.

The loop follows the sampling convention of docs/INTERFACES.md exactly, so a run
through the ROS nodes in lockstep gives the same numbers at every sample.

With a sensor model (scenario ``sensors``) the controller sees only what the encoders measure,
through the scenario's estimator (``backlash_plant.estimation``); the plant state ``x`` stays the
ground truth of every metric, and the result also carries the measured and estimated signals.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from backlash_plant import BacklashPlant
from backlash_plant.estimation import EstimatedController, make_estimator
from backlash_plant.sensors import Encoders
from backlash_mpc import SwitchedMPC
from backlash_pi import PIController

from .metrics import Trace
from backlash_common.scenario import Scenario

CONTROLLERS = ("mpc", "pi")


def check_delay(n) -> int:
    """A computational delay in samples: an integer >= 0."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"control_delay = {n!r}: must be an integer >= 0 (samples)")
    return int(n)


def scenario_delay(scenario: Scenario) -> int:
    return int(getattr(scenario, "control_delay", 0) or 0)


def make_controller(scenario: Scenario, controller: str, config: str | None = None,
                    solver: str | None = None, control_delay: int | None = None,
                    compensate_delay: bool = True, plan_horizon: int = 0):
    """The core controller for ``scenario``: ``"mpc"`` (``SwitchedMPC.from_scenario``) or ``"pi"``
    (``PIController.from_scenario``). ``control_delay`` (default: the scenario's) makes the MPC
    compensate that delay (unless ``compensate_delay`` is False); the PI uses the delayed command
    as is. ``plan_horizon``: the MPC's closed-loop plan (``SwitchedMPC.plan``)."""
    if controller == "pi":
        if solver is not None:
            raise ValueError("--solver applies to the MPC only")
        if plan_horizon:
            raise ValueError("a closed-loop plan (plan_horizon) is the MPC's only")
        return PIController.from_scenario(scenario, config)
    if controller == "mpc":
        N = scenario_delay(scenario) if control_delay is None else check_delay(control_delay)
        return SwitchedMPC.from_scenario(scenario, config, solver, control_delay=N,
                                         compensate_delay=compensate_delay, plan_horizon=plan_horizon)
    raise ValueError(f"controller = {controller!r}: must be one of {', '.join(CONTROLLERS)}")


@dataclass
class SimResult:
    """Every sample of a run: index k = 0..n for states, k = 0..n-1 for control steps."""

    scenario: Scenario
    label: str
    t_ns: np.ndarray          # (n+1,) sample stamps
    x: np.ndarray             # (n+1, 5) plant state [w_m, w_l, th_m, th_l, th_b]
    gear_mode: np.ndarray     # (n+1,) plant mode code
    gear_torque: np.ndarray   # (n+1,)
    T_m: np.ndarray           # (n,) torque the plant held over [t_k, t_k+1] (= T_cmd[k - N], u_init before)
    T_l: np.ndarray           # (n+1,) T_l(t_k)
    w_ref: np.ndarray         # (n+1,) w_ref(t_k)
    ctrl_mode: np.ndarray     # (n,)
    fallback: np.ndarray      # (n,) bool
    compute_time: np.ndarray  # (n,) s
    events: list              # GearEvent
    event_step: list          # index k of the step [t_k, t_k+1] each event fell in
    u_init: float = 0.0
    T_cmd: np.ndarray | None = None   # (n,) command computed from sample k (= T_m with no delay)
    control_delay: int = 0
    wall_time: float = 0.0
    extra: dict = field(default_factory=dict)
    #: with a sensor model: (n+1, 4) [th_m, th_l, w_m, w_l] as the sensors publish them at each
    #: sample (NaN where a joint is not measured); None with ideal sensors
    measured: np.ndarray | None = None
    #: with a sensor model: (n, 3) [w_m, w_l, dtheta] the controller was given at sample k
    #: (the estimate, or the raw measurement with ``estimator: none``); None with ideal sensors
    estimated: np.ndarray | None = None
    #: with a sensor model: (n, 4) the same estimate in joint_states' layout [th_m, th_l, w_m, w_l]
    #: (th_l = th_m - dtheta): what ``estimated_joint_states`` carries
    estimated_joints: np.ndarray | None = None

    def estimation_error(self) -> dict | None:
        """RMS and largest |error| of what the controller was given against the exact plant, per
        signal (``w_m``, ``w_l`` [rad/s], ``dtheta`` [rad]); None with ideal sensors."""
        if self.estimated is None:
            return None
        n = len(self.estimated)
        x = self.x[:n]
        truth = np.column_stack([x[:, 0], x[:, 1], x[:, 2] - x[:, 3]])
        err = self.estimated - truth
        out = {}
        for j, name in enumerate(("w_m", "w_l", "dtheta")):
            e = err[:, j]
            out[name] = {"rms": float(np.sqrt(np.mean(e ** 2))), "max": float(np.max(np.abs(e)))}
        return out

    def trace(self) -> Trace:
        x = self.x
        T_m = np.append(self.T_m, np.nan)
        return Trace(t=self.t_ns * 1e-9, w_m=x[:, 0], w_l=x[:, 1], dtheta=x[:, 2] - x[:, 3],
                     T_m=T_m, T_l=self.T_l, w_ref=self.w_ref,
                     events=[{"time": e.time, "kind": e.kind, "flank": e.flank,
                              "relative_speed": e.relative_speed} for e in self.events],
                     fallback=self.fallback, initial_mode=int(self.gear_mode[0]),
                     breakpoints=self.scenario.reference.change_times() + self.scenario.load_torque.change_times(),
                     load_steps=self.scenario.load_torque.change_times(),
                     period=self.scenario.period, label=self.label)


def simulate(scenario: Scenario, controller: str = "mpc", config: str | None = None,
             solver: str | None = None, ctrl=None, control_delay: int | None = None) -> SimResult:
    """Run ``scenario`` in closed loop with the named controller (or a given ``ctrl``).

    ``control_delay`` N (default: the scenario's): the command computed from sample k acts over
    [t_{k+N}, t_{k+N+1}); the initial torque acts until then (docs/INTERFACES.md).

    With a sensor model the controller (``ctrl`` or the named one) runs behind the scenario's
    estimator (an ``EstimatedController`` given as ``ctrl`` is used as it is).
    """
    N = scenario_delay(scenario) if control_delay is None else check_delay(control_delay)
    ctrl = ctrl if ctrl is not None else make_controller(scenario, controller, config, solver,
                                                         control_delay=N)
    if not scenario.sensors.ideal:
        front = ctrl if isinstance(ctrl, EstimatedController) else EstimatedController(ctrl, make_estimator(scenario))
        return _closed_loop(scenario, controller, config, front, N, Encoders(scenario.sensors, scenario.period))
    if isinstance(ctrl, EstimatedController):
        raise ValueError("an EstimatedController needs a scenario with a sensor model (scenario.sensors)")
    return _closed_loop(scenario, controller, config, ctrl, N, None)


def _closed_loop(scenario: Scenario, controller: str, config, ctrl, N: int, sensors) -> SimResult:
    """The loop of ``simulate``; with ``sensors`` (Encoders) ``ctrl`` is an EstimatedController.

    With encoders, at sample k the sensors measure x_k; the estimator gets those angles (and the
    M-method speeds) and the torques that acted over [t_{k-1}, t_k] (at k = 0: the initial torque
    and T_l(0), as joint_states' effort of sample 0).

    Per-step results go to lists made here (a list store costs a quarter of an array store) and
    the state straight into X's rows (``step(out=)``); the arrays are made once after the loop.
    """
    n = scenario.n_steps
    period = scenario.period
    x0, u_init = scenario.initial_state()
    plant = BacklashPlant(scenario.plant, x0)
    ctrl.reset(u_init)
    w_ref = scenario.reference_samples()
    T_l = scenario.load_torque_samples()
    sensed = sensors is not None
    X = np.empty((n + 1, 5))
    Yl, El, EJl = ([None] * (n + 1), [None] * n, [None] * n) if sensed else (None, None, None)
    gm = [0] * (n + 1)
    gt = [0.0] * (n + 1)
    tm = [0.0] * n
    tc = [0.0] * n if N else tm
    cm = [0] * n
    fbl = [False] * n
    ct = [0.0] * n
    wr = w_ref.tolist()
    tl = T_l.tolist()
    event_step = []
    X[0] = plant.state
    gm[0] = plant.mode_code
    gt[0] = plant.gear_torque
    update, step = (ctrl.step if sensed else ctrl.update), plant.step
    measure = sensors.measure if sensed else None
    x0, x1, x2, x3, _ = X[0].tolist()
    n_ev = len(plant.events)
    clock = time.perf_counter
    t_start = clock()
    for k in range(n):
        if sensed:
            y = Yl[k] = measure(x2, x3)
            Tm_prev = u_init if k == 0 else tm[k - 1]
            Tl_prev = tl[0] if k == 0 else tl[k - 1]
            t0 = clock()
            u = update(k * period, period, y[0], y[1], y[2], y[3], Tm_prev, Tl_prev, wr[k], tl[k])
            ct[k] = clock() - t0
            El[k] = ctrl.estimate
            EJl[k] = ctrl.joints
        else:
            t0 = clock()
            u = update(k * period, period, x0, x1, x2 - x3, wr[k], tl[k])
            ct[k] = clock() - t0
        info = ctrl.info
        cm[k] = info.mode_code
        fbl[k] = info.fallback
        if N:
            tc[k] = u
            u = tc[k - N] if k >= N else u_init
        tm[k] = u
        x0, x1, x2, x3, _ = step(u, tl[k], period, X[k + 1]).tolist()
        if len(plant.events) != n_ev:
            event_step.extend([k] * (len(plant.events) - n_ev))
            n_ev = len(plant.events)
        gm[k + 1] = plant.mode_code
        gt[k + 1] = plant.gear_torque
    sensed_arrays = {}
    if sensed:
        Yl[n] = measure(x2, x3)
        sensed_arrays = dict(measured=np.array(Yl, dtype=float).reshape(n + 1, 4),
                             estimated=np.array(El, dtype=float).reshape(n, 3),
                             estimated_joints=np.array(EJl, dtype=float).reshape(n, 4))
    T_m = np.array(tm, dtype=float)
    T_cmd = np.array(tc, dtype=float) if N else T_m
    gmode, gtorque = np.array(gm, dtype=np.int8), np.array(gt, dtype=float)
    cmode, fb, ctime = np.array(cm, dtype=np.int8), np.array(fbl, dtype=bool), np.array(ct, dtype=float)
    wall = clock() - t_start
    label = controller if config is None else f"{controller}:{config}"
    return SimResult(scenario=scenario, label=label, t_ns=np.arange(n + 1, dtype=np.int64) * scenario.period_ns,
                     x=X, gear_mode=gmode, gear_torque=gtorque, T_m=T_m, T_l=T_l, w_ref=w_ref,
                     ctrl_mode=cmode, fallback=fb, compute_time=ctime, events=list(plant.events),
                     event_step=event_step, u_init=u_init, wall_time=wall, T_cmd=T_cmd, control_delay=N,
                     **sensed_arrays)

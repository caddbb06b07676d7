"""Closed loop of the paper's benchmark (sec. 5) for verifying the MPC core.

A minimal loop, for this package's tests, benchmark and region report; the stack's
simulator and full metrics live in backlash_tools. Scenario (DECISIONS.md): w_ref =
-100 rad/s from t = 0, +100 from k = 300; T_l = -9 N m from k = 800; 4 kHz; 0.4 s;
start at rest mid-gap. At sample k the controller reads x_k, w_ref(t_k), T_l(t_k); the
plant holds u_k and T_l(t_k) over [t_k, t_k+1] (docs/INTERFACES.md).

Gear metrics from the exact event log: an impact's speed is |w_m - w_l| at the event;
a rebound is an impact on the flank the gear left (release) less than 5 ms earlier; a
same-flank impact after a longer separation is a re-engagement; an impact on the other
flank is a traversal.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backlash_plant import BacklashPlant, SAMPLE_PERIOD

K_REVERSAL = 300
K_LOAD = 800
STEPS = 1600
REBOUND_WINDOW = 5e-3


def paper_reference(k: int) -> tuple[float, float]:
    """(w_ref, T_l) at sample k of the paper's benchmark."""
    return (-100.0 if k < K_REVERSAL else 100.0), (-9.0 if k >= K_LOAD else 0.0)


@dataclass
class ClosedLoop:
    t: np.ndarray
    x: np.ndarray            #: plant state [w_m, w_l, th_m, th_l, th_b] at each sample
    u: np.ndarray            #: torque applied over [t_k, t_k+1]
    w_ref: np.ndarray
    T_l: np.ndarray
    mode: np.ndarray         #: controller mode code
    fallback: np.ndarray     #: bool per step
    states: list = field(default_factory=list)   #: (mode code, controller x) per step
    events: list = field(default_factory=list)


def simulate(ctrl, steps: int = STEPS, tau: float = SAMPLE_PERIOD, x0=None, u0: float = 0.0,
             reference=paper_reference, plant_params=None, record_states: bool = False):
    """Run ``ctrl`` (controller interface) against the exact plant."""
    plant = BacklashPlant(plant_params, x0)
    ctrl.reset(u0)
    n = steps
    X = np.zeros((n + 1, 5))
    U, R, L, M, F = (np.zeros(n) for _ in range(5))
    X[0] = plant.state
    states = []
    for k in range(n):
        s = X[k]
        w_ref, T_l = reference(k)
        u = ctrl.update(k * tau, tau, s[0], s[1], plant.dtheta, w_ref, T_l)
        info = ctrl.info
        U[k], R[k], L[k], M[k], F[k] = u, w_ref, T_l, info.mode_code, info.fallback
        if record_states:
            xs = ctrl._xc if info.mode_code in (1, -1) else ctrl._xb
            states.append((info.mode_code, xs.copy()))
        X[k + 1] = plant.step(u, T_l, tau)
    return ClosedLoop(np.arange(n + 1) * tau, X, U, R, L, M.astype(int), F.astype(bool),
                      states, list(plant.events))


def gear_metrics(events) -> dict:
    """Impacts, traversals, rebounds and re-engagements with their speeds (module doc)."""
    last_release = None   # (time, flank)
    out = {"impacts": 0, "max_impact_speed": 0.0, "traversals": 0, "rebounds": 0,
           "max_rebound_speed": 0.0, "reengagements": 0, "max_reengagement_speed": 0.0,
           "impact_speeds": []}
    for ev in events:
        if ev.kind == "release":
            last_release = (ev.time, ev.flank)
            continue
        out["impacts"] += 1
        out["impact_speeds"].append(ev.relative_speed)
        out["max_impact_speed"] = max(out["max_impact_speed"], ev.relative_speed)
        if last_release is None or last_release[1] != ev.flank:
            out["traversals"] += 1
        elif ev.time - last_release[0] < REBOUND_WINDOW:
            out["rebounds"] += 1
            out["max_rebound_speed"] = max(out["max_rebound_speed"], ev.relative_speed)
        else:
            out["reengagements"] += 1
            out["max_reengagement_speed"] = max(out["max_reengagement_speed"], ev.relative_speed)
    return out


def summary(run: ClosedLoop) -> dict:
    """Gear metrics plus final tracking error, load-step dip and fallback count."""
    m = gear_metrics(run.events)
    e = run.x[1:, 1] - run.w_ref
    m["final_error"] = float(abs(run.x[-1, 1] - run.w_ref[-1]))
    m["max_abs_u"] = float(np.max(np.abs(run.u)))
    after = run.x[K_LOAD + 1:, 1] if len(run.u) > K_LOAD else np.zeros(1)
    m["load_dip"] = float(100.0 - after.min()) if len(run.u) > K_LOAD else float("nan")
    m["fallbacks"] = int(run.fallback.sum())
    m["iae"] = float(np.sum(np.abs(e)) * (run.t[1] - run.t[0]))
    m["time_in_backlash"] = float(np.sum(np.abs(run.mode) == 2) * (run.t[1] - run.t[0]))
    return m

"""Controller outages, deterministic: what a stalled controller costs the paper's claims.

On the wall clock, CPU steal (or a hog above the loop's priority) stalls the controller for a
burst; the plant then holds the last command (``CommandSchedule``: the delay contract) and the
controller, once back, computes from the newest sample and skips the rest. This emulates that
offline and exactly, without the VM's noise: the controller computes nothing for M samples of
every P (the outage windows start at sample ``phase + j P``), the plant's own
``CommandSchedule`` decides every interval's torque from the commands that exist (each on time:
the controller answers within the delay when it runs; the watchdog at the plant node's
default command_timeout), and the exact plant steps. Each (M, P) is
run at 10 phases spread over the period, since where a window falls (before a tooth contact or
not) decides the outcome.

Before the table the harness checks itself: with no outage it equals ``backlash sim
--control-delay N`` (``simulate``) to the last bit of every state.

``--plan M``: the MPC's commands carry its closed-loop plan of the next M samples
(``SwitchedMPC.plan``, the node parameter ``command_plan``), which the plant applies for a command
that never came, and the controller resumes from the plan's memory (``run``).

    .venv/bin/python bench/bench_outage.py [--scenario F] [--controller mpc,pi] [--delay N]
        [--config C] [--patterns 1/20,2/20,...] [--phases K] [--plan M] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from backlash_common.controller import Planning, Skippable  # noqa: E402
from backlash_common.scenario import load_scenario  # noqa: E402
from backlash_common.validation import ConfigError  # noqa: E402
from backlash_plant import BacklashPlant  # noqa: E402
from backlash_plant.command_schedule import CommandSchedule  # noqa: E402
from backlash_plant.plant_node import COMMAND_TIMEOUT  # noqa: E402
from backlash_tools.metrics import classify_impacts  # noqa: E402
from backlash_tools.sim import CONTROLLERS, make_controller, simulate  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: (M, P): M samples without a controller of every P; 5, 10 and 20 % in bursts of 1-8 samples
#: (8 samples = 2 ms, the bursts of bench_wall.py's hog)
PATTERNS = "1/20,1/10,1/5,2/40,2/20,2/10,4/80,4/40,4/20,8/160,8/80,8/40"


def run(sc, controller: str, delay: int, outage, config=None, plan: int = 0) -> tuple[np.ndarray, list, int]:
    """(states (n+1, 5), gear events, initial gear mode) of one run; the controller computes
    nothing at the samples ``k`` with ``outage(k)``.

    ``plan`` M > 0 (the MPC: ``SwitchedMPC(plan_horizon=M)``, ``Planning``): each command carries
    the controller's closed-loop plan of the next M samples (its law on its design model, w_ref and
    T_l held at t_k), the plant's schedule applies its entry for a command that never came, and the
    controller, back after an outage, resumes from the plan's memory (``resume``), as the nodes do.
    The PI has no plan: the plant holds."""
    n, period, period_ns = sc.n_steps, sc.period, sc.period_ns
    x0, u_init = sc.initial_state()
    plant = BacklashPlant(sc.plant, x0)
    ctrl = make_controller(sc, controller, config, control_delay=delay,
                           plan_horizon=plan if controller == "mpc" else 0)
    ctrl.reset(u_init)
    planning = isinstance(ctrl, Planning) and ctrl.plan_horizon > 0
    sched = CommandSchedule(delay, period_ns, int(round(COMMAND_TIMEOUT * 1e9)), u_init=u_init)
    w_ref, T_l = sc.reference_samples().tolist(), sc.load_torque_samples().tolist()
    X = np.empty((n + 1, 5))
    X[0] = plant.state
    mode0 = plant.mode_code
    last = -1                          # the last sample the controller computed
    for k in range(n):
        if not outage(k):
            if last >= 0 and k - last > 1:     # as the nodes do after a gap
                if planning:
                    ctrl.resume(k - last - 1)
                elif isinstance(ctrl, Skippable):
                    ctrl.skip(k - last - 1)
            x = X[k]
            u = ctrl.update(k * period, period, x[0], x[1], x[2] - x[3], w_ref[k], T_l[k])
            sched.offer(k * period_ns, u, k * period_ns, ctrl.plan() if planning else ())
            last = k
        u_k, _kind = sched.torque(k)
        plant.step(u_k, T_l[k], period, X[k + 1])
    return X, list(plant.events), mode0


def claims(events, mode0) -> tuple[int, float]:
    """(rebounds, largest impact speed [rad/s])."""
    imp = classify_impacts(events, mode0)
    return sum(1 for *_, c in imp if c == "rebound"), max((s for _, s, _ in imp), default=0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(REPO / "scenarios" / "paper_fig3.yaml"))
    ap.add_argument("--controller", default="mpc,pi")
    ap.add_argument("--delay", type=int, default=2, help="control delay N (the wall clock's default)")
    ap.add_argument("--config", default=None, help="the controller's configuration (backlash sim --config)")
    ap.add_argument("--patterns", default=PATTERNS, help="M/P,...: M samples of every P without a controller")
    ap.add_argument("--phases", type=int, default=10, help="phases per pattern, spread over P")
    ap.add_argument("--plan", type=int, default=0, help="M > 0: the plant applies the MPC's "
                    "closed-loop plan of M samples for a command that never came (run(); the PI holds)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        sc = load_scenario(a.scenario)
    except ConfigError as exc:
        print(f"bench_outage: {exc}", file=sys.stderr)
        return 2
    controllers = a.controller.split(",")
    if a.phases < 1 or a.delay < 0 or a.plan < 0 or not set(controllers) <= set(CONTROLLERS):
        print(f"bench_outage: need --phases >= 1, --delay >= 0, --plan >= 0 and --controller among "
              f"{','.join(CONTROLLERS)}", file=sys.stderr)
        return 2
    patterns = []
    for p in a.patterns.split(","):
        m, _, per = p.partition("/")
        try:
            m, per = int(m), int(per)
        except ValueError:
            m = per = 0
        if not 1 <= m < per:
            print(f"bench_outage: --patterns {p}: must be M/P with integers 1 <= M < P", file=sys.stderr)
            return 2
        patterns.append((m, per))
    rows = []
    for controller in controllers:
        X, ev, mode0 = run(sc, controller, a.delay, lambda k: False, a.config)
        ref = simulate(sc, controller, a.config, control_delay=a.delay)
        if not np.array_equal(X, ref.x):
            print(f"bench_outage: the harness differs from simulate() without outages ({controller})",
                  file=sys.stderr)
            return 1
        rb, sp = claims(ev, mode0)
        rows.append({"controller": controller, "M": 0, "P": 0, "share": 0.0, "phases": 1,
                     "held": 1 if rb == 0 and sp < 1.0 else 0, "rebounds": [rb], "max_impact": [sp]})
        for m, per in patterns:
            phases = sorted({round(i * per / a.phases) for i in range(a.phases)})
            rbs, sps = [], []
            for ph in phases:
                X, ev, mode0 = run(sc, controller, a.delay, lambda k, ph=ph: (k - ph) % per < m and k >= ph, a.config,
                                   a.plan)
                rb, sp = claims(ev, mode0)
                rbs.append(rb)
                sps.append(sp)
            rows.append({"controller": controller, "M": m, "P": per, "share": m / per, "phases": len(phases),
                         "held": sum(1 for r, s in zip(rbs, sps) if r == 0 and s < 1.0),
                         "rebounds": rbs, "max_impact": sps})
    if a.json:
        json.dump({"scenario": sc.name, "delay": a.delay, "plan": a.plan, "rows": rows}, sys.stdout)
        print()
        return 0
    print(f"{sc.name}, control delay {a.delay}" + (f", closed-loop plan of {a.plan} samples" if a.plan else "")
          + "; without outages the harness = simulate() bit for bit.")
    print("| controller | outage | share | phases with 0 rebounds and impacts < 1 rad/s | rebounds per phase | largest impact |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        what = "none" if not r["M"] else f"{r['M']} of every {r['P']} samples ({r['M'] * 0.25:g} ms)"
        print(f"| {r['controller']} | {what} | {100 * r['share']:.0f} % | {r['held']}/{r['phases']} | "
              f"{' '.join(map(str, r['rebounds']))} | {max(r['max_impact']):.2f} rad/s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

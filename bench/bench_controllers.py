"""Per-step compute time of the controllers on the states of a closed-loop run.

The paper's benchmark (scenarios/paper_fig3.yaml: sec. 5, from rest mid-gap, 0.4 s at
4 kHz) is run once by the offline simulator with the MPC (paper-tuned, DAQP) and its
measurements are recorded. Each
controller variant then replays that measurement sequence, and every ``update`` call
(switching + QP / explicit law + clipping, i.e. the whole step of the controller core)
is timed with ``perf_counter_ns``. For the MPC the variants are the solvers ``explicit``,
``daqp`` and ``osqp``; they agree to 1e-6 N m, so each replays the same states (checked).
One table, side by side, with ratios to the fastest median.

Layout: one ``bench_<controller>(measurements, repeat)`` function per controller family
returning table rows; add the PI as ``bench_pi`` in ``BENCHES``.

Run: .venv/bin/python bench/bench_controllers.py [--repeat N] [--config NAME]
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")      # before numpy (DECISIONS.md)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from pathlib import Path  # noqa: E402

from backlash_mpc import SwitchedMPC  # noqa: E402
from backlash_mpc.regions import StateRecorder  # noqa: E402
from backlash_plant import SAMPLE_PERIOD  # noqa: E402
from backlash_common.scenario import load_scenario  # noqa: E402
from backlash_tools.sim import simulate  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper_fig3.yaml"


def closed_loop_measurements(config="paper-tuned"):
    """(w_m, w_l, dtheta, w_ref, T_l) at every step of the paper's benchmark, and the torques."""
    rec = StateRecorder(SwitchedMPC(config, solver="daqp"))
    run = simulate(load_scenario(SCENARIO), "mpc", ctrl=rec)
    x = run.x[:-1]
    meas = np.column_stack([x[:, 0], x[:, 1], x[:, 2] - x[:, 3], run.w_ref[:-1], run.T_l[:-1]])
    closed_loop_measurements.states = rec.states       # (mode code, controller x) per step
    return meas, run.T_m


def _time_solves(ctrl, states, repeat):
    """Per-call times [us] of the active controller's solve(x) alone (QP or point location)."""
    by_code = ctrl._by_code
    times = []
    for _ in range(repeat):
        for code, x in states:
            s = by_code[code]
            t0 = time.perf_counter_ns()
            s.solve(x)
            times.append(time.perf_counter_ns() - t0)
    return np.array(times) * 1e-3


def _time_updates(ctrl, meas, repeat):
    """Per-call times [us] of ctrl.update over the measurement sequence, ``repeat`` passes."""
    times = []
    tau = SAMPLE_PERIOD
    u = np.zeros(len(meas))
    for _ in range(repeat):
        ctrl.reset(0.0)
        for k, (w_m, w_l, dth, w_ref, T_l) in enumerate(meas):
            t0 = time.perf_counter_ns()
            u[k] = ctrl.update(k * tau, tau, w_m, w_l, dth, w_ref, T_l)
            times.append(time.perf_counter_ns() - t0)
    return np.array(times) * 1e-3, u


def bench_mpc(meas, u_ref, repeat, mpc_config="paper-tuned", **_):
    config = mpc_config
    rows = []
    for solver in ("explicit", "daqp", "osqp"):
        ctrl = SwitchedMPC(config, solver=solver)
        _time_updates(ctrl, meas[:200], 1)                     # warm-up
        t, u = _time_updates(ctrl, meas, repeat)
        ts = _time_solves(ctrl, closed_loop_measurements.states, repeat)
        rows.append({"controller": f"mpc {config}", "variant": solver,
                     "solve_median": float(np.median(ts)), "solve_p99": float(np.percentile(ts, 99)),
                     "median": float(np.median(t)), "p99": float(np.percentile(t, 99)),
                     "max": float(t.max()), "steps": len(t),
                     "max_du_vs_daqp": float(np.max(np.abs(u - u_ref))),
                     "fallbacks": ctrl.fallback_count})      # of the last pass
    return rows


def bench_pi(meas, u_ref, repeat, **_):
    """The PI baseline on the same measurement sequence (its torques differ: not compared)."""
    from backlash_pi import PIController, pi_params_for
    rows = []
    for variant in ("conditional_integration", "back_calculation"):
        ctrl = PIController(pi_params_for(variant))
        _time_updates(ctrl, meas[:200], 1)
        t, _u = _time_updates(ctrl, meas, repeat)
        rows.append({"controller": "pi", "variant": variant[:9], "median": float(np.median(t)),
                     "p99": float(np.percentile(t, 99)), "max": float(t.max()), "steps": len(t),
                     "max_du_vs_daqp": float("nan"), "fallbacks": 0})
    return rows


def bench_prediction(meas, u_ref, repeat, **_):
    """The delay compensation's prediction alone (delay.DelayPredictor.predict), at delays 2 and 12,
    on the inputs it had in closed loop at that delay (paper-tuned, DAQP), each sample stepped
    whole (K = 1) and with a flank-crossing sample split in K = SUBSTEPS parts (the default)."""
    from backlash_mpc.delay import SUBSTEPS, DelayPredictor
    sc = load_scenario(SCENARIO)
    rows = []
    for N in (2, 12):
        ctrl = SwitchedMPC("paper-tuned", solver="daqp", control_delay=N)
        pred, calls = ctrl._predictor, []
        predict = pred.predict

        def spy(*z, _p=predict, _calls=calls, _pred=pred):
            _calls.append((z, _pred.committed()))
            return _p(*z)
        pred.predict = spy
        simulate(sc, "mpc", ctrl=ctrl, control_delay=N)
        for K in (1, SUBSTEPS):
            other = DelayPredictor(ctrl.plant_params, ctrl.tau, N, substeps=K)
            times = []
            for _ in range(repeat):
                for z, ring in calls:
                    other._ring, other._i = ring, 0
                    t0 = time.perf_counter_ns()
                    other.predict(*z)
                    times.append(time.perf_counter_ns() - t0)
            t = np.array(times) * 1e-3
            rows.append({"controller": f"prediction N={N}", "variant": f"K={K}", "median": float(np.median(t)),
                         "p99": float(np.percentile(t, 99)), "max": float(t.max()), "steps": len(t),
                         "max_du_vs_daqp": float("nan"), "fallbacks": 0})
    return rows


def bench_plan(meas, u_ref, repeat, mpc_config="paper-tuned", M=8, **_):
    """The MPC at delay 2 with its closed-loop plan (SwitchedMPC.plan, the node's command_plan M):
    ``update`` and then ``plan()`` per step, timed together, against ``update`` alone in the same
    pass (the variant's ``x update`` column is the ratio of the medians)."""
    rows = []
    tau = SAMPLE_PERIOD
    for solver in ("daqp", "explicit", "explicit_c"):
        ctrl = SwitchedMPC(mpc_config, solver=solver, control_delay=2, plan_horizon=M)
        alone, both = [], []
        for r in range(repeat + 1):              # the first pass warms up
            ctrl.reset(0.0)
            for k, (w_m, w_l, dth, w_ref, T_l) in enumerate(meas):
                t0 = time.perf_counter_ns()
                ctrl.update(k * tau, tau, w_m, w_l, dth, w_ref, T_l)
                t1 = time.perf_counter_ns()
                ctrl.plan()
                t2 = time.perf_counter_ns()
                if r:
                    alone.append(t1 - t0)
                    both.append(t2 - t0)
        t, a = np.array(both) * 1e-3, np.array(alone) * 1e-3
        rows.append({"controller": f"mpc + plan M={M}", "variant": solver, "median": float(np.median(t)),
                     "p99": float(np.percentile(t, 99)), "max": float(t.max()), "steps": len(t),
                     "max_du_vs_daqp": float("nan"), "fallbacks": ctrl.fallback_count,
                     "solve_median": float(np.median(a)), "solve_p99": float(np.percentile(a, 99))})
    return rows


BENCHES = {"mpc": bench_mpc, "pi": bench_pi, "prediction": bench_prediction, "plan": bench_plan}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="passes over the run (default 5)")
    ap.add_argument("--config", default="paper-tuned")
    args = ap.parse_args(argv)
    meas, u_ref = closed_loop_measurements(args.config)
    rows = []
    for name, fn in BENCHES.items():
        rows += fn(meas, u_ref, args.repeat, mpc_config=args.config)
    best = min(r["median"] for r in rows)
    print(f"per-step compute time on the {len(meas)} states of the paper benchmark "
          f"(x{args.repeat} passes; OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']})")
    print("update = the whole controller step; solve = the QP solver / explicit point location alone "
          "(plan rows: update = update + plan(), solve = update alone, delay 2)")
    print(f"{'controller':<18} {'variant':<9} {'update med':>10} {'p99':>6} {'max':>6} {'x fastest':>9} "
          f"{'solve med':>9} {'p99':>6}  {'max|du| vs daqp':>15} {'fallbacks':>9}   [us]")
    for r in rows:
        print(f"{r['controller']:<18} {r['variant']:<9} {r['median']:>10.1f} {r['p99']:>6.1f} "
              f"{r['max']:>6.0f} {r['median'] / best:>9.2f} {r.get('solve_median', float('nan')):>9.1f} "
              f"{r.get('solve_p99', float('nan')):>6.1f}  {r['max_du_vs_daqp']:>15.1e} {r['fallbacks']:>9d}")
    return rows


if __name__ == "__main__":
    main()

"""Sweep throughput: one process vs the local pool vs Dask (LocalCluster), same runs.

    python bench/bench_sweep.py [--runs N] [--workers W] [--duration S] [--solver explicit|daqp] [--repeat R]

The engines take turns R times (the machine's load drifts); per engine the median (min-max) of:
runs/s from the first result to the last (*steady*: engine start-up and shut-down excluded;
start-up, to the first result, reported apart), its ratio
to W x the single-process steady rate (goal >= 0.8 on the pool), and the overhead per run: the
wall time one worker spends per run, (steady wall) x W / runs, over the median time inside one run
(``run_one``: scenario, controller, simulation, metrics), minus 1 (goal <= 10 % on a LocalCluster).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from scratch import scratch

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

ROOT = Path(__file__).resolve().parents[1]


def plan(runs: int, duration: float, solver: str):
    from backlash_tools.sweep import plan_from_dict
    points = max(1, runs // 2)
    return plan_from_dict({
        "name": "bench", "scenario": str(ROOT / "scenarios" / "paper_fig3.yaml"),
        "set": {"duration": duration, "controller_model": {}},
        "runs": [{"controller": "mpc", "solver": solver}, {"controller": "pi"}],
        "samples": points, "seed": 1,
        "random": {"plant.J_l": {"uniform": [3.2e-3, 4.8e-3]}, "plant.c": {"uniform": [1.415e4, 2.628e4]},
                   "plant.alpha": {"uniform": [4.35e-3, 1.305e-2]}}})


def measure(name, p, out, **kw):
    import statistics

    from backlash_tools.sweeprun import execute
    res = execute(p, out, progress=False, **kw)
    t_first, t_last = res["first"], res["last"]
    return {"name": name, "runs": res["ran"], "wall": res["wall"], "start": t_first,
            "steady": (res["ran"] - 1) / (t_last - t_first),
            "inside": statistics.mean(res["per_run"][1:])}


def _mmm(xs, fmt):
    import statistics
    return f"{fmt.format(statistics.median(xs))} ({fmt.format(min(xs))}-{fmt.format(max(xs))})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--duration", type=float, default=0.4)
    ap.add_argument("--solver", default="explicit")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from backlash_tools.sweeprun import default_workers
    w = args.workers or default_workers()
    p = plan(args.runs, args.duration, args.solver)
    p1 = plan(min(args.runs, 80), args.duration, args.solver)
    print(f"# sweep throughput: {p.n_runs} runs of {args.duration:g} s (MPC {args.solver} + PI, random plant), "
          f"{w} workers, {args.repeat} turns; {platform.machine()}, Python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.2f} at the start", flush=True)
    tmp = Path(scratch("bench-sweep-"))
    pool_name = f"local pool, {w} workers" if w > 1 else "in process again (--workers 1 uses no pool)"
    engines = [("one process", p1, dict(workers=1), 1), (pool_name, p, dict(workers=w), w),
               (f"Dask LocalCluster, {w} workers", p, dict(workers=w, dask="local"), w)]
    got = {e[0]: [] for e in engines}
    for i in range(args.repeat):
        for name, pl, kw, _ in engines:
            got[name].append(measure(name, pl, tmp / f"{i}-{len(got[name])}-{name.split()[0]}", **kw))
    single = got["one process"]
    print("| engine | runs | start-up [s] | steady runs/s | / (W x single) | time inside a run [ms] | "
          "overhead per run |")
    print("|---|---|---|---|---|---|---|")
    summary = {}
    for name, _, _, k in engines:
        rs = got[name]
        ratio = [r["steady"] / (k * s["steady"]) for r, s in zip(rs, single)]
        over = [k / r["steady"] / r["inside"] - 1 for r in rs]
        summary[name] = rs
        print(f"| {name} | {rs[0]['runs']} | {_mmm([r['start'] for r in rs], '{:.2f}')} | "
              f"{_mmm([r['steady'] for r in rs], '{:.1f}')} | {_mmm(ratio, '{:.2f}')} | "
              f"{_mmm([1e3 * r['inside'] for r in rs], '{:.1f}')} | "
              f"{_mmm([100 * o for o in over], '{:+.0f}')} % |", flush=True)
    pool, dsk = (got[engines[1][0]], got[engines[2][0]])
    print(f"Dask vs pool, same turn: {_mmm([d['steady'] / q['steady'] for d, q in zip(dsk, pool)], '{:.2f}')} "
          f"x the pool's steady rate; load average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())

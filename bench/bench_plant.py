"""Microseconds per 250 us plant step: BacklashPlant (exact) against the solve_ivp oracle.

Torque sequences (each 1600 steps = 0.4 s, replayed open loop so both integrators
see the same inputs):

* ``pi-recorded``: the benchmark scenario (w_ref -100 -> +100 rad/s at k = 300,
  T_l = -9 N m from k = 800) under a PI (Kp 2.5, Ki 75, clipped at +-10 N m,
  conditional-integration anti-windup), recorded once in closed loop on the exact
  plant: saturated reversals, a train of rebounds, a long stretch of light contact;
* ``square``: +-2 N m square wave, 25 ms half period (a bounce train per reversal);
* ``smooth``: sinusoidal motor and load torques held per sample.

Usage: ``python bench/bench_plant.py [--reps N] [--oracle-steps N] [--profile]``.
"""
from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from backlash_plant import SAMPLE_PERIOD, BacklashPlant  # noqa: E402
from backlash_plant.oracle import (IvpPlant, pi_recorded_torques, smooth_torques,  # noqa: E402
                                   square_torques)

DT = SAMPLE_PERIOD
N = 1600


def time_steps(make, T_m, T_l, n):
    """Per-step wall times [us] of ``n`` steps of a fresh integrator, its speeds and events."""
    plant = make()
    plant.step(T_m[0], T_l[0], DT)          # precomputation for this dt is not a step cost
    plant.reset()
    clock = time.perf_counter_ns
    out = np.empty(n)
    speeds = np.empty((n, 2))
    step = plant.step
    for k in range(n):
        t0 = clock()
        x = step(T_m[k], T_l[k], DT)
        out[k] = clock() - t0
        speeds[k] = x[:2]
    return out * 1e-3, speeds, plant.events


def agreement(sa, ea, sb, eb):
    """(max speed difference [rad/s], same event sequence?, max event time difference [s])."""
    n = min(len(sa), len(sb))
    same = [(e.kind, e.flank) for e in ea] == [(e.kind, e.flank) for e in eb]
    dt_max = max((abs(a.time - b.time) for a, b in zip(ea, eb)), default=0.0)
    return float(np.max(np.abs(sa[:n] - sb[:n]))), same, dt_max


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5, help="repetitions of the exact plant (default 5)")
    ap.add_argument("--oracle-steps", type=int, default=N, help="steps timed for the oracle (default 1600)")
    ap.add_argument("--profile", action="store_true", help="cProfile the exact plant on pi-recorded")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    seqs = {"pi-recorded": pi_recorded_torques(N), "square": square_torques(N), "smooth": smooth_torques(N)}
    if args.profile:
        import cProfile
        import pstats
        T_m, T_l = seqs["pi-recorded"]
        pr = cProfile.Profile()
        pr.enable()
        for _ in range(args.reps):
            time_steps(BacklashPlant, T_m, T_l, N)
        pr.disable()
        pstats.Stats(pr).sort_stats("tottime").print_stats(15)
        return
    t0 = time.perf_counter()
    BacklashPlant().step(0.0, 0.0, DT)
    setup_ms = (time.perf_counter() - t0) * 1e3
    print(f"BacklashPlant construction + precomputation for dt = 250 us: {setup_ms:.1f} ms\n")
    hdr = (f"{'sequence':<12} {'events':>6} | {'exact med':>9} {'p99':>7} {'mean':>7} {'max':>7} |"
           f" {'oracle med':>10} {'p99':>8} {'mean':>8} | {'ratio med':>9} {'ratio mean':>10} |"
           f" {'max |dw|':>9} {'same ev':>7} {'max |dt_ev|':>11}")
    print("us per 250 us step (OPENBLAS_NUM_THREADS=1); agreement exact vs oracle: rad/s, s")
    print(hdr)
    print("-" * len(hdr))
    for name, (T_m, T_l) in seqs.items():
        runs = [time_steps(BacklashPlant, T_m, T_l, N) for _ in range(args.reps)]
        ex = np.concatenate([r[0] for r in runs])
        _, s_ex, e_ex = runs[0]
        no = min(args.oracle_steps, N)
        orc, s_or, e_or = time_steps(IvpPlant, T_m, T_l, no)
        e_ex_cut = [e for e in e_ex if e.time <= no * DT]
        dw, same, dte = agreement(s_ex, e_ex_cut, s_or, e_or)
        print(f"{name:<12} {len(e_ex):>6d} | {np.median(ex):9.1f} {np.percentile(ex, 99):7.1f} {ex.mean():7.1f}"
              f" {ex.max():7.0f} | {np.median(orc):10.0f} {np.percentile(orc, 99):8.0f} {orc.mean():8.0f} |"
              f" {np.median(orc) / np.median(ex):9.0f} {orc.mean() / ex.mean():10.0f} |"
              f" {dw:9.1e} {str(same):>7} {dte:11.1e}")
    print(f"\nexact: {args.reps} x {N} steps each; oracle: solve_ivp DOP853 rtol 1e-12, max_step 5 us, "
          f"{min(args.oracle_steps, N)} steps; goal: exact median <= 25 us")


if __name__ == "__main__":
    main()

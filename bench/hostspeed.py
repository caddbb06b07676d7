"""How fast this host runs Python right now: a fixed workload that does not depend on our code,
timed before a benchmark, so runs of different sessions (or hours) can be compared.

The CPU steal in /proc/stat does not show everything a shared host takes: on 2026-12-24 the same
VM ran the floor loop at 202-208 us of CPU per period in the morning and 48-120 us two to three hours later,
steal 0 % both times. The workload: 20,000 iterations of scalar Python arithmetic and 2,000 5x5
numpy products (the plant's and the controllers' kind of work), median of 5 rounds.

    python bench/hostspeed.py          # prints {"python_us": ..., "numpy_us": ...}
"""
from __future__ import annotations

import json
import statistics
import time


def calibrate(rounds: int = 5) -> dict:
    """{"python_us", "numpy_us"}: microseconds per round of each half of the workload (median)."""
    import numpy as np
    a = np.full((5, 5), 0.2)         # rows sum to 1: the products stay finite
    b = np.eye(5)
    py, nu = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        x = 0.0
        for k in range(20_000):
            x = (x * 1.0000001 + k) % 1000.0
        t1 = time.perf_counter()
        for _k in range(2_000):
            b = a @ b
        t2 = time.perf_counter()
        py.append((t1 - t0) * 1e6)
        nu.append((t2 - t1) * 1e6)
    return {"python_us": round(statistics.median(py), 1), "numpy_us": round(statistics.median(nu), 1)}


if __name__ == "__main__":
    print(json.dumps(calibrate()))

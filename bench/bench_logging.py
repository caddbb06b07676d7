"""Cost of one log line from a node: rclpy's logger against ``backlash_common.node_logger.NodeLogger``
(what ``ManagedNode.get_logger`` gives), side by side in one process, rounds alternated.

Each call is one WARN line, written as the nodes of ``backlash run`` write it: to the console
(here a file, as ``backlash run`` redirects each node's output), the node's log file and
/rosout. The first call of each from a fresh module (a new caller file: rclpy reads its source)
is timed apart. The budget is the 4 kHz period, 250 us.

Run: .venv/bin/python bench/bench_logging.py [--calls N] [--rounds R] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time

from scratch import ros_log_dir, scratch

ros_log_dir()

_CALLER = '''
def call(log, k):
    log.warning(f"command of t = {k * 0.00025:.6f} s arrived after its deadline: held from now on")
'''


def _caller(folder: str, name: str):
    """A function in a module of its own, never imported before: the first call's cost."""
    path = os.path.join(folder, f"{name}.py")
    with open(path, "w") as f:
        f.write(_CALLER)
    sys.path.insert(0, folder)
    try:
        return __import__(name).call
    finally:
        sys.path.remove(folder)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = tempfile.TemporaryFile(mode="w+b")
    saved = os.dup(2)
    os.dup2(out.fileno(), 2)             # the console lines go to a file, as in backlash run
    try:
        res, meta = _measure(a)
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    ratio = res["rclpy"]["median_us"] / res["NodeLogger"]["median_us"]
    if a.json:
        print(json.dumps({"loggers": res, "ratio": round(ratio, 1), **meta}))
        return 0
    print(f"one WARN line (console to a file, log file, /rosout); {a.rounds} rounds x {a.calls} calls, "
          f"median of the rounds' medians; steal {meta['steal_percent']} %, load {meta['load_average']}")
    for name, r in res.items():
        print(f"  {name:10s} {r['median_us']:8.1f} us a call (rounds {r['rounds_us']}), first call from a "
              f"new module {r['first_us']:.0f} us")
    print(f"  rclpy / NodeLogger: {ratio:.1f}x; the period is 250 us")
    return 0


def _measure(a):
    import rclpy
    from backlash_common.node_logger import NodeLogger
    from backlash_common.stats import StealMeter
    rclpy.init()
    node = rclpy.create_node("bench_logging")
    folder = scratch("bench-logging-")
    loggers = {"rclpy": node.get_logger(), "NodeLogger": NodeLogger(node.get_logger())}
    first = {}
    for name, lg in loggers.items():
        call = _caller(folder, f"caller_{name.lower()}")
        t0 = time.perf_counter_ns()
        call(lg, 0)
        first[name] = (time.perf_counter_ns() - t0) * 1e-3
        loggers[name] = (lg, call)
    steal = StealMeter()
    steal.start()
    per = {name: [] for name in loggers}
    for _ in range(a.rounds):
        for name, (lg, call) in loggers.items():
            ts = []
            for k in range(a.calls):
                t0 = time.perf_counter_ns()
                call(lg, k)
                ts.append(time.perf_counter_ns() - t0)
            per[name].append(statistics.median(ts) * 1e-3)
    steal.stop()
    node.destroy_node()
    rclpy.shutdown()
    res = {name: {"first_us": round(first[name], 1), "median_us": round(statistics.median(v), 1),
                  "rounds_us": [round(x, 1) for x in v]} for name, v in per.items()}
    meta = {"machine": platform.machine(), "cpus": os.cpu_count(), "calls": a.calls, "rounds": a.rounds,
            "steal_percent": None if steal.share is None else round(100 * steal.share, 2),
            "load_average": round(os.getloadavg()[0], 2)}
    return res, meta


if __name__ == "__main__":
    sys.exit(main())

"""The nodes' own Python per sample, in one process, without the middleware's delivery.

The loop's CPU per period is the middleware's (wake-ups, the shared-memory transfer) plus the
nodes' own Python; this measures the second alone, where it is repeatable: each node is built in
this process with a scenario of the paper's profile and driven by direct calls, as its loop
drives it, with no reader of its topics (a publish serializes and writes, nothing is delivered):

* ``plant lockstep``: the command of sample k in (parse, checks, the schedule), the exact step,
  sample k+1 out (joint_states, gear_state, /clock into the recorder's batches, the node clock);
* ``plant wall tick``: the command of sample k in, then the tick at its deadline (take, sample
  out, step), delay 2;
* ``pi`` / ``mpc`` ``sim`` / ``wall``: a joint_states sample in, the command (and, sim, the
  controller_state) out; the MPC on the wall clock with the solver and plan ``backlash run
  --clock wall`` chooses (``backlash_tools.wall_defaults``).

Each figure is the median of ``--rounds`` rounds of ``--n`` samples [us per sample], beside the
bare publish of the same bytes on a plain publisher (the ratio is what compares across hosts).

    python bench/bench_node_path.py [--n 20000] [--rounds 5] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from scratch import ros_log_dir, scratch  # noqa: E402
ros_log_dir()

from bench_lockstep import scenario_file  # noqa: E402


def _rounds(fn, n: int, rounds: int) -> list:
    fn(200)                                   # first calls: lazily built layouts, caches
    return [fn(n) for _ in range(rounds)]


def plant_paths(ctx, path: Path, n: int, rounds: int) -> dict:
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from backlash_common import topics as T
    from backlash_common.cdr import CdrTemplate
    from backlash_plant.plant_node import PlantNode
    from backlash_tools.launch import RECORD_BATCH
    tm = CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)])
    out = {}
    for clock in ("sim", "wall"):
        ov = [Parameter("scenario", value=str(path)), Parameter("clock", value=clock),
              Parameter("wait_for_subscribers", value=0), Parameter("record_batch", value=RECORD_BATCH)]
        if clock == "wall":
            ov.append(Parameter("control_delay", value=2))
        node = PlantNode(context=ctx, own_loop=clock == "wall", parameter_overrides=ov)
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        try:
            t_end = time.monotonic() + 10
            while not node.started and time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.01)
            if not node.started:
                raise SystemExit(f"bench_node_path: the {clock} plant did not start")
            pns = node.period_ns
            on, pack = node._on_command, tm.pack
            if clock == "sim":
                def run(m):
                    k0 = node.k
                    raws = [pack((k0 + i) * pns, 1.0 + 1e-4 * (i % 100)) for i in range(m)]
                    t0 = time.perf_counter()
                    for raw in raws:
                        on(raw)
                    dt = time.perf_counter() - t0
                    assert node.k == k0 + m, "a command was not stepped"
                    return dt / m * 1e6
                key = "plant lockstep"
            else:
                on(pack(0, 1.0))               # arms the sampling clock
                tick, dl = node._wall_tick, node.deadline_of

                def run(m):
                    raws = [pack((node.k + i) * pns, 1.0 + 1e-4 * (i % 100)) for i in range(m)]
                    t0 = time.perf_counter()
                    for raw in raws:
                        k = node.k
                        on(raw)
                        tick(dl(k + 1))
                    return (time.perf_counter() - t0) / m * 1e6
                key = "plant wall tick"
            out[key] = _rounds(run, n, rounds)
            if clock == "wall":
                st = node.stats()
                if st["on_time_steps"] < n * rounds:
                    raise SystemExit(f"bench_node_path: the wall plant applied {st['on_time_steps']} commands on time")
        finally:
            ex.remove_node(node)
            node.destroy_node()
    return out


def controller_paths(ctx, path: Path, n: int, rounds: int) -> dict:
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from backlash_common import topics as T
    from backlash_common.cdr import CdrTemplate
    from backlash_mpc.mpc_node import MPCNode
    from backlash_pi.pi_node import PINode
    from backlash_common.scenario import load_scenario
    from backlash_tools.wall_defaults import resolve
    wall_mpc = resolve(load_scenario(path), "mpc", "wall", control_delay=2, build=True)
    tj = CdrTemplate(T.joint_states(0, [0.0] * 5, 0.0, 0.0),
                     [("position", 0), ("position", 1), ("velocity", 0), ("velocity", 1)])
    pns = 250_000
    out = {}
    for kind, cls in (("pi", PINode), ("mpc", MPCNode)):
        for clock in ("sim", "wall"):
            ov = [Parameter("scenario", value=str(path)), Parameter("clock", value=clock)]
            if clock == "wall":
                ov.append(Parameter("control_delay", value=2))
                if kind == "mpc":            # as backlash run --clock wall chooses
                    if wall_mpc.solver:
                        ov.append(Parameter("solver", value=wall_mpc.solver))
                    if wall_mpc.command_plan:
                        ov.append(Parameter("command_plan", value=wall_mpc.command_plan))
            node = cls(context=ctx, parameter_overrides=ov)
            ex = EventsExecutor(context=ctx)
            ex.add_node(node)
            try:
                for _ in range(20):
                    ex.spin_once(timeout_sec=0.01)
                node._readers_matched = lambda: True       # no plant: sample 0 needs no reader
                node._too_late = lambda *a: False          # no deadline: every sample computed
                state = {"k": 0}
                on, pack = node._on_joint_states, tj.pack

                def run(m):
                    k0 = state["k"]
                    raws = [pack((k0 + i) * pns, 0.1, 0.1, 1.0 + 1e-3 * (i % 50), 1.0 + 1e-3 * (i % 50))
                            for i in range(m)]
                    t0 = time.perf_counter()
                    for raw in raws:
                        on(raw)
                    state["k"] = k0 + m
                    return (time.perf_counter() - t0) / m * 1e6
                out[f"{kind} {clock}"] = _rounds(run, n, rounds)
                if node.n["samples"] < n * rounds:
                    raise SystemExit(f"bench_node_path: {kind} ({clock}) computed {node.n['samples']} samples")
            finally:
                ex.remove_node(node)
                node.destroy_node()
    return out


def bare_publish(ctx, n: int, rounds: int) -> list:
    """us per publish of joint_states' bytes on a plain publisher (no reader)."""
    import rclpy
    from sensor_msgs.msg import JointState

    from backlash_common import topics as T
    from backlash_common.cdr import CdrTemplate
    node = rclpy.create_node("bench_bare", context=ctx)
    try:
        pub = node.create_publisher(JointState, "bench_bare_joint_states", T.qos(T.REL.JOINT_STATES))
        b = CdrTemplate(T.joint_states(0, [0.0] * 5, 0.0, 0.0), [("position", 0)]).pack(0, 1.0)

        def run(m):
            t0 = time.perf_counter()
            for _ in range(m):
                pub.publish(b)
            return (time.perf_counter() - t0) / m * 1e6
        return _rounds(run, n, rounds)
    finally:
        node.destroy_node()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20000, help="samples per round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--domain-id", type=int, default=96)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.n < 1 or a.rounds < 1:
        ap.error("--n and --rounds must be >= 1")
    import rclpy
    tmp = Path(scratch("bench-node-path-"))
    path = scenario_file(max(400_000, 2 * (a.n + 200) * a.rounds), tmp)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=a.domain_id)
    try:
        res = {"bare publish": bare_publish(ctx, a.n, a.rounds)}
        res.update(plant_paths(ctx, path, a.n, a.rounds))
        res.update(controller_paths(ctx, path, a.n, a.rounds))
    finally:
        rclpy.try_shutdown(context=ctx)
    bare = statistics.median(res["bare publish"])
    rows = {k: {"us_per_sample": statistics.median(v), "min": min(v), "max": max(v),
                "x_bare_publish": statistics.median(v) / bare} for k, v in res.items()}
    if a.json:
        json.dump({"rows": rows, "load": os.getloadavg()}, sys.stdout)
        return 0
    for k, r in rows.items():
        print(f"{k:18s} {r['us_per_sample']:7.2f} us per sample (min {r['min']:.2f}, max {r['max']:.2f})  "
              f"{r['x_bare_publish']:5.1f}x the bare publish")
    print(f"load average {os.getloadavg()}, {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Live retuning, the sample-time cost of a swap (docs/BENCHMARKS.md, "Live retuning").

Three measurements, side by side in one process run (ratios; load average and steal printed):

* ``swap``: the sample that installs a change: ``Retuner.at_sample`` plus the update, against a
  plain update (PI: new gains; MPC: ``take_over`` of a redesigned controller), per call;
* ``build``: a loop that sleeps 100 us (a wait for the next sample), then updates the running MPC
  law: its iteration interval (wake-up, GIL, update) while a redesign builds in the background
  (daqp; explicit, regions computed afresh: no cache), against the same loop with no build; share
  of intervals over 500 us (two periods: the wall clock's default deadline); a plain thread beside
  the Retuner as mpc_node runs it (the GIL is shared: what a wall-clock controller pays while the
  old law keeps running);
* ``wall`` (``--wall``): the MPC through the nodes on the wall clock (``launch.run``, real-time
  defaults, no recorder), without and with a parameter client retuning it every ``--every``
  seconds (config, overrides, solver, back, in turn), interleaved: the deadline accounting of each
  (``backlash_tools.deadlines``).

    .venv/bin/python bench/bench_retune.py [--wall] [--repeat R] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from scratch import ros_log_dir, scratch  # noqa: E402
ros_log_dir()

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TAU = 250e-6
#: the emulated loop sleeps this long between updates (a wait for the next sample)
SLEEP = 100e-6


def load_and_steal():
    """(load average 1 min, /proc/stat cpu line) now."""
    with open("/proc/stat") as f:
        cpu = [int(v) for v in f.readline().split()[1:]]
    return os.getloadavg()[0], cpu


def steal_share(a, b):
    d = [y - x for x, y in zip(a, b)]
    tot = sum(d)
    return d[7] / tot if tot and len(d) > 7 else None


def rows():
    from backlash_common.scenario import load_scenario
    from backlash_tools.sim import simulate
    res = simulate(load_scenario("paper_fig3"), "mpc")
    x = res.x
    return [(k * TAU, x[k, 0], x[k, 1], x[k, 2] - x[k, 3], res.w_ref[k], res.T_l[k]) for k in range(1600)]


class _Node:
    """What a Retuner needs of a node, without ROS."""

    class _Log:
        def info(self, t):
            pass

        warning = error = info

    def get_logger(self):
        return self._Log()


def swap_cost(R, repeat: int) -> dict:
    """Median cost [us] of a plain sample and of the sample that installs a change."""
    from backlash_common.parameters import P
    from backlash_common.pi_params import PIParams
    from backlash_common.retune import Retuner
    from backlash_mpc import SwitchedMPC
    from backlash_pi import PIController
    out = {}
    clock = time.perf_counter
    # PI
    pi = PIController()
    specs = (P("p", 2.5, "p", ge=0.0, live=True),)
    r = Retuner(_Node(), specs, {"p": 2.5}, check=lambda v: PIParams(p=v["p"]), build=lambda q: q,
                install=pi.retune, sim=False)
    plain, swap = [], []
    for j in range(repeat):
        row = R[200 + j % 1000]
        t0 = clock()
        pi.update(row[0], TAU, *row[1:])
        plain.append(clock() - t0)
        r.request([type("Q", (), {"name": "p", "value": 2.5 + (j % 2)})()])
        t0 = clock()
        r.at_sample(j)
        pi.update(row[0], TAU, *row[1:])
        swap.append(clock() - t0)
    out["pi_update_us"] = statistics.median(plain) * 1e6
    out["pi_swap_sample_us"] = statistics.median(swap) * 1e6
    # MPC: the designs made beforehand (what the worker hands over), the swap timed alone
    mpc = SwitchedMPC("paper-tuned")
    others = [mpc.redesign(config=c) for c in ("tuned-hysteresis", "paper-tuned")] * (repeat // 2 + 1)
    plain, swap = [], []
    for j in range(min(repeat, 200)):
        row = R[200 + j]
        t0 = clock()
        mpc.update(row[0], TAU, *row[1:])
        plain.append(clock() - t0)
        new = others[j]
        t0 = clock()
        mpc.take_over(new)
        mpc.update(row[0], TAU, *row[1:])
        swap.append(clock() - t0)
    out["mpc_update_us"] = statistics.median(plain) * 1e6
    out["mpc_swap_sample_us"] = statistics.median(swap) * 1e6
    out["mpc_swap_sample_max_us"] = max(swap) * 1e6
    return out


def build_cost(R, fifo: int = 0) -> dict:
    """The running law's per-sample cost while a redesign builds in the background, against the
    same samples with none: a plain thread (regions in it, the default 5 ms switch interval) and
    the Retuner as mpc_node runs it (regions in a child process, BUILD_SWITCH_INTERVAL, the worker
    at nice 10)."""
    from backlash_common import retune
    from backlash_common.parameters import P
    from backlash_mpc import SwitchedMPC
    from backlash_mpc.config import load_config, with_overrides
    clock = time.perf_counter
    out = {"loop_fifo": 0}
    if fifo:
        try:        # the loop thread as a wall-clock controller runs it (SCHED_FIFO, the node's default)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
            out["loop_fifo"] = fifo
        except (OSError, AttributeError):
            pass
    n_new = [10]
    for label, solver, mode in (("daqp_thread", "daqp", "thread"), ("daqp_retuner", "daqp", "retuner"),
                                ("explicit_thread", "explicit", "thread"),
                                ("explicit_retuner", "explicit", "retuner")):
        cache = scratch("bench-retune-regions-")    # no cache: regions computed afresh
        mpc = SwitchedMPC("paper-tuned", cache_dir=cache)
        n_new[0] += 1                                               # a configuration never seen
        cfg = with_overrides(load_config("paper-tuned"), {"backlash": {"N": n_new[0]}})
        idle, busy = [], []
        last = clock()
        for j in range(2000):                                       # the same loop, no build
            row = R[200 + j % 1000]
            time.sleep(SLEEP)
            t0 = clock()
            mpc.update(row[0], TAU, *row[1:])
            idle.append(clock() - last)
            last = t0
        t_build = clock()
        if mode == "thread":
            box = {}
            th = threading.Thread(target=lambda: box.update(new=mpc.redesign(cfg, solver)), daemon=True)
            th.start()
            running = th.is_alive
        else:
            r = retune.Retuner(_Node(), (P("config", "x", "config", live=True),), {"config": "x"},
                               check=lambda v: v, install=lambda new: None, sim=False, background=True,
                               build=lambda v: mpc.redesign(cfg, solver, apart=True))
            r.request([type("Q", (), {"name": "config", "value": "y"})()])
            r.at_sample(0)
            running = lambda: r.job is not None and r.job[2].is_alive()   # noqa: E731
        j = 0
        last = clock()
        while running() and j < 400_000:
            row = R[200 + j % 1000]
            time.sleep(SLEEP)
            t0 = clock()
            mpc.update(row[0], TAU, *row[1:])
            busy.append(clock() - last)
            last = t0
            j += 1
        seconds = clock() - t_build
        if mode != "thread":
            r.at_sample(1)
            assert r.n["retunes"] == 1, r.n
        out[label] = {"build_s": seconds, "iterations_during_build": len(busy),
                      "idle_median_us": statistics.median(idle) * 1e6,
                      "idle_p99_us": float(np.percentile(idle, 99)) * 1e6,
                      "idle_over_500us": float(np.mean(np.array(idle) > 2 * TAU)),
                      "busy_median_us": statistics.median(busy) * 1e6 if busy else None,
                      "busy_p99_us": float(np.percentile(busy, 99)) * 1e6 if busy else None,
                      "busy_max_us": max(busy) * 1e6 if busy else None,
                      "busy_over_500us": float(np.mean(np.array(busy) > 2 * TAU)) if busy else None}
    if out["loop_fifo"]:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    out["switch_interval_s"] = sys.getswitchinterval()
    out["build_switch_interval_s"] = retune.BUILD_SWITCH_INTERVAL
    return out


def wall_runs(repeat: int, every: float, seconds: float) -> list:
    """The MPC through the nodes on the wall clock (``launch.run``, no recorder: the nodes' own
    deadline accounting), without and with a parameter client retuning it every ``every`` s,
    interleaved."""
    import yaml
    from backlash_common.scenario import load_scenario
    from backlash_tools.deadlines import summary
    from backlash_tools.launch import run
    tmp = Path(scratch("bench-retune-"))
    sc_path = tmp / "wall.yaml"
    sc_path.write_text(yaml.safe_dump({"name": "retune_wall", "duration": seconds, "initial": {"type": "rest"},
                                       "reference": [{"t": 0.0, "value": 50.0},
                                                     {"t": seconds / 2, "value": -50.0}],
                                       "load_torque": [{"t": 0.0, "value": 0.0}]}))
    sc = load_scenario(sc_path)
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    results = []
    for rep in range(repeat):
        for retune in (False, True):
            la, s0 = load_and_steal()
            client = None
            if retune:      # its own process (an rclpy client thread beside launch.run hung the launch)
                client = subprocess.Popen([sys.executable, __file__, "--client", str(every)], stdout=subprocess.PIPE,
                                          text=True, start_new_session=True)
            try:
                facts = run(sc, "mpc", tmp / f"bag{rep}{int(retune)}", domain_id=domain, clock="wall",
                            record=False)
            finally:
                n = 0
                if client is not None:
                    client.terminate()
                    try:
                        n = int((client.communicate(timeout=30)[0] or "0").split()[-1])
                    except (subprocess.TimeoutExpired, ValueError, IndexError):
                        os.killpg(client.pid, 9)
                        client.wait()
            box = {"n": n}
            _, s1 = load_and_steal()
            plant, ctrl = facts["stats"]["plant"], facts["stats"].get("mpc", {})
            rt = summary(plant, ctrl, sc.period, steal=facts.get("steal"))
            results.append({"retune": retune, "requests": box["n"], "retunes": ctrl.get("retunes"),
                            "failures": ctrl.get("retune_failures"), "deadlines": rt.get("deadlines"),
                            "deadline_misses": rt.get("deadline_misses"), "met_share": rt.get("deadline_met_share"),
                            "zero_torque_steps": rt.get("zero_torque_steps"),
                            "skipped_samples": ctrl.get("skipped_samples"),
                            "compute_time_p99_us": (ctrl.get("compute_time_p99") or 0) * 1e6,
                            "compute_time_max_us": (ctrl.get("compute_time_max") or 0) * 1e6,
                            "load_before": la, "steal": steal_share(s0, s1)})
            print(json.dumps(results[-1]), file=sys.stderr)
    return results


def _client(every: float) -> int:
    """Retune /mpc every ``every`` s until SIGTERM: config, overrides, solver, back, in turn;
    prints the number of requests."""
    import signal
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.signals import SignalHandlerOptions
    changes = [{"config": "tuned-hysteresis"}, {"config_overrides": "{contact: {R: 2.0}}"},
               {"solver": "explicit"}, {"config": "paper-tuned", "config_overrides": "", "solver": "daqp"}]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")),
               signal_handler_options=SignalHandlerOptions.NO)
    n = 0
    try:
        ex = EventsExecutor(context=ctx)
        node = rclpy.create_node(f"bench_retune_{os.getpid()}", context=ctx)
        ex.add_node(node)
        pc = AsyncParameterClient(node, "/mpc")
        while not stop.is_set() and not pc.services_are_ready():
            ex.spin_once(timeout_sec=0.05)
        next_t = time.monotonic() + every
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.02)
            if time.monotonic() >= next_t:
                pc.set_parameters([Parameter(k, value=v) for k, v in changes[n % len(changes)].items()])
                n += 1
                next_t += every
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown()
    finally:
        rclpy.try_shutdown(context=ctx)
    print(n, flush=True)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=2000, help="swap samples (default 2000)")
    ap.add_argument("--wall", action="store_true", help="also the wall-clock runs")
    ap.add_argument("--wall-repeat", type=int, default=2)
    ap.add_argument("--every", type=float, default=1.0, help="seconds between retunes in the wall runs")
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each wall run")
    ap.add_argument("--fifo", type=int, default=55, help="SCHED_FIFO priority of the emulated loop "
                    "(the controller's thread_priority default; 0: normal)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--client", type=float, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.client is not None:
        return _client(a.client)
    la0, s0 = load_and_steal()
    R = rows()
    out = {"load_before": la0, "swap": swap_cost(R, a.repeat), "build": build_cost(R, a.fifo)}
    la1, s1 = load_and_steal()
    out["load_after"], out["steal"] = la1, steal_share(s0, s1)
    if a.wall:
        out["wall"] = wall_runs(a.wall_repeat, a.every, a.seconds)
    print(json.dumps(out, indent=None if a.json else 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The floor of the wall-clock loop on this machine: the same loop with nothing in it.

Two rclpy processes (plus the project's recorder, recording both topics): a "plant" that sleeps to
absolute 4 kHz deadlines (clock_nanosleep), takes pending commands without an executor and
publishes a pre-serialized JointState per period, and a "controller" that waits on a wait set,
takes each sample and answers with a pre-serialized command stamped with it. No physics, no
controller, no profile, one topic each way; the same real-time settings as ``backlash run --clock
wall`` (plant FIFO 60 on CPU 0, controller FIFO 55 on CPU 1, memory locked). Whatever this loop
misses, the project's loop cannot meet: deadline share with a delay of N periods, tick jitter, round
trip, CPU per period.

    python bench/wall_floor.py plant|controller --seconds S --delay N --domain D [--no-realtime] [--readers R]
        [--out JSON]
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=("plant", "controller"))
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--delay", type=int, default=2)
    ap.add_argument("--domain", type=int, default=90)
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--readers", type=int, default=2,
                    help="plant: start once this many readers of the samples are matched (2: the "
                         "controller and the recorder; 1 without the recorder)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import rclpy
    from sensor_msgs.msg import JointState

    from backlash_common import topics as T
    from backlash_common.cdr import CdrTemplate
    from backlash_common.realtime import apply_realtime, sleep_until
    from backlash_common.stats import Samples, StealMeter
    from backlash_common.take import BareSubscription, Waiter
    from backlash_tools.launch import CPU_LATENCY
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=a.domain)
    node = rclpy.create_node(f"floor_{a.role}", context=ctx)
    R = T.REL
    pns = 250_000
    cpus = sorted(os.sched_getaffinity(0))
    if a.role == "plant":
        pub = node.create_publisher(JointState, R.JOINT_STATES, T.qos(R.JOINT_STATES))
        sub = BareSubscription(node, JointState, R.MOTOR_TORQUE_COMMAND, T.qos(R.MOTOR_TORQUE_COMMAND))
        tmpl = CdrTemplate(T.joint_states(0, [0.0] * 5, 0.0, 0.0), [("position", 0), ("velocity", 0)])
        rt = {} if a.no_realtime else apply_realtime(60, cpus[:1], True, print, cpu_dma_latency=CPU_LATENCY)
        t_end = time.monotonic() + 20
        while (pub.get_subscription_count() < a.readers or sub.get_publisher_count() < 1) and time.monotonic() < t_end:
            time.sleep(0.01)
        time.sleep(0.5)
        n = int(a.seconds / 250e-6)
        got = set()
        jitter, rtt = Samples(n + 10), Samples(n + 10)
        pub_t = {}
        off = time.time_ns() - time.monotonic_ns()
        met = deadlines = 0
        steal = StealMeter()
        gc.collect()
        gc.freeze()
        gc.disable()
        steal.start()
        cpu0 = time.process_time()
        t0 = time.monotonic_ns() + pns
        for k in range(n + 1):
            d = t0 + k * pns
            sleep_until(d)
            jitter.add((time.monotonic_ns() - d) * 1e-9)
            while True:
                r = sub.take()
                if r is None:
                    break
                s = int.from_bytes(r[0][4:8], "little") * 1_000_000_000 + int.from_bytes(r[0][8:12], "little")
                got.add(s)
                tp = pub_t.pop(s, None)
                if tp is not None:
                    rtt.add((r[1]["received_timestamp"] - off - tp) * 1e-9)
            if k >= a.delay:
                deadlines += 1
                met += (k - a.delay) * pns in got
            pub_t[k * pns] = time.monotonic_ns()
            pub.publish(tmpl.pack(k * pns, 0.0, float(k)))
        cpu = time.process_time() - cpu0
        steal.stop()
        gc.enable()
        res = {"deadlines": deadlines, "met": met, "met_share": met / max(deadlines, 1), "periods": n,
               "cpu_per_period": cpu / n, "steal": steal.share, "realtime": rt,
               "tick_jitter": jitter.summary(), "round_trip": rtt.summary()}
        time.sleep(0.3)
        if a.out:
            with open(a.out, "w") as f:
                json.dump(res, f)
        else:
            print(json.dumps(res))
    else:
        pub = node.create_publisher(JointState, R.MOTOR_TORQUE_COMMAND, T.qos(R.MOTOR_TORQUE_COMMAND))
        sub = BareSubscription(node, JointState, R.JOINT_STATES, T.qos(R.JOINT_STATES))
        tmpl = CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)])
        if not a.no_realtime:
            apply_realtime(55, cpus[1:2], True, print)
        waiter = Waiter(ctx, [sub])
        t_end = time.monotonic() + a.seconds + 30
        n = 0
        cpu0 = None
        gc.collect()
        gc.freeze()
        gc.disable()
        while time.monotonic() < t_end:
            waiter.wait(20_000_000)
            while True:
                r = sub.take()
                if r is None:
                    break
                raw = r[0]
                s = int.from_bytes(raw[4:8], "little") * 1_000_000_000 + int.from_bytes(raw[8:12], "little")
                pub.publish(tmpl.pack(s, 1.0))
                n += 1
                if cpu0 is None:
                    cpu0 = time.process_time()
                cpu1 = time.process_time()
                if n >= int(a.seconds / 250e-6) + 1:
                    t_end = 0
        gc.enable()
        res = {"samples": n, "cpu_per_period": (cpu1 - cpu0) / max(n - 1, 1) if cpu0 is not None else None}
        time.sleep(0.3)
        if a.out:
            with open(a.out, "w") as f:
                json.dump(res, f)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


if __name__ == "__main__":
    sys.exit(main())

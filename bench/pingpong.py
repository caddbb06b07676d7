"""The floor of the lockstep loop: a bare two-process rclpy ping-pong, one JointState each way.

``ping`` publishes sample k on ``joint_states`` and waits for the answer stamped k on
``motor_torque_command`` before publishing k+1; ``pong`` answers each sample. Both pre-serialized
(as the nodes publish), raw subscriptions. ``--mode executor``: callbacks on an EventsExecutor
(``spin_once`` loop), what an rclpy node does by default; ``--mode waitset``: the process's own loop
on an rcl wait set taking the message itself (``receive:=waitset`` of the nodes).

    python bench/pingpong.py ping|pong --steps N --domain D --mode executor|waitset [--out JSON]

``--out``: the ping writes round trips per second and its CPU per round trip, the pong its CPU per
round trip (process time, every thread: the middleware's too).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=("ping", "pong"))
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--domain", type=int, default=90)
    ap.add_argument("--mode", choices=("executor", "waitset"), default="executor")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    import rclpy
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from backlash_common import topics as T
    from backlash_common.cdr import CdrTemplate
    from backlash_common.take import BareSubscription, Waiter
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=a.domain)
    node = rclpy.create_node(f"pp_{a.role}", context=ctx)
    R = T.REL
    out_topic, in_topic = ((R.JOINT_STATES, R.MOTOR_TORQUE_COMMAND) if a.role == "ping"
                           else (R.MOTOR_TORQUE_COMMAND, R.JOINT_STATES))
    pub = node.create_publisher(JointState, out_topic, T.qos(out_topic))
    tmpl = (CdrTemplate(T.joint_states(0, [0.0] * 5, 0.0, 0.0), [("position", 0)]) if a.role == "ping"
            else CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)]))
    pns = 250_000
    state = {"k": 0, "done": False, "t0": None, "t1": None, "cpu0": None, "cpu1": None}

    def stamp(raw):
        return int.from_bytes(raw[4:8], "little") * 1_000_000_000 + int.from_bytes(raw[8:12], "little")

    def on_msg(raw):
        s = stamp(raw)
        if a.role == "pong":
            pub.publish(tmpl.pack(s, 1.0))
            if s == pns:
                state["cpu0"] = time.process_time()
            state["k"] += 1
            if s >= a.steps * pns:       # the last sample (resends of sample 0 are answered too)
                state["cpu1"] = time.process_time()
                state["done"] = True
            return
        if s != state["k"] * pns:
            return
        state["k"] += 1
        if state["k"] == 1:
            state["t0"], state["cpu0"] = time.perf_counter(), time.process_time()
        if state["k"] > a.steps:
            state["t1"], state["cpu1"] = time.perf_counter(), time.process_time()
            state["done"] = True
            return
        pub.publish(tmpl.pack(state["k"] * pns, 0.0))

    if a.mode == "executor":
        node.create_subscription(JointState, in_topic, on_msg, T.qos(in_topic), raw=True)
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        sub = None
    else:
        sub = BareSubscription(node, JointState, in_topic, T.qos(in_topic))
        waiter = Waiter(ctx, [sub])
        ex = None

    def spin(seconds):
        t_end = time.monotonic() + seconds
        while not state["done"] and time.monotonic() < t_end:
            if ex is not None:
                ex.spin_once(timeout_sec=0.05)
            else:
                waiter.wait(50_000_000)
                while True:
                    r = sub.take()
                    if r is None:
                        break
                    on_msg(r[0])

    if a.role == "ping":
        t_end = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < t_end:
            time.sleep(0.01)
        time.sleep(0.5)
        last = 0.0
        t_end = time.monotonic() + 60
        while state["k"] == 0 and time.monotonic() < t_end:      # the first may be lost: resend
            if time.monotonic() - last > 0.1:
                pub.publish(tmpl.pack(0, 0.0))
                last = time.monotonic()
            spin(0.01)
        spin(120)
        res = {"mode": a.mode, "steps": a.steps}
        if state["t1"] is not None:
            dt = state["t1"] - state["t0"]
            res.update(round_trips_per_s=a.steps / dt, cpu_per_round_trip=(state["cpu1"] - state["cpu0"]) / a.steps)
        if a.out:
            with open(a.out, "w") as f:
                json.dump(res, f)
        else:
            print(json.dumps(res))
    else:
        spin(180)
        # linger: destroyed right after its last publish, the writer can take that answer with it
        # (the ping then waited out its 120 s: 3 of about 25 runs on 2026-12-24)
        state["done"] = False
        spin(1.0)
        if a.out and state["cpu1"] is not None and state["cpu0"] is not None:
            with open(a.out, "w") as f:     # CPU from the answer to sample 1 to the last one
                json.dump({"mode": a.mode, "steps": a.steps,
                           "cpu_per_round_trip": (state["cpu1"] - state["cpu0"]) / (a.steps - 1)}, f)
    if sub is not None:
        sub.destroy()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    return 0


if __name__ == "__main__":
    sys.exit(main())

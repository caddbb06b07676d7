#!/usr/bin/env python3
"""Publish cost of the per-sample state messages: backlash_msgs (GearState, ControllerState,
packed by backlash_common.cdr in one struct call) against the sensor_msgs/JointState layouts they
replaced (the CdrTemplate patched in place), measured side by side in one process.

    python bench/bench_msgs.py [--n 40000] [--rounds 5] [--json]

For each layout: the pack alone, and pack + rclpy publish of the bytes (one reliable publisher
with the topics' QoS and no subscriber: the serialization and the middleware's write, without
the delivery to a reader, which depends on the reader). Rounds
alternate between the layouts; the median of the rounds per message is reported, and the load
average and the host's CPU steal over the run.

And the read side: joint_states and motor_torque_command as another process's rclpy serializer
writes them (padding bytes uninitialised), parsed by ``cdr.parse_*_raw`` (the fast path when the
layout matches) against the generic parser (``cdr.decode_joint_state``), with the fast path's hit
rate.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

# another process serializes the messages: its padding bytes are its own
_FOREIGN = """
import sys, rclpy.serialization as S
from backlash_common import topics as T
n = int(sys.argv[1])
for k in range(n):
    js = S.serialize_message(T.joint_states(k * 250_000, [0.01 * k, 0.02, 0.003 * k, 0.004, 1.5], 0.5, -0.25))
    cmd = S.serialize_message(T.motor_torque_command(k * 250_000, 0.1 * k))
    for b in (js, cmd):
        sys.stdout.buffer.write(len(b).to_bytes(4, "little") + b)
"""


def _foreign(n: int):
    out = subprocess.run([sys.executable, "-c", _FOREIGN, str(n)], capture_output=True, check=True,
                         timeout=120).stdout
    js, cmd, i = [], [], 0
    while i < len(out):
        m = int.from_bytes(out[i:i + 4], "little")
        (js if len(js) == len(cmd) else cmd).append(bytes(out[i + 4:i + 4 + m]))
        i += 4 + m
    return js, cmd


def _parse_bench(n: int, rounds: int):
    from backlash_common import cdr
    js, cmd = _foreign(n)
    cases = {"joint_states": (js, cdr.parse_joint_states_raw, "js"),
             "motor_torque_command": (cmd, cdr.parse_motor_torque_command_raw, "cmd")}
    res = {}
    for name, (msgs, parse, fast) in cases.items():
        lay = cdr._fast(fast)
        hits = sum(lay.parse(m) is not None for m in msgs)
        tp, tg = [], []
        for _ in range(rounds):
            t0 = time.perf_counter()
            for m in msgs:
                parse(m)
            t1 = time.perf_counter()
            for m in msgs:
                cdr.decode_joint_state(m)
            t2 = time.perf_counter()
            tp.append((t1 - t0) / len(msgs) * 1e6)
            tg.append((t2 - t1) / len(msgs) * 1e6)
        res[name] = {"fast_hits": round(hits / len(msgs), 4), "parse_us": round(statistics.median(tp), 3),
                     "generic_us": round(statistics.median(tg), 3)}
    return res


def _steal():
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return v[7], sum(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40000, help="messages per round (default 40000)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds per layout (default 5)")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    a = ap.parse_args(argv)
    if a.n < 100 or a.rounds < 1:
        ap.error("--n must be >= 100 and --rounds >= 1")
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from backlash_msgs.msg import ControllerState, GearState
    from sensor_msgs.msg import JointState
    from backlash_common import cdr, topics as T

    old_gear = JointState(name=T.GEAR_NAMES, position=[0.0] * 4)
    old_cs = JointState(name=T.CONTROLLER_STATE_NAMES, position=[0.0] * 3)
    layouts = {   # name: (message type for the publisher, topic, packer)
        "gear_state JointState": (JointState, "g_old", cdr.CdrTemplate(old_gear, [("position", i) for i in range(4)]).pack,
                                  lambda k: (k * 250_000, 0.01, 0.002, 1.0, 3.0)),
        "gear_state GearState": (GearState, "g_new", cdr.GearStateCdr().pack,
                                 lambda k: (k * 250_000, 0.01, 0.002, 1.0, 3.0)),
        "controller_state JointState": (JointState, "c_old",
                                        cdr.CdrTemplate(old_cs, [("position", i) for i in range(3)]).pack,
                                        lambda k: (k * 250_000, 1.0, 0.0, 2e-5)),
        "controller_state ControllerState": (ControllerState, "c_new", cdr.ControllerStateCdr(250_000).pack,
                                             lambda k: (k * 250_000, 1, False, 2e-5, 1.5, 0.25)),
    }
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    load0, (st0, tot0) = os.getloadavg()[0], _steal()
    res = {name: {"pack_us": [], "publish_us": [], "bytes": 0} for name in layouts}
    try:
        node = rclpy.create_node("bench_msgs", context=ctx)
        pubs = {}
        for name, (typ, topic, _p, _a) in layouts.items():
            pubs[name] = node.create_publisher(typ, topic, T.qos(T.GEAR_STATE))
        for _ in range(a.rounds):
            for name, (_t, _topic, pack, args) in layouts.items():
                argv_ = [args(k) for k in range(a.n)]
                t0 = time.perf_counter()
                for x in argv_:
                    pack(*x)
                t1 = time.perf_counter()
                pub = pubs[name].publish
                for x in argv_:
                    pub(pack(*x))
                t2 = time.perf_counter()
                r = res[name]
                r["pack_us"].append((t1 - t0) / a.n * 1e6)
                r["publish_us"].append((t2 - t1) / a.n * 1e6)
                r["bytes"] = len(pack(*argv_[0]))
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    parse = _parse_bench(min(a.n, 20000), a.rounds)
    st1, tot1 = _steal()
    out = {name: {"bytes": r["bytes"], "pack_us": round(statistics.median(r["pack_us"]), 3),
                  "pack_publish_us": round(statistics.median(r["publish_us"]), 3)} for name, r in res.items()}
    meta = {"n": a.n, "rounds": a.rounds, "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)],
            "steal_percent": round(100.0 * (st1 - st0) / max(1, tot1 - tot0), 2)}
    if a.json:
        print(json.dumps({"layouts": out, "parse": parse, **meta}))
    else:
        print(f"{'layout':34s} {'bytes':>5s} {'pack [us]':>10s} {'pack+publish [us]':>18s}")
        for name, r in out.items():
            print(f"{name:34s} {r['bytes']:5d} {r['pack_us']:10.3f} {r['pack_publish_us']:18.3f}")
        print(f"{'read (another process serialized)':34s} {'fast path':>9s} {'parse [us]':>10s} {'generic [us]':>12s}")
        for name, r in parse.items():
            print(f"{name:34s} {100 * r['fast_hits']:8.1f}% {r['parse_us']:10.3f} {r['generic_us']:12.3f}")
        print(f"load average {meta['load_average'][0]} -> {meta['load_average'][1]}, steal {meta['steal_percent']} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

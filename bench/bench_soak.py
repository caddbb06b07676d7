"""Soak: a long run through the nodes with the recorder, on the sim clock (lockstep) and on the
wall clock: every sample in the bag, no message lost, resident memory of every process flat.

Each run is ``backlash run`` (``launch.run``: plant, controller, profile and recorder, each its own
process) on a scenario of ``--seconds`` (default 60 s) whose reference reverses every 0.5 s
between +-100 rad/s and whose load steps every 1.3 s (so 120 reference and 46 load breakpoints:
the profile windows and the receivers' pruning are exercised all along). While it runs, the
resident set size (VmRSS, /proc) of every node process is sampled twice a second. Reported:

* *samples*: distinct joint_states stamps in the bag against the plant's samples (all of them:
  0..steps), *commands*: distinct motor_torque_command stamps against the controller's computed
  samples, *gear_state* / *controller_state*: messages in the bag against the nodes' published
  counters; *lost* = published - in the bag, over all four;
* per process: RSS after the first ``--settle`` seconds (default 5 s) of the plant's run, its
  maximum from then to the plant's last sample, and the growth between them (target: < 5 %);
* wall time, steps per second, the host's CPU steal over the run (/proc/stat; this VM is shared:
  read the wall clock's figures with it), the load average before the run.

    .venv/bin/python bench/bench_soak.py [--seconds 60] [--clock sim,wall] [--controller pi] [--json]

Exit status 1 if a sample or a message is missing or a process grew by 5 % or more.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from scratch import ros_log_dir  # noqa: E402
ros_log_dir()

import numpy as np  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ROLES = {"backlash_plant.plant_node": "plant", "backlash_pi.pi_node": "controller",
         "backlash_mpc.mpc_node": "controller", "backlash_tools.profile_node": "profile",
         "backlash_tools.recorder_node": "recorder"}
MARK = "BACKLASH_SOAK_MARK"


def scenario_file(seconds: float, folder: Path) -> Path:
    ref = [{"t": round(0.5 * i, 6), "value": 100.0 if i % 2 == 0 else -100.0} for i in range(int(seconds / 0.5))]
    load = [{"t": round(1.3 * i, 6), "value": 0.0 if i % 2 == 0 else -5.0} for i in range(int(seconds / 1.3) + 1)
            if 1.3 * i < seconds]
    data = {"name": f"soak_{seconds:g}s", "duration": float(seconds), "initial": {"type": "rest"},
            "reference": ref, "load_torque": load}
    path = folder / "soak.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class RssSampler(threading.Thread):
    """VmRSS (kB) of the processes carrying MARK=mark in their environment, every ``every`` s."""

    def __init__(self, mark: str, every: float = 0.5):
        super().__init__(daemon=True)
        self.mark = f"{MARK}={mark}".encode()
        self.every = every
        self.samples = []            # (monotonic s, role, pid, rss kB)
        self.stop = threading.Event()
        self.pids = {}

    def _scan(self):
        for d in Path("/proc").iterdir():
            if not d.name.isdigit() or int(d.name) in self.pids:
                continue
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                if not any(m in cmd for m in ROLES):
                    continue
                if self.mark not in (d / "environ").read_bytes():
                    continue
            except OSError:
                continue
            role = next(r for m, r in ROLES.items() if m in cmd)
            self.pids[int(d.name)] = role

    def run(self):
        last_scan = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - last_scan > 1.0:
                self._scan()
                last_scan = now
            for pid, role in list(self.pids.items()):
                try:
                    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                        if line.startswith("VmRSS:"):
                            self.samples.append((now, role, pid, int(line.split()[1])))
                            break
                except OSError:
                    pass
            self.stop.wait(self.every)


def bag_counts(bag: Path) -> dict:
    from backlash_common import topics as T
    from backlash_tools.bag import BagReader
    from backlash_tools.bag.columns import raw_topics
    from backlash_tools.columnar import decode_joint_states
    out = {}
    with BagReader(bag) as r:
        topics = [t for t in (T.JOINT_STATES, T.MOTOR_TORQUE_COMMAND, T.GEAR_STATE, T.CONTROLLER_STATE)
                  if t in r.topics]
        raws = raw_topics(r, topics)
    for t in topics:
        if t in (T.GEAR_STATE, T.CONTROLLER_STATE):       # backlash_msgs: counted, not decoded
            out[t] = {"messages": int(len(raws[t]))}
            continue
        stamps = np.concatenate([g.stamp for g in decode_joint_states(raws[t])]) if len(raws[t]) else np.array([])
        out[t] = {"messages": int(len(raws[t])), "distinct": int(len(np.unique(stamps)))}
    return out


def soak(clock: str, seconds: float, controller: str, settle: float, folder: Path) -> dict:
    from backlash_common.scenario import load_scenario
    from backlash_tools.launch import run
    from backlash_common import topics as T
    sc = load_scenario(scenario_file(seconds, folder))
    mark = uuid.uuid4().hex
    os.environ[MARK] = mark
    sampler = RssSampler(mark)
    bag = folder / f"bag_{clock}"
    load = os.getloadavg()
    sampler.start()
    t0 = time.monotonic()
    try:
        facts = run(sc, controller, bag, clock=clock, logs=str(folder / f"logs_{clock}"),
                    timeout=120.0 + (3.0 if clock == "wall" else 0.02 * sc.n_steps) * (1 if clock == "sim" else seconds))
    finally:
        sampler.stop.set()
        sampler.join()
        os.environ.pop(MARK, None)
    total = time.monotonic() - t0
    st = facts.get("stats", {})
    plant, ctrl = st.get("plant", {}), st.get(controller, {})
    counts = bag_counts(bag)
    J, C, G, S = T.JOINT_STATES, T.MOTOR_TORQUE_COMMAND, T.GEAR_STATE, T.CONTROLLER_STATE
    published = {J: plant.get("sample", -1) + 1, C: ctrl.get("samples"), G: plant.get("gear_state_published"),
                 S: ctrl.get("state_published")}
    in_bag = {J: counts[J]["distinct"], C: counts[C]["distinct"], G: counts[G]["messages"],
              S: counts[S]["messages"]}
    lost = {t: (published[t] - in_bag[t]) if published[t] is not None else None for t in published}
    # memory over the run: from `settle` s after the plant's sample 0 to its last sample (the plant
    # process's end less its stop; the final reports after it are not the loop's); the RSS there
    # first, its maximum, the growth between them
    rss = {}
    samples = sampler.samples
    t_gone = max((t for t, r, _, _ in samples if r == "plant"), default=t0 + total)
    run_wall = plant.get("run_wall_time") or facts.get("plant_wall_time") or total
    t_run0, t_run1 = t_gone - run_wall - 1.0, t_gone - 1.0
    for role in sorted({r for _, r, _, _ in samples}):
        xs = [(t, v) for t, r, _, v in samples if r == role]
        after = [(t, v) for t, v in xs if t_run0 + settle <= t <= t_run1]
        if not after:
            continue
        base = after[0][1]
        peak = max(v for _, v in after)
        last = after[-1][1]
        during = [(t, v) for t, v in xs if t_run0 <= t <= t_run1]
        step = max(1, len(during) // 12)
        rss[role] = {"start_mb": xs[0][1] / 1024, "settled_mb": base / 1024, "peak_mb": peak / 1024,
                     "last_mb": last / 1024, "growth": (peak - base) / base, "n": len(after),
                     "series": [(round(t - t_run0, 1), round(v / 1024, 1)) for t, v in during[::step]]}
    return {"clock": clock, "controller": controller, "seconds": seconds, "steps": sc.n_steps,
            "wall_time": facts.get("plant_wall_time"), "total_wall_time": total,
            "steps_per_second": plant.get("steps_per_second"), "steal": facts.get("steal"), "load_before": load,
            "published": published, "in_bag": in_bag, "lost": lost, "rss": rss,
            "deadline_met_share": plant.get("deadline_met_share") if clock == "wall" else None,
            "controller_stray": ctrl.get("stray_states"), "controller_restarts": ctrl.get("stream_restarts")}


def table(results) -> str:
    lines = ["| clock | steps | wall s | steps/s | steal | samples in bag | commands in bag | lost | "
             "RSS settled -> peak (growth) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        from backlash_common import topics as T
        mem = "; ".join(f"{k} {v['settled_mb']:.0f} -> {v['peak_mb']:.0f} MB ({100 * v['growth']:+.1f} %)"
                        for k, v in r["rss"].items())
        steal = "" if r["steal"] is None else f"{100 * r['steal']:.1f} %"
        lost = sum(v for v in r["lost"].values() if v is not None)
        lines.append(f"| {r['clock']} | {r['steps']} | {r['wall_time']:.1f} | {r['steps_per_second']:.0f} | {steal} | "
                     f"{r['in_bag'][T.JOINT_STATES]}/{r['published'][T.JOINT_STATES]} | "
                     f"{r['in_bag'][T.MOTOR_TORQUE_COMMAND]}/{r['published'][T.MOTOR_TORQUE_COMMAND]} | {lost} | {mem} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--clock", default="sim,wall")
    ap.add_argument("--controller", default="pi", choices=("pi", "mpc"))
    ap.add_argument("--settle", type=float, default=5.0, help="seconds of the run before the RSS baseline")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep the bags and node logs in DIR (new)")
    args = ap.parse_args(argv)
    results = []
    import contextlib
    keep = contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="bench-soak-")
    with keep as d:
        for clock in args.clock.split(","):
            folder = Path(d) / clock
            folder.mkdir(parents=True)
            r = soak(clock, args.seconds, args.controller, args.settle, folder)
            results.append(r)
            print(f"{clock}: {json.dumps(r)}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(results))
    else:
        print(table(results))
    bad = [r for r in results if any(v != 0 for v in r["lost"].values())
           or any(v["growth"] >= 0.05 for v in r["rss"].values())]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

"""Lockstep throughput on the sim clock: steps per second of plant + controller (+ profile).

Set-ups, each for PI and MPC (DAQP; ``--controllers mpc:explicit_c`` the MPC with another solver,
in the processes set-ups):

* ``one-process``: plant, controller and profile nodes in this process on one EventsExecutor;
* ``processes``: each node its own process (``backlash run``'s orchestration), without the
  recorder, not pinned: ``receive`` executor (default: callbacks on the EventsExecutor), the same
  with ``receive`` waitset (each node's loop waits on an rcl wait set and takes its messages
  itself), with plant and controller pinned to CPUs 0 and 1 (``pin``: ``--pin-cpus``), with the
  recorder (``rec``: the per-sample topics in the nodes' batches, record_batch), the same pinned
  (``recpin`` = ``backlash run --pin-cpus``), and with the recorder on
  readers of its own (``recdirect``: a second reader on each per-sample topic);
* the floor, in the same run (``bench/pingpong.py``): a bare two-process rclpy ping-pong, one
  JointState each way, on an EventsExecutor (``executor``) and on a wait set (``waitset``); with
  ``pin`` or ``recpin`` also on the EventsExecutor pinned as they are (ping CPU 0, pong CPU 1).

The figure is the plant's own count: steps done / wall time from sample 0 to the last sample
(start-up and discovery excluded); the ping-pong's round trips per second. Real time is 4000
steps/s (250 us per period). Each row gives its ratio to the EventsExecutor ping-pong measured in
the same run (of the medians, and the median of the ratios round by round: ``--repeat`` rounds, each
runs the floor and every set-up once), and splits its wall time per step into the ping-pong's
round trip, the two computations on the critical path (the plant's exact step, the control law:
means the nodes measure) and the rest (everything else both nodes do per step), with the ratio a
loop that added only the two computations would reach; CPU per step of plant and controller
beside the ping-pong's CPU per round trip of ping and pong. The whole benchmark (floor and loops alike) runs under the PM QoS CPU latency request
that ``backlash run`` holds on the sim clock (``launch.CPU_LATENCY``: idle CPUs poll); ``--no-latency``
runs it all without (``backlash run --no-realtime``).

    .venv/bin/python bench/bench_lockstep.py [--steps N] [--repeat R] [--json] [--no-latency] [--fifo PRIO]
        [--only one,proc,exe,pin,rec,recpin,recdirect]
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

import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def scenario_file(steps: int, tmp: Path) -> Path:
    """The paper's profile (reference reversal at 75 ms, load step at 200 ms), ``steps`` long."""
    dur = steps * 250e-6
    data = {"name": f"bench_{steps}", "duration": round(dur, 9),
            "reference": [{"t": 0.0, "value": -100.0}, {"t": 0.075, "value": 100.0}],
            "load_torque": [{"t": 0.0, "value": 0.0}, {"t": 0.2, "value": -9.0}]}
    p = tmp / f"bench_{steps}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def figures(plant: dict, controller: dict) -> dict:
    """What a row reports of one run: steps/s, and per step (s) the plant's exact step
    (``step_time_mean``), the control law (``compute_time_mean``) and each node's CPU (one-process:
    both are the one process's)."""
    return {"steps_per_second": plant["steps_per_second"], "plant_step": plant["step_time_mean"],
            "control_law": controller["compute_time_mean"], "plant_cpu": plant.get("cpu_per_step"),
            "controller_cpu": controller.get("cpu_per_sample")}


def one_process(path: Path, kind: str, domain: int) -> dict:
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from backlash_plant.plant_node import PlantNode
    from backlash_tools.profile_node import ProfileNode
    if kind == "pi":
        from backlash_pi.pi_node import PINode as Ctrl
    else:
        from backlash_mpc.mpc_node import MPCNode as Ctrl

    def ov(**kw):
        return [Parameter(k, value=v) for k, v in kw.items()]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    ex = EventsExecutor(context=ctx)
    nodes = [ProfileNode(context=ctx, parameter_overrides=ov(scenario=str(path))),
             Ctrl(context=ctx, parameter_overrides=ov(scenario=str(path), wait_for_profile=True)),
             PlantNode(context=ctx, parameter_overrides=ov(scenario=str(path), wait_for_profile=True,
                                                           wait_for_subscribers=1))]
    plant = nodes[-1]
    for n in nodes:
        ex.add_node(n)
    try:
        t_end = time.monotonic() + 120
        while not plant.done and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        st = figures(plant.stats(), nodes[1].stats())
    finally:
        for n in nodes:
            ex.remove_node(n)
            n.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=ctx)
    if not plant.done:
        raise RuntimeError(f"one-process run stalled at sample {plant.k}")
    return st


def processes(path: Path, kind: str, domain: int, record: bool, tmp: Path, pin: bool = False,
              receive: str = "executor", record_batch: bool = True, realtime: bool = True) -> dict:
    from backlash_tools.run import run
    from backlash_common.scenario import load_scenario
    ctrl, _, solver = kind.partition(":")          # mpc:explicit_c: the MPC with that solver
    out = tmp / f"bag_{ctrl}_{time.monotonic_ns()}"
    np_ = {r: {"receive": receive} for r in ("plant", "controller")}
    facts = run(load_scenario(path), ctrl, out, domain_id=domain, record=record, pin_cpus=pin, node_params=np_,
                record_batch=record_batch, realtime=realtime, solver=solver or None)
    import shutil
    shutil.rmtree(out, ignore_errors=True)
    return figures(facts["stats"]["plant"], facts["stats"][ctrl])


def pingpong(steps: int, domain: int, mode: str, tmp: Path, pin: bool = False) -> dict:
    """bench/pingpong.py (two processes): round trips per second, CPU per round trip of ping and pong;
    ``pin``: ping on CPU 0 and pong on CPU 1, as ``--pin-cpus`` pins plant and controller."""
    import subprocess
    from backlash_tools.orchestration import node_env, use_fastdds_profile
    env, _ = node_env(domain)
    use_fastdds_profile(env, tmp)
    script = str(REPO / "bench" / "pingpong.py")
    out = tmp / f"pp_{time.monotonic_ns()}.json"
    args = ["--steps", str(steps), "--domain", str(domain), "--mode", mode]
    out_pong = out.with_suffix(".pong.json")
    def on(cpu):
        return (lambda: os.sched_setaffinity(0, {cpu})) if pin else None
    pong = subprocess.Popen([sys.executable, script, "pong", "--out", str(out_pong)] + args, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=on(1))
    try:
        subprocess.run([sys.executable, script, "ping", "--out", str(out)] + args, env=env, timeout=180,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, preexec_fn=on(0))
    finally:
        try:                           # the pong ends itself after the last answer
            pong.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pong.kill()
            pong.wait()
    res = json.loads(out.read_text())
    if "round_trips_per_s" not in res:
        raise SystemExit(f"bench_lockstep: the ping-pong did not finish its {steps} round trips in 120 s")
    pong_cpu = json.loads(out_pong.read_text())["cpu_per_round_trip"] if out_pong.exists() else None
    return {"steps_per_second": res["round_trips_per_s"], "ping_cpu": res["cpu_per_round_trip"], "pong_cpu": pong_cpu}


def _median(runs: list, key: str):
    v = [r[key] for r in runs if r.get(key) is not None]
    return statistics.median(v) if v else None


def _us(x) -> str:
    return "-" if x is None else f"{x * 1e6:.1f}"


def breakdown(rate: float, floor_rate: float, runs: list) -> dict:
    """A loop's wall time per step [s] against the ping-pong's round trip: ``step`` = ``floor_step`` +
    ``plant_step`` + ``control_law`` (both on the critical path: the plant cannot step before the
    command, the controller not compute before the sample) + ``rest`` (everything else both nodes
    do); ``ceiling``: the ratio to the floor of a loop that added only the two computations."""
    out = {k: _median(runs, k) for k in ("plant_step", "control_law", "plant_cpu", "controller_cpu")}
    step, floor_step = 1.0 / rate, 1.0 / floor_rate
    computed = out["plant_step"] + out["control_law"]
    out.update(step=step, floor_step=floor_step, rest=step - floor_step - computed,
               ceiling=floor_step / (floor_step + computed))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=4000, help="steps per run (default 4000 = 1 s simulated)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("BENCH_DOMAIN_ID", "79")))
    ap.add_argument("--only", default=None, help="comma-separated set-ups: one, proc, exe, pin, rec, recpin, recdirect "
                    "(floor: the floor only; it is measured in every run)")
    ap.add_argument("--controllers", default="pi,mpc",
                    help="comma-separated: pi, mpc (DAQP), mpc:SOLVER (e.g. mpc:explicit_c; not with one-process)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-latency", action="store_true", help="no PM QoS CPU latency request (idle CPUs may halt)")
    ap.add_argument("--fifo", type=int, default=0, metavar="PRIO",
                    help="run the whole benchmark under SCHED_FIFO PRIO (every process inherits it: floor, "
                         "nodes, recorder; as `chrt -f PRIO`); 0: normal scheduling (default)")
    a = ap.parse_args(argv)
    if a.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.fifo))
        except (OSError, ValueError) as exc:
            raise SystemExit(f"bench_lockstep: --fifo {a.fifo}: {exc}") from None
    from backlash_common.realtime import CpuLatencyRequest
    from backlash_tools.launch import CPU_LATENCY
    latency = None
    if not a.no_latency:
        try:
            latency = CpuLatencyRequest(CPU_LATENCY)    # held until this process exits
        except OSError as exc:
            print(f"bench_lockstep: no CPU latency request ({exc.strerror}); measuring without", file=sys.stderr)
    tmp = Path(scratch("bench-lockstep-"))
    path = scenario_file(a.steps, tmp)
    setups = [("one-process", "one"), ("processes", "proc"), ("processes, receive waitset", "exe"),
              ("processes, pinned CPUs", "pin"), ("processes + recorder", "rec"),
              ("processes + recorder, pinned CPUs", "recpin"), ("processes + recorder, own readers", "recdirect")]
    rows = []
    floor = {}
    from backlash_common.stats import StealMeter
    from hostspeed import calibrate
    speed = calibrate()
    steal = StealMeter()
    steal.start()
    # rounds: every set-up once per round, the floor first (set-ups alternate, as bench_wall
    # --repeat: this machine's speed drifts between minutes more than set-ups differ)
    todo = [("-", mode, f"floor: ping-pong, {mode}") for mode in ("executor", "waitset")]
    pinned = [k for k in ("pin", "recpin") if not a.only or k in a.only.split(",")]
    if pinned and 0 in os.sched_getaffinity(0) and 1 in os.sched_getaffinity(0):
        todo.append(("-", "pinned", "floor: ping-pong, executor, pinned CPUs"))
    todo += [(kind, key, label) for kind in a.controllers.split(",") for label, key in setups
             if (not a.only or key in a.only.split(",")) and not (key == "one" and ":" in kind)]
    runs = {t: [] for t in todo}
    for _ in range(a.repeat):
        for t in todo:
            kind, key, _label = t
            if kind == "-":
                runs[t].append(pingpong(a.steps, a.domain_id, "executor" if key == "pinned" else key, tmp,
                                        pin=key == "pinned"))
            elif key == "one":
                runs[t].append(one_process(path, kind, a.domain_id))
            else:
                runs[t].append(processes(path, kind, a.domain_id, key in ("rec", "recpin", "recdirect"), tmp,
                                         pin=key in ("pin", "recpin"), receive="waitset" if key == "exe" else "executor",
                                         record_batch=key != "recdirect", realtime=not a.no_latency))
    for t in todo:
        kind, key, label = t
        vals = [r["steps_per_second"] for r in runs[t]]
        row = {"controller": kind, "setup": label, "steps": a.steps, "runs": vals,
               "median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        rows.append(row)
        if kind == "-":
            floor[key] = row["median"]
            row.update(ping_cpu=_median(runs[t], "ping_cpu"), pong_cpu=_median(runs[t], "pong_cpu"))
            if not a.json:
                print(f"floor ping-pong {key:8s}      round trips/s median {row['median']:7.0f}  (min {row['min']:.0f}, "
                      f"max {row['max']:.0f}); CPU per round trip ping {_us(row['ping_cpu'])} / pong "
                      f"{_us(row['pong_cpu'])} us", flush=True)
            continue
        pp = [r["steps_per_second"] for r in runs[todo[0]]]
        row.update(vs_floor=row["median"] / floor["executor"], vs_waitset_floor=row["median"] / floor["waitset"],
                   vs_floor_paired=statistics.median(v / f for v, f in zip(vals, pp)),
                   **breakdown(row["median"], floor["executor"], runs[t]))
        if key in ("pin", "recpin") and "pinned" in floor:
            row["vs_pinned_floor"] = row["median"] / floor["pinned"]
        if not a.json:
            r = row
            print(f"{kind:4s} {label:29s} steps/s median {r['median']:7.0f}  (min {r['min']:.0f}, "
                  f"max {r['max']:.0f}, {a.repeat} runs of {a.steps} steps)  "
                  f"{r['median'] / 4000:.2f}x real time, {r['vs_floor']:.2f}x the ping-pong "
                  f"({r['vs_waitset_floor']:.2f}x the wait-set one; round by round {r['vs_floor_paired']:.2f}x"
                  + (f"; {r['vs_pinned_floor']:.2f}x the pinned one" if "vs_pinned_floor" in r else "") + ")")
            print(f"     per step {_us(r['step'])} us = the ping-pong's {_us(r['floor_step'])} + plant step "
                  f"{_us(r['plant_step'])} + control law {_us(r['control_law'])} + the rest {_us(r['rest'])} "
                  f"(nothing but the two: {r['ceiling']:.2f}x); CPU per step plant {_us(r['plant_cpu'])} / "
                  f"controller {_us(r['controller_cpu'])} us", flush=True)
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    steal.stop()
    if a.json:
        json.dump({"rows": rows, "loadavg": load, "cpus": os.cpu_count(), "floor": floor, "steal": steal.share,
                   "host_speed": speed, "cpu_dma_latency": latency.us if latency else None, "fifo": a.fifo}, sys.stdout)
        print()
    else:
        print(f"load average {load}, {os.cpu_count()} CPUs, host CPU steal {100 * (steal.share or 0):.1f} %, "
              f"host speed {speed['python_us']:.0f} / {speed['numpy_us']:.0f} us (bench/hostspeed.py), "
              f"CPU latency request {'none' if latency is None else f'{latency.us} us'}, "
              f"{f'SCHED_FIFO {a.fifo}' if a.fifo else 'normal scheduling'}; "
              "goals: >= 0.9x the ping-pong without the recorder, >= 0.75x with it")
    return 0


if __name__ == "__main__":
    sys.exit(main())

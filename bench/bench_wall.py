"""Wall clock: ``backlash run --clock wall`` (separate processes plus the recorder), measured.

Each run reports, from the nodes' own counters (``backlash_tools.deadlines``) and the bag:

* *met*: share of the intervals k >= N whose command (computed from sample k-N) had arrived at the
  plant's tick k (the rest held the previous command: a deadline miss); *zero*: zero-torque steps;
* plant tick jitter (tick start - its absolute deadline) median / p99 / max, round trip
  (sample k published -> command of k received by the plant) median / p99;
* CPU per period (process CPU time, every thread) of plant and controller;
* where the misses came from: samples the plant stepped but did not publish (a long catch-up),
  samples the controller skipped (too late), commands that arrived after their deadline;
* the host's CPU steal over the run (/proc/stat) and the load average before it: this machine is a
  VM shared with other work, every wall-clock figure must be read with them; and, once before the
  runs, the host's speed (``bench/hostspeed.py``: steal does not show all a host takes);
* the paper's claims (rebounds, max impact speed) and *= sim*: the samples up to which the bag equals
  ``backlash sim --control-delay N`` bit for bit (all of them when no deadline changed the torque).

A run that fails (a node that did not start or exited: ``RunError``) or whose bag is unreadable
is a row that says why (``run_error``, ``bag_error``), and the benchmark goes on.

Set-ups (``--runs``, comma-separated; default all but the 60 s ones and the hog; ``--scenario
paper_fig3_steady`` or ``paper_fig3_encoders`` runs every one on that scenario instead of
paper_fig3; the encoders' scenario has its own control delay, 1):

    paper-pi, paper-mpc       paper_fig3 (0.4 s), defaults: delay 2, real-time scheduling; the MPC
                              with the node's defaults (DAQP, no plan)
    default-mpc               paper-mpc with the solver and plan `backlash run --clock wall` chooses
                              (backlash_tools.wall_defaults: explicit_c, command_plan 16, given a C
                              compiler); hogdefault-mpc, longdefault-mpc, longhogdefault-mpc,
                              delay1default-mpc: the same in hog-mpc, long-mpc, longhogplan-mpc
                              and delay1-mpc; delay2default-mpc: with --control-delay 2 (the
                              default delay of paper_fig3, not of the encoders' scenario)
    delay1-pi, delay1-mpc     the same with --control-delay 1
    explicitc-mpc             paper-mpc with the explicit law in generated C (solver:=explicit_c)
    direct-pi, direct-mpc     the recorder with readers of its own on the per-sample topics (as
                              before record_batch: a second reliable reader on each)
    nort-pi                   --no-realtime (no SCHED_FIFO, no pinning, no mlockall)
    nolock-pi, noaff-pi       real time without lock_memory / with cpu_affinity every CPU (the
                              default since plant and controller are no longer pinned)
    pin-pi, pin-mpc           paper-* with --pin-cpus (plant on the first CPU, controller on the
                              second: the default before)
    nolatency-pi, -mpc        real time without the plant's PM QoS CPU latency request
                              (cpu_dma_latency:=-1: idle CPUs may halt)
    recfifo-pi                the recorder at SCHED_FIFO 40 (below the loop, above everything else)
    margin-pi, margin-mpc     paper-* with the plant's wake_margin (--wake-margin, default 40 us:
                              sleep to 40 us before each deadline, busy-wait the rest)
    marginlong-pi, -mpc       long-* with the same wake margin; margindefault-mpc,
                              marginlongdefault-mpc: default-mpc and longdefault-mpc with it
    timer-pi                  the previous loop design: plant on a 4 kHz rclpy timer, controller
                              on its own 4 kHz timer (wall_loop:=timer, trigger:=timer)
    floor                     bench/wall_floor.py: the same loop with nothing in it (no physics, no
                              controller, one topic each way), delay 2 and 1 from one run, with a
                              recorder reading both topics (a second reader on each)
    floornorec                the same without the recorder: one reader per topic, as the stack
                              has with record_batch
    sleepfloor                the plant's deadline sleep alone (a 4 kHz clock_nanosleep loop at its
                              FIFO priority, latency request and timer slack): the floor of the tick
                              jitter, --floor-seconds long
    long-pi, long-mpc         60 s: the paper's profile, then held (--seconds-long)
    longdirect-pi, -mpc       the same with the recorder's own readers (as direct-*)
    hog-pi, hog-mpc           paper_fig3 while a SCHED_FIFO 70 hog takes --hog of each CPU in 2 ms
                              bursts (emulated steal: the CPU is gone for the loop, as under a host
                              that steals it)
    hogdelay-pi, -mpc         hog-* with --control-delay --hog-delay (default 12 samples, 3 ms: a
                              deadline past the hog's 2 ms bursts)
    longhog-pi, -mpc          long-* under the same hog, with --hog-delay
    longnoaff-pi, -mpc        long-* as noaff-*; longpin-*: as pin-*
    hogpin-pi, -mpc           hogdelay-* with --pin-cpus
    hognoaff-pi, -mpc         hogdelay-* with cpu_affinity every CPU (as noaff-*)
    plan-mpc, planc-mpc       paper-mpc with the closed-loop plan (--command-plan --plan, default 8);
                              planc: with the explicit law in generated C
    hogplan-mpc, hogplanc-mpc hog-mpc (default delay) with the plan; longhogplan-mpc, longhogplanc-mpc:
                              longhog-mpc at the default delay with the plan; longplanc-mpc: long-mpc
                              with the plan in C

    .venv/bin/python bench/bench_wall.py [--runs ...] [--repeat R] [--json]

``--repeat R`` runs the list R times over (A B A B: the host's speed drifts within minutes).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
from scratch import ros_log_dir, scratch  # noqa: E402
ros_log_dir()

import numpy as np  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_RUNS = "paper-pi,paper-mpc,delay1-pi,delay1-mpc,nort-pi,nolock-pi,pin-pi,nolatency-pi,recfifo-pi,timer-pi,floor,sleepfloor"

_HOG = """
import os, sys, time
cpu, share, prio = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
os.sched_setaffinity(0, {cpu})
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
except OSError:
    pass
busy, period = 0.002, 0.002 / share
t_end = time.monotonic() + float(sys.argv[4])
while time.monotonic() < t_end:
    t0 = time.monotonic()
    while time.monotonic() - t0 < busy:
        pass
    time.sleep(period - busy)
"""


def long_scenario(seconds: float, tmp: Path, base: str = "paper_fig3") -> Path:
    """The profile of scenario ``base`` (the paper's: reversal at 75 ms, load step at 200 ms), then
    held, ``seconds`` long."""
    data = yaml.safe_load((REPO / "scenarios" / f"{base}.yaml").read_text())
    data["name"] = f"{base}_{seconds:g}s"
    data["duration"] = float(seconds)
    data.pop("description", None)
    p = tmp / "long.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def equal_to_sim(bag, scenario, kind: str, delay: int, solver=None) -> int:
    """Number of leading samples at which the bag's states and commands equal ``backlash sim
    --control-delay N [--solver S]`` bit for bit."""
    sys.path.insert(0, str(REPO / "tests"))
    from support import read_bag
    from backlash_tools.sim import simulate
    js, _gs, cmd, _cs = read_bag(bag)
    res = simulate(scenario, kind, control_delay=delay, solver=solver)
    pns = scenario.period_ns
    n = len(res.T_m)
    for k in range(n + 1):
        m = js.get(k * pns)
        if m is None:
            return k
        m = m[0]
        if [m.velocity[0], m.velocity[1], m.position[0], m.position[1]] != list(res.x[k, :4]):
            return k
        if k < n and (k * pns not in cmd or cmd[k * pns][0].effort[0] != res.T_cmd[k]):
            return k
    return n + 1


def one_run(path: Path, kind: str, tmp: Path, domain: int, delay=None, realtime=True, node_params=None,
            recorder_priority=0, record_batch=True, pin_cpus=False) -> dict:
    from backlash_common.scenario import load_scenario
    from backlash_common.validation import ConfigError
    from backlash_tools.deadlines import summary
    from backlash_tools.launch import run
    from backlash_tools.metrics import compute_metrics
    from backlash_tools.orchestration import RunError
    from backlash_tools.recording import read_trace
    sc = load_scenario(path)
    out = tmp / f"bag_{kind}_{time.monotonic_ns()}"
    load = os.getloadavg()[0]
    try:
        facts = run(sc, kind, out, domain_id=domain, clock="wall", control_delay=delay, realtime=realtime,
                    node_params=node_params, recorder_priority=recorder_priority, record_batch=record_batch,
                    pin_cpus=pin_cpus)
    except RunError as exc:
        # a run that failed (a node that did not start, or exited): a row that says why, with the
        # node's log tail, not the end of the benchmark and of the rows measured before it
        _rm(out)
        return {"run_error": str(exc), "loadavg": load, "expected": sc.n_steps + 1}
    plant, ctrl = facts["stats"]["plant"], facts["stats"].get(kind, {})
    rt = summary(plant, ctrl, sc.period, steal=facts.get("steal"), steal_burst=facts.get("steal_burst"),
                 watchdog_stretches=facts.get("watchdog_stretches"))
    row = {k: rt[k] for k in ("control_delay", "deadlines", "deadline_misses", "deadline_met_share",
                              "zero_torque_steps", "tick_jitter_median", "tick_jitter_p99", "tick_jitter_max",
                              "round_trip_median", "round_trip_p99", "plant_cpu_per_period",
                              "controller_cpu_per_period", "steal", "steal_burst", "watchdog_stretches",
                              "missed_periods")}
    row["loadavg"] = load
    try:
        trace = read_trace(out)
    except ConfigError as exc:
        # a bag without the samples (the run itself would fail as incomplete): a row that says so,
        # not the end of the benchmark
        row.update(bag_error=str(exc), expected=sc.n_steps + 1)
        _rm(out)
        return row
    m = compute_metrics(trace)
    row.update(rebounds=m["rebounds"], max_impact_speed=m["max_impact_speed"],
               final_speed_error=m["final_speed_error"], samples=int(len(trace.t)),
               expected=sc.n_steps + 1, equal_to_sim=equal_to_sim(out, sc, kind, rt["control_delay"],
                                         (node_params or {}).get("controller", {}).get("solver")),
               plant_tick_cpu=plant.get("tick_cpu_per_period"), plant_loop_cpu=plant.get("loop_cpu_per_period"),
               controller_backlog_max=ctrl.get("backlog_max"))
    # where the misses came from: samples the controller skipped or never got, commands late
    row.update({k: plant.get(k, 0) for k in ("unpublished_samples", "late_commands", "dropped_periods")},
               skipped_samples=ctrl.get("skipped_samples", 0))
    _rm(out)
    return row


def floor_run(seconds: float, tmp: Path, domain: int, recorder_fifo: int = 0, record: bool = True) -> dict:
    from backlash_tools.orchestration import Orchestra, node_env, use_fastdds_profile
    env, _ = node_env(domain)
    env.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")      # as backlash run --clock wall
    use_fastdds_profile(env, tmp)
    orch = Orchestra(env, tmp)
    outp, outc = tmp / "floor_plant.json", tmp / "floor_ctrl.json"
    bag = tmp / f"floor_bag_{time.monotonic_ns()}"
    load = os.getloadavg()[0]
    try:
        if record:
            rec = orch.start("recorder", "backlash_tools.recorder_node", {}, extra=["-o", str(bag), "joint_states",
                                                                                    "motor_torque_command"])
            if recorder_fifo:
                rec.set_fifo(recorder_fifo)
        script = str(REPO / "bench" / "wall_floor.py")
        args = ["--seconds", str(seconds), "--domain", str(domain)]
        c = orch.start_argv("controller", [sys.executable, script, "controller", "--out", str(outc)] + args)
        p = orch.start_argv("plant", [sys.executable, script, "plant", "--out", str(outp),
                                      "--readers", "2" if record else "1"] + args)
        t_end = time.monotonic() + seconds + 60
        while p.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        c.wait(10)
    finally:
        orch.close(first=("plant", "controller"), last=("recorder",), grace=0.5)
    res = json.loads(outp.read_text())
    cres = json.loads(outc.read_text()) if outc.exists() else {}
    _rm(bag)
    return {"control_delay": 2, "deadline_met_share": res["met_share"], "deadlines": res["deadlines"],
            "deadline_misses": res["deadlines"] - res["met"], "tick_jitter_median": res["tick_jitter"].get("median"),
            "tick_jitter_p99": res["tick_jitter"].get("p99"), "tick_jitter_max": res["tick_jitter"].get("max"),
            "round_trip_median": res["round_trip"].get("median"), "round_trip_p99": res["round_trip"].get("p99"),
            "plant_cpu_per_period": res["cpu_per_period"], "controller_cpu_per_period": cres.get("cpu_per_period"),
            "steal": res["steal"], "loadavg": load, "zero_torque_steps": None}


#: the sleep floor (``sleepfloor``): the plant's deadline sleep alone, with its real-time settings
_SLEEP = """
import json, sys, time
from backlash_common.realtime import apply_realtime, sleep_until
from backlash_common.stats import Samples, StealMeter
from backlash_tools.launch import CPU_LATENCY, REALTIME
n = int(float(sys.argv[1]) * 4000)
rt = apply_realtime(REALTIME["plant"], None, True, lambda t: print(t, file=sys.stderr), cpu_dma_latency=CPU_LATENCY)
late, steal = Samples(n), StealMeter()
steal.start()
pns = 250_000
t = time.monotonic_ns() + pns
for _ in range(n):
    sleep_until(t)
    late.add((time.monotonic_ns() - t) * 1e-9)
    t += pns
steal.stop()
print(json.dumps({"jitter": late.summary(), "steal": steal.share, "rt": rt}))
"""


def sleep_floor(seconds: float) -> dict:
    """The floor of the tick jitter: a 4 kHz clock_nanosleep loop at the plant's priority, latency
    request and timer slack, nothing else (its lateness is what any tick of the plant starts with)."""
    load = os.getloadavg()[0]
    out = subprocess.run([sys.executable, "-c", _SLEEP, str(seconds)], capture_output=True, text=True,
                         timeout=seconds + 60, check=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    j = res["jitter"]
    return {"control_delay": None, "tick_jitter_median": j.get("median"), "tick_jitter_p99": j.get("p99"),
            "tick_jitter_max": j.get("max"), "steal": res["steal"], "loadavg": load, "zero_torque_steps": None}


def _rm(p: Path) -> None:
    import shutil
    shutil.rmtree(p, ignore_errors=True)


def hog(share: float, seconds: float):
    procs = []
    for cpu in sorted(os.sched_getaffinity(0))[:2]:
        procs.append(subprocess.Popen([sys.executable, "-c", _HOG, str(cpu), str(share), "70", str(seconds)]))
    return procs


def every_cpu() -> dict:
    """Node parameters giving plant and controller every CPU this process may use (``noaff-*``)."""
    cpus = sorted(os.sched_getaffinity(0))
    return {r: {"cpu_affinity": cpus} for r in ("plant", "controller")}


def fmt(r: dict) -> str:
    def us(v):
        return "-" if v is None else f"{v * 1e6:.0f}"
    pct = (lambda v: "-" if v is None else f"{100 * v:.2f}")
    s = (f"met {pct(r.get('deadline_met_share'))} % (misses {r.get('deadline_misses')}), zero {r.get('zero_torque_steps')}, "
         f"jitter {us(r.get('tick_jitter_median'))}/{us(r.get('tick_jitter_p99'))}/{us(r.get('tick_jitter_max'))} us, "
         f"rtt {us(r.get('round_trip_median'))}/{us(r.get('round_trip_p99'))} us, CPU/period plant "
         f"{us(r.get('plant_cpu_per_period'))} us ctrl {us(r.get('controller_cpu_per_period'))} us, steal "
         f"{pct(r.get('steal'))} %")
    if b := r.get("steal_burst"):
        s += f" (at most {b['seconds'] * 1e3:.0f} ms of one CPU per command timeout)"
    s += f", load {r.get('loadavg', 0):.1f}"
    for w in r.get("watchdog_stretches") or ():
        host = w.get("host_steal")
        s += (f"; zero torque at {w['t']:.3f} s for {w['steps']} steps, host steal "
              + ("/".join(f"{v * 1e3:.0f}" for v in host) + " ms" if host else "-"))
    if "skipped_samples" in r:
        s += (f", unpublished {r['unpublished_samples']} skipped {r['skipped_samples']} "
              f"late {r['late_commands']}")
    if "rebounds" in r:
        s += (f"; rebounds {r['rebounds']}, max impact {r['max_impact_speed']:.3f} rad/s, samples "
              f"{r['samples']}/{r['expected']}, = sim to {r['equal_to_sim']}")
    if "bag_error" in r:
        s += f"; BAG UNREADABLE ({r['bag_error']})"
    if "run_error" in r:
        s += f"; RUN FAILED: {r['run_error']}"
    return s


def plan_params(M: int, in_c: bool) -> dict:
    """The controller's parameters of a *plan* set-up: command_plan M (and the explicit law in C)."""
    return {"controller": dict({"command_plan": M}, **({"solver": "explicit_c"} if in_c else {}))}


def cli_params(kind: str, scenario: Path) -> dict | None:
    """The controller's parameters of a *default* set-up: the solver and plan ``backlash run
    --clock wall`` gives ``kind`` on ``scenario`` (backlash_tools.wall_defaults)."""
    from backlash_common.scenario import load_scenario
    from backlash_tools.wall_defaults import resolve
    c = resolve(load_scenario(scenario), kind, "wall")
    if c.note:
        print(f"note: {c.note}", file=sys.stderr)
    p = {k: v for k, v in (("solver", c.solver), ("command_plan", c.command_plan)) if v is not None}
    return {"controller": p} if p else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default=DEFAULT_RUNS)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--seconds-long", type=float, default=60.0)
    ap.add_argument("--floor-seconds", type=float, default=10.0)
    ap.add_argument("--wake-margin", type=float, default=40e-6, help="margin-* runs: the plant's wake_margin [s]")
    ap.add_argument("--hog", type=float, default=0.2, help="share of each CPU the hog takes (hog-* runs)")
    ap.add_argument("--hog-delay", type=int, default=12,
                    help="hogdelay-* runs: the control delay [samples] (default 12: a deadline of 3 ms, past a 2 ms burst)")
    ap.add_argument("--plan", type=int, default=8, help="*plan* runs: the MPC's command_plan [samples]")
    ap.add_argument("--scenario", default="paper_fig3", choices=("paper_fig3", "paper_fig3_steady", "paper_fig3_encoders"),
                    help="the scenario of every run (long runs: its profile, then held); default paper_fig3")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("BENCH_DOMAIN_ID", "90")))
    ap.add_argument("--wait-load", type=float, default=None, metavar="L",
                    help="before each run wait (at most --wait-max s) until the 1-minute load average is below L")
    ap.add_argument("--wait-max", type=float, default=600.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    from hostspeed import calibrate
    speed = calibrate()
    print(f"host speed: {speed['python_us']:.0f} us Python, {speed['numpy_us']:.0f} us numpy "
          "(bench/hostspeed.py)", flush=True, file=sys.stderr if a.json else sys.stdout)
    tmp = Path(scratch("bench-wall-"))
    margin = {"plant": {"wake_margin": a.wake_margin}}         # margin-*, marginlong-*
    paper = REPO / "scenarios" / f"{a.scenario}.yaml"
    rows = []
    # the set-ups alternate (A B A B, not A A B B): this host's speed drifts within minutes
    for name in [n for _ in range(a.repeat) for n in a.runs.split(",")]:
        setup, _, kind = name.partition("-")
        procs = []
        if a.wait_load is not None:
            t_end = time.monotonic() + a.wait_max
            while os.getloadavg()[0] >= a.wait_load and time.monotonic() < t_end:
                time.sleep(5)
        if setup == "sleepfloor":
            r = sleep_floor(a.floor_seconds)
        elif setup in ("floor", "floornorec"):
            r = floor_run(a.floor_seconds, tmp, a.domain_id, recorder_fifo=int(kind or 0),
                          record=setup == "floor")
        elif setup in ("long", "longdirect", "marginlong", "longhog", "longnoaff", "longpin", "longhogplan",
                       "longhogplanc", "longplanc", "longdefault", "longhogdefault", "marginlongdefault"):
            if setup.startswith("longhog"):
                procs = hog(a.hog, a.seconds_long + 60.0)
                time.sleep(0.5)
            params = margin if setup == "marginlong" else None
            if setup == "longnoaff":
                params = every_cpu()
            if setup.startswith("longhogplan") or setup == "longplanc":
                params = plan_params(a.plan, setup.endswith("c"))
            if setup.endswith("default"):
                params = {**(cli_params(kind, paper) or {}), **(margin if setup.startswith("margin") else {})}
            try:
                r = one_run(long_scenario(a.seconds_long, tmp, a.scenario), kind, tmp, a.domain_id,
                            record_batch=setup != "longdirect", node_params=params,
                            delay=a.hog_delay if setup == "longhog" else None, pin_cpus=setup == "longpin")
            finally:
                for p in procs:
                    p.kill()
                    p.wait()
        else:
            kw = {}
            if setup in ("delay1", "delay1default", "delay2default"):
                kw["delay"] = 2 if setup == "delay2default" else 1
                if setup.endswith("default"):
                    kw["node_params"] = cli_params(kind, paper)
            elif setup == "direct":
                kw["record_batch"] = False
            elif setup == "explicitc":
                kw["node_params"] = {"controller": {"solver": "explicit_c"}}
            elif setup == "nort":
                kw["realtime"] = False
            elif setup == "nolock":
                kw["node_params"] = {r: {"lock_memory": False} for r in ("plant", "controller", "profile")}
            elif setup == "nolatency":
                kw["node_params"] = {"plant": {"cpu_dma_latency": -1}}
            elif setup == "pin":
                kw["pin_cpus"] = True
            elif setup == "noaff":
                kw["node_params"] = every_cpu()
            elif setup == "recfifo":
                kw["recorder_priority"] = 40
            elif setup == "timer":
                kw["node_params"] = {"plant": {"wall_loop": "timer"}, "controller": {"trigger": "timer"}}
            elif setup == "margin":
                kw["node_params"] = margin
            elif setup in ("plan", "planc"):
                kw["node_params"] = plan_params(a.plan, setup == "planc")
            elif setup in ("default", "margindefault"):
                kw["node_params"] = {**(cli_params(kind, paper) or {}), **(margin if setup == "margindefault" else {})}
            elif setup in ("hog", "hogdelay", "hognoaff", "hogpin", "hogplan", "hogplanc", "hogdefault"):
                if setup.startswith("hogplan"):
                    kw["node_params"] = plan_params(a.plan, setup == "hogplanc")
                if setup == "hogdefault":
                    kw["node_params"] = cli_params(kind, paper)
                if setup in ("hogdelay", "hognoaff", "hogpin"):
                    kw["delay"] = a.hog_delay
                kw["pin_cpus"] = setup == "hogpin"
                if setup == "hognoaff":
                    kw["node_params"] = every_cpu()
                procs = hog(a.hog, 60.0)
                time.sleep(0.5)
            try:
                r = one_run(paper, kind, tmp, a.domain_id, **kw)
            finally:
                for p in procs:
                    p.kill()
                    p.wait()
        r = dict(r, setup=setup, controller=kind or "-")
        rows.append(r)
        print(f"{name:12s} delay {r.get('control_delay')}: {fmt(r)}", flush=True,
              file=sys.stderr if a.json else sys.stdout)
    if a.json:
        json.dump({"rows": rows, "cpus": os.cpu_count(), "host_speed": speed}, sys.stdout)
        print()
    else:
        print(f"{os.cpu_count()} CPUs; goals: met >= 99 % at steal < 5 %, 0 zero torque, jitter p99 < 50 us, "
              f"CPU/period <= 100 us each")
    return 0


if __name__ == "__main__":
    sys.exit(main())

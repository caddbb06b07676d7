"""The launch of the stack for ``backlash run``: which nodes, with which parameters, in which order,
in which namespace; then waiting for the plant to finish and stopping everything (processes and
clean-up: ``orchestration.py``).

The plan (:func:`plan`: nodes, executables, parameters, remaps, niceness) is also what
launch/backlash.launch.xml starts (tests/test_lifecycle_launch.py keeps the two equal).

The recorder starts first; controller, plant and profile are managed nodes started with
``autostart:=false`` and driven through the standard lifecycle services (orchestration.Graph:
GetState, ChangeState), every call bounded by the run's deadline: all three are configured at
once (a node that fails to configure ends the run with its one-line reason: ConfigError, exit 2;
nothing ran, and the recorder's empty bag is removed); then the controller is activated, and once
every reader is in the graph the profile node (its profile is delivered live to matched readers: a late-joining
transient-local reader can wait seconds for history) and last the plant, which publishes sample 0
only once its subscribers are matched and the profile is complete: every node is active before the
first sample. After the plant's last sample: controller, profile and plant get SIGINT, the recorder
last (after a grace period), so that it has drained. The recorder is a plain node: it must record
from before the first activation to after the last sample, whatever the others' states, and it
commands nothing.

Wall clock: the computational delay N (``control_delay``, at least 1) is given to plant and
controller alike; the nodes run with real-time scheduling as ros2_control's controller_manager
does (:data:`REALTIME`: SCHED_FIFO ordered plant > controller > profile, free on every CPU
unless ``pin_cpus``, memory locked, the plant holding a PM QoS CPU latency request of
:data:`CPU_LATENCY`; the recorder at normal priority, it is buffered), unless ``realtime=False``.

Namespace: every node is started with ``--ros-args -r __ns:=NS`` (its relative topic names then
resolve under NS, the recorder records NS's topics); outside the root namespace the plant does
not publish the global /clock (``publish_clock:=false``: two stacks may share a domain; lockstep
follows the sample stamps and needs no /clock).
"""
from __future__ import annotations

import os
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from backlash_common import topics as T
from backlash_common.validation import ConfigError

from .orchestration import Graph, Orchestra, RunError, node_env, use_fastdds_profile, wait_for

#: the log line prefix of a failed configuration (backlash_common.managed_node.CONFIGURE_FAILED)
CONFIGURE_FAILED = "configure failed: "

CONTROLLER_MODULES = {"mpc": "backlash_mpc.mpc_node", "pi": "backlash_pi.pi_node"}
NODE_MODULES = {"plant": "backlash_plant.plant_node", "profile": "backlash_tools.profile_node",
                "recorder": "backlash_tools.recorder_node", **CONTROLLER_MODULES}
START_DELAY = 0.25        # s the plant waits after its subscribers are matched
GRACE = 0.5               # s between the plant's last sample and stopping the recorder
#: s: plant and controller hand the per-sample topics to the recorder in batches this old at most
#: (node parameter record_batch): 20-40 batches a second per node instead of 4000 messages per topic
RECORD_BATCH = 0.05


def recording(record: bool, record_batch: bool) -> tuple:
    """(batches, direct readers): whether the recorder takes the per-sample topics from the
    nodes' batches, and how many readers of its own it has on each (0 or 1)."""
    batch = bool(record and record_batch)
    return batch, 0 if batch or not record else 1
LOOP_NICE = 5             # niceness of plant, controller and profile on the sim clock (recorder: 0)
#: subscriptions a node has on each profile input (input_subscription.InputSubscription: latched + volatile)
INPUT_SUBS = 2
#: wall clock: SCHED_FIFO priorities (ros2_control's default 50 for the lowest), plant above
#: controller above profile; the recorder stays at normal priority (it is buffered)
REALTIME = {"plant": 60, "controller": 55, "profile": 50}
#: the PM QoS CPU latency request [us] of a real-time run (the plant's on the wall clock, run()'s
#: own on the sim clock): idle CPUs poll instead of halting, so a deadline's timer and a message's
#: arrival wake their thread at once (docs/BENCHMARKS.md: on this VM the wall loop's jitter p99
#: and round trip about halved, CPU per period 20-30 % lower; lockstep 1.3-1.7x the steps/s)
CPU_LATENCY = 0
#: the nodes' parameters of a wall run without real time (--no-realtime): normal scheduling and
#: unlocked memory, where the nodes' own defaults (ros2_control's) are SCHED_FIFO 50 and locked
#: (cpu_dma_latency is off by default)
NO_REALTIME = {"thread_priority": 0, "lock_memory": False}


def realtime_params(role: str, cpus=None, pin: bool = False) -> dict:
    """The real-time node parameters of ``role`` (plant, controller, profile) on the wall clock:
    thread_priority, lock_memory, for the plant cpu_dma_latency CPU_LATENCY (its request covers
    every CPU), and with ``pin`` (``--pin-cpus``) for plant and controller their own CPU when this
    process may use two or more (plant the first, controller the second). Unpinned by default:
    a FIFO thread free on every CPU moves away from a CPU the host (or a hog) takes, a pinned one
    waits (docs/BENCHMARKS.md, "Pinned or free")."""
    out = {"thread_priority": REALTIME[role], "lock_memory": True}
    if role == "plant":
        out["cpu_dma_latency"] = CPU_LATENCY
    if not pin:
        return out
    if cpus is None:
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cpus = []
    if len(cpus) >= 2 and role in ("plant", "controller"):
        out["cpu_affinity"] = [cpus[0] if role == "plant" else cpus[1]]
    return out


def resolve_delay(scenario, clock: str, control_delay=None) -> int:
    """The computational delay of a run: ``control_delay`` (``--control-delay``) if given, else the
    scenario's; on the wall clock at least 1 (default WALL_CONTROL_DELAY; 0 refused, one line)."""
    from backlash_common.node_parameters import WALL_CONTROL_DELAY
    from backlash_common.scenario import MAX_CONTROL_DELAY
    if control_delay is None:
        n = int(getattr(scenario, "control_delay", 0) or 0)
        return n if (clock == "sim" or n >= 1) else WALL_CONTROL_DELAY
    if isinstance(control_delay, bool) or not isinstance(control_delay, int) or not \
            0 <= control_delay <= MAX_CONTROL_DELAY:
        raise ConfigError(f"--control-delay {control_delay!r}: must be an integer in [0, {MAX_CONTROL_DELAY}] samples")
    if clock == "wall" and control_delay == 0:
        raise ConfigError("--control-delay 0: the wall clock needs >= 1 (a real loop cannot apply the command "
                          "of sample k at t_k)")
    return control_delay


@dataclass
class NodePlan:
    """One node of the stack as ``backlash run`` starts it: ``python -m module *extra --ros-args
    -p params -r remaps`` at niceness ``nice``; ``managed``: a lifecycle node (autostart false)."""
    role: str                     # recorder, controller, plant, profile
    name: str                     # the node's name (recorder, mpc, pi, plant, profile)
    module: str
    params: dict
    extra: list = field(default_factory=list)
    remaps: dict = field(default_factory=dict)
    nice: int = 0
    managed: bool = True

    @property
    def package(self) -> str:
        return self.module.split(".")[0]

    @property
    def executable(self) -> str:
        return self.module.split(".")[-1]


def plan(scenario_path: str, controller: str, out, *, clock: str = "sim", delay: int = 0, namespace: str = "/",
         record: bool = True, config=None, solver=None, realtime: bool = True, node_params=None,
         cpus=None, record_batch: bool = True, pin_cpus: bool = False) -> list:
    """The nodes of a run, in start order (recorder, controller, plant, profile): :class:`NodePlan`
    each. ``delay``: the resolved computational delay; ``pin_cpus``: on the wall clock plant and
    controller pinned through cpu_affinity to ``cpus`` (None: this process's affinity), the first
    two; ``node_params``: {role: {parameter: value}} added last;
    ``record_batch``: the recorder takes the per-sample topics from the nodes' batches (false: it
    subscribes them, a second reader on each; benchmarks compare the two)."""
    extra = {k: dict(v) for k, v in (node_params or {}).items()}
    ns = namespace
    remaps = {} if ns == "/" else {"__ns": ns}
    publish_clock = ns == "/"
    sim = clock == "sim"

    def rt(role: str) -> dict:
        """The real-time parameters of ``role`` (wall clock only: the nodes ignore them on sim)."""
        if sim:
            return {}
        return realtime_params(role, cpus, pin_cpus) if realtime else dict(NO_REALTIME)
    batch, direct = recording(record, record_batch)
    # sim clock: the loop runs below the recorder's priority, so that on a busy machine the
    # scheduler slows the lockstep loop rather than starving the recorder (whose reader
    # histories would overflow: lost samples); wall clock: real time, everyone equal
    loop_nice = LOOP_NICE if (sim and record) else 0
    common = {"scenario": scenario_path, "clock": clock, "control_delay": delay}
    out_plan = []
    if record:
        # (with batches /clock comes in them: the recorder's log times are the stamps anyway)
        rparams = {"use_sim_time": sim and publish_clock and not batch}
        if batch:
            rparams["from_batches"] = True
        out_plan.append(NodePlan("recorder", "recorder", NODE_MODULES["recorder"],
                                 dict(rparams, **extra.get("recorder", {})),
                                 extra=["-o", str(out)], remaps=remaps, managed=False))
    # sample 0 is answered only once the controller's own writers have matched their readers (the
    # plant; a recorder reading them): a command published before the match would be lost to it.
    # Batches are transient-local, so a recorder that matches late still gets them, but only from a
    # writer still alive: both nodes start once their record_batch writer has matched the recorder
    cparams = dict(common, autostart=False, wait_for_profile=True, wait_for_command_subscribers=1 + direct,
                   wait_for_state_subscribers=direct)
    if batch:
        cparams.update(record_batch=RECORD_BATCH, wait_for_recorder=1)
    cparams.update(rt("controller"))
    if config is not None:
        cparams["config"] = config
    if solver is not None:
        cparams["solver"] = solver
    cparams.update(extra.get("controller", {}))
    out_plan.append(NodePlan("controller", controller, CONTROLLER_MODULES[controller], cparams, remaps=remaps,
                             nice=loop_nice))
    # wait_for_profile: lockstep on the sim clock; on the wall clock it only delays the start
    pparams = dict(common, autostart=False, wait_for_profile=True, wait_for_subscribers=1 + direct,
                   start_delay=START_DELAY, exit_when_done=True)
    if batch:
        pparams.update(record_batch=RECORD_BATCH, wait_for_recorder=1)
    pparams.update(rt("plant"))
    if not publish_clock:
        pparams["publish_clock"] = False
    pparams.update(extra.get("plant", {}))
    out_plan.append(NodePlan("plant", "plant", NODE_MODULES["plant"], pparams, remaps=remaps, nice=loop_nice))
    n_ref, n_tl, n_h = reader_counts(record)
    profp = {k: v for k, v in common.items() if k != "control_delay"}
    profp.update(autostart=False, wait_for_reference_subscribers=n_ref, wait_for_load_subscribers=n_tl,
                 wait_for_horizon_subscribers=n_h)
    profp.update(rt("profile"))
    profp.update(extra.get("profile", {}))
    out_plan.append(NodePlan("profile", "profile", NODE_MODULES["profile"], profp, remaps=remaps, nice=loop_nice))
    return out_plan


def reader_counts(record: bool) -> tuple:
    """Subscriptions on /speed_reference, /load_torque and /profile_horizon once the stack is up:
    the controller reads both profiles and the horizon, the plant load_torque and the horizon,
    the recorder both profiles; each profile input counts twice per node (latched + volatile)."""
    rec = 1 if record else 0
    return INPUT_SUBS + rec, 2 * INPUT_SUBS + rec, INPUT_SUBS * 2


def _discard(out: Path, created: bool) -> None:
    """Remove the bag a run that never started wrote (``out`` itself if the run created it, else
    what is in it: it was empty)."""
    if created:
        shutil.rmtree(out, ignore_errors=True)
    elif out.is_dir():
        for p in out.iterdir():
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def check_choices(controller: str, config, solver) -> None:
    """Refuse a configuration or solver the controller node would refuse, before any node starts
    (one line naming the option, the value and what is allowed)."""
    if solver is not None and controller != "mpc":
        raise ConfigError("--solver applies to the MPC only")
    if config is not None and controller == "pi":
        from backlash_pi import PI_CONFIGS
        if config not in PI_CONFIGS:
            raise ConfigError(f"--config {config!r}: PI variants are {', '.join(PI_CONFIGS)}")
    if controller == "mpc":
        from backlash_mpc.controller import SOLVER_NAMES
        if solver is not None and solver not in SOLVER_NAMES:
            raise ConfigError(f"--solver {solver!r}: must be one of {', '.join(SOLVER_NAMES)}")
        if config is not None:
            from backlash_mpc import load_config
            try:
                load_config(config)
            except (ValueError, OSError) as exc:
                raise ConfigError(f"--config {config!r}: {exc}") from None


def run(scenario, controller: str, out, *, config=None, solver=None, clock="sim", timeout=None,
        domain_id=None, logs=None, record=True, progress=None, pin_cpus=False, namespace="/",
        control_delay=None, realtime=True, node_params=None, recorder_priority=0, record_batch=True) -> dict:
    """Run ``scenario`` through the nodes in ``namespace``; returns a dict of run facts (steps,
    wall time, exit codes, the control delay, the host's CPU steal over the plant's run ...).
    ``control_delay``: as ``--control-delay`` (None: the scenario's; wall clock >= 1);
    ``realtime``: on the wall clock the nodes' real-time parameters (:func:`realtime_params`), on
    the sim clock a PM QoS CPU latency request of :data:`CPU_LATENCY` held by this process over the
    run (lockstep waits on every message; not root: none, silently);
    ``node_params``: {role: {parameter: value}} added last (benchmarks: ``wall_loop``,
    ``trigger`` ...; roles plant, controller, profile, recorder); ``recorder_priority``: SCHED_FIFO
    priority of the recorder on the wall clock with ``realtime`` (0: normal, the default);
    ``pin_cpus``: plant and controller each on one of this process's first two CPUs
    (``facts["pinned_cpus"]``: the CPUs each was left on);
    ``record_batch``: as :func:`plan`. RunError if the run failed;
    KeyboardInterrupt on SIGINT/SIGTERM (every node stopped, the bag closed)."""
    check_choices(controller, config, solver)
    delay = resolve_delay(scenario, clock, control_delay)
    extra = {k: dict(v) for k, v in (node_params or {}).items()}
    ns = T.validate_namespace(namespace, "--namespace")
    N = T.names(ns)
    env, domain_id = node_env(domain_id)
    if clock == "wall":
        # synchronous publication: the sample goes out in the loop's own thread, no hand-off to
        # Fast DDS's asynchronous writer thread (rmw_fastrtps' default here; measured: that thread
        # took 10 % of a CPU in the plant, 1.4 % with this)
        env.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "SYNCHRONOUS")
    tmp = None
    if logs is None:
        tmp = tempfile.mkdtemp(prefix="backlash-run-")
        log_dir = Path(tmp)
    else:
        log_dir = Path(logs)
        log_dir.mkdir(parents=True, exist_ok=True)
    env.setdefault("ROS_LOG_DIR", str(log_dir / "ros"))
    use_fastdds_profile(env, log_dir)
    if timeout is None:
        timeout = 60.0 + (10.0 * scenario.duration if clock == "wall" else 0.005 * scenario.n_steps)
    sc_path = str(Path(scenario.source).resolve()) if scenario.source else None
    if not sc_path:
        raise ConfigError("scenario: needs a file (the nodes read it)")
    t_begin = time.monotonic()
    deadline = t_begin + timeout
    out_new = not Path(out).exists()
    discard_bag = []
    orch = Orchestra(env, log_dir)
    graph = None
    facts = {"clock": clock, "controller": controller, "domain_id": domain_id, "namespace": ns,
             "log_dir": str(log_dir), "control_delay": delay, "record_batch": recording(record, record_batch)[0]}
    from backlash_common.stats import StealMeter, StealTimeline
    steal = StealMeter()
    timeline = StealTimeline()          # each CPU's, every poll of the plant below
    latency = None
    if realtime and clock == "sim":
        # idle CPUs poll over the run: a halted vCPU's wake-up goes through the hypervisor, and a
        # lockstep step waits for two (measured: 1.3-1.7x the steps/s; on the wall clock the plant
        # holds its own request, reported in its accounting)
        from backlash_common.realtime import CpuLatencyRequest
        try:
            latency = CpuLatencyRequest(CPU_LATENCY)
        except OSError:
            pass
    facts["cpu_dma_latency"] = latency.us if latency is not None else None
    ok = False
    interrupted = []

    def on_term(signum, _frame):
        interrupted.append(signum)
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    try:
        nodes = {p.role: p for p in plan(sc_path, controller, out, clock=clock, delay=delay, namespace=ns,
                                         record=record, config=config, solver=solver, realtime=realtime,
                                         node_params=extra, record_batch=record_batch, pin_cpus=pin_cpus)}
        sim = clock == "sim"

        def start(role):
            p = nodes[role]
            return orch.start(controller if role == "controller" else role, p.module, p.params, extra=p.extra,
                              nice=p.nice, remaps=p.remaps)
        if record:
            # first, as before the nodes were managed: its readers are matched long before the
            # first sample (started after the configuration, it lost commands of sample 0 in 2
            # of 20 lockstep runs under load here)
            p = nodes["recorder"]
            rec_child = orch.start("recorder", p.module, p.params, extra=p.extra, remaps=p.remaps)
            if recorder_priority and realtime and not sim:
                rec_child.set_fifo(recorder_priority)
        ctrl_child = start("controller")
        plant = start("plant")
        start("profile")
        if pin_cpus:
            # plant and controller on a CPU each (lockstep 1.2-1.6x the steps/s with the
            # recorder, docs/BENCHMARKS.md; on the wall clock cpu_affinity pins the loop too)
            cpus = sorted(os.sched_getaffinity(0))
            if len(cpus) >= 2:
                facts["pinned_cpus"] = {"plant": plant.pin(cpus[0]), "controller": ctrl_child.pin(cpus[1])}
        graph = Graph(domain_id, ns)
        base = "" if ns == "/" else ns
        managed = {r: f"{base}/{nodes[r].name}" for r in ("controller", "plant", "profile")}
        # the lifecycle services answer once a node is up (unconfigured: autostart false)
        graph.get_states(managed, orch, deadline)
        ok_cfg = graph.transition(managed, "configure", orch, deadline)
        failed = [r for r in managed if not ok_cfg[r]]
        if failed:
            r = failed[0]
            child = orch.children[controller if r == "controller" else r]
            reason = None
            for _ in range(50):           # the node's log line may lag its service response
                reason = child.log_line(CONFIGURE_FAILED)
                if reason:
                    break
                time.sleep(0.02)
            discard_bag.append(True)     # nothing ran: the recorder's empty bag goes
            raise ConfigError(f"{nodes[r].executable}: {reason or 'configure failed (see its log)'}")
        if not graph.transition({"controller": managed["controller"]}, "activate", orch, deadline)["controller"]:
            raise RunError(f"{controller} did not activate:\n{ctrl_child.tail()}")
        n_ref, n_tl, n_h = reader_counts(record)
        batch, direct = recording(record, record_batch)
        rec_topics = (N.GEAR_STATE, N.CONTROLLER_STATE, N.GEAR_EVENTS) if direct else ()
        if direct and not scenario.sensors.ideal:   # the truth and the estimate are recorded from their first sample
            rec_topics += (N.GROUND_TRUTH_JOINT_STATES, N.ESTIMATED_JOINT_STATES)
        # (the plant reads the commands too: a recorder's reader is the second; it starts
        # after the others are configured, so the wait must see it on every topic it records)
        wait_for(lambda: (graph.subscribers(N.JOINT_STATES) >= 1 + direct
                          and graph.subscribers(N.RECORD_BATCH) >= batch
                          and graph.publishers(N.RECORD_BATCH) >= 2 * batch
                          and graph.publishers(N.MOTOR_TORQUE_COMMAND) >= 1
                          and graph.subscribers(N.MOTOR_TORQUE_COMMAND) >= 1 + direct
                          and graph.subscribers(N.SPEED_REFERENCE) >= n_ref
                          and graph.subscribers(N.LOAD_TORQUE) >= n_tl
                          and graph.subscribers(N.PROFILE_HORIZON) >= n_h
                          and all(graph.subscribers(t) >= direct for t in rec_topics)),
                 "the recorder, controller and plant nodes", orch, deadline)
        # the profile, then the plant: every node is active before the plant's first sample. The
        # others' states are checked before the plant's activation: a short run's plant can finish
        # and exit (exit_when_done) before a check after it is answered (seen on a slow host: a
        # 40-step run was done while get_state was still waiting for its service)
        if not graph.transition({"profile": managed["profile"]}, "activate", orch, deadline)["profile"]:
            raise RunError(f"profile did not activate:\n{orch.children['profile'].tail()}")
        others = {r: managed[r] for r in ("controller", "profile")}
        states = graph.get_states(others, orch, deadline)
        if any(v != "active" for v in states.values()):
            raise RunError(f"not every node is active: {states}")
        if not graph.transition({"plant": managed["plant"]}, "activate", orch, deadline)["plant"]:
            raise RunError(f"plant did not activate:\n{plant.tail()}")
        graph.close()
        graph = None
        if progress:
            progress(f"nodes up after {time.monotonic() - t_begin:.2f} s"
                     + ("" if ns == "/" else f" in {ns}"))
        t_plant = time.monotonic()
        steal.start()
        timeline.sample()
        while True:
            rc = plant.poll()
            if rc is not None:
                if rc != 0:
                    raise RunError(f"plant exited with status {rc}:\n{plant.tail()}")
                break
            orch.check_alive(except_=("plant",))
            if time.monotonic() > deadline:
                raise RunError(f"timed out after {timeout:g} s (--timeout); plant log:\n{plant.tail()}")
            time.sleep(0.02)
            timeline.sample()
        facts["plant_wall_time"] = time.monotonic() - t_plant
        steal.stop()
        facts["steal"] = steal.share
        ok = True
    except KeyboardInterrupt:
        facts["interrupted"] = True
    finally:
        # a second Ctrl-C or SIGTERM must not abort the clean-up (it is bounded: SIGKILL follows
        # a grace period); the children also get SIGTERM if this process dies (PDEATHSIG)
        old_int = signal.signal(signal.SIGINT, lambda *_: interrupted.append("again"))
        signal.signal(signal.SIGTERM, lambda *_: interrupted.append("again"))
        if graph is not None:
            try:
                graph.close()
            except Exception:   # noqa: BLE001
                pass
        # controller and profile first; the recorder last, once it has drained
        rcs = orch.close(first=(controller, "profile", "plant"), last=("recorder",),
                         grace=GRACE if ok else 0.0)
        facts["exit_codes"] = rcs
        if discard_bag and record:
            _discard(Path(out), out_new)
        for n, c in orch.children.items():
            st = c.stats()
            if st is not None:
                facts.setdefault("stats", {})[n] = st
        if clock == "wall":
            from .deadlines import host_steal
            facts.update(host_steal(facts.get("stats", {}).get("plant") or {}, timeline))
        facts["total_wall_time"] = time.monotonic() - t_begin
        facts["logs"] = {n: str(c.out_path) for n, c in orch.children.items()}
        if not ok or rcs.get("recorder", 0) not in (0, None):
            facts["log_tails"] = {n: c.tail() for n, c in orch.children.items()}
        if tmp is not None and ok and rcs.get("recorder", 0) == 0:
            shutil.rmtree(tmp, ignore_errors=True)
            facts.pop("logs", None)
        if latency is not None:
            latency.release()
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    if facts.get("interrupted"):
        raise KeyboardInterrupt
    if record and rcs.get("recorder") != 0:
        raise RunError(f"the recorder exited with status {rcs.get('recorder')}:\n"
                       f"{facts.get('log_tails', {}).get('recorder', '')}")
    return facts

"""The computational delay through the nodes: lockstep with ``control_delay`` N equals
``backlash sim --control-delay N`` bit for bit (in process and through ``backlash run``), the
wall-clock plant's tick logic on a fake clock (a missed deadline holds the last command, zero
only after command_timeout, late ticks caught up sample by sample), the one-line refusals of
delay 0 on the wall clock, and the real-time settings warning once where the OS refuses."""
import json
import os
import time

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from backlash_common import topics as T
from backlash_common.scenario import load_scenario
from backlash_plant import BacklashPlant
from backlash_plant.plant_node import PlantNode
from backlash_tools.sim import simulate

from support import Harness, assert_bag_equals_sim, marked_env, params, run_cli, stack_processes, \
    write_scenario
from test_nodes_loop import compare, run_loop

pytestmark = pytest.mark.ros

PNS = 250_000


# ------------------------------------------------------------------------------ lockstep
@pytest.mark.parametrize("kind,delay", [("pi", 1), ("pi", 2), ("mpc", 1), ("mpc", 2)])
def test_lockstep_with_delay_equals_offline(kind, delay, tmp_path):
    """The plant steps from k once the command of sample k-N is there (k < N: the initial torque,
    after the first command); the controller computes every sample; the MPC compensates N."""
    path = write_scenario(tmp_path / "short.yaml", duration=0.04)
    rec, plant, ctrl = run_loop(path, kind, controller_params={"control_delay": delay}, control_delay=delay)
    res = simulate(load_scenario(path), kind, control_delay=delay)
    assert res.control_delay == delay and not np.array_equal(res.T_cmd, res.T_m)
    compare(rec, res)
    assert plant["control_delay"] == delay and ctrl["control_delay"] == delay
    assert plant["deadline_misses"] == 0 and plant["zero_torque_steps"] == 0
    assert plant["initial_steps"] == delay and plant["on_time_steps"] == plant["steps"] - delay
    assert ctrl["samples"] == len(res.T_m)          # every command, also the N never applied


def test_lockstep_with_a_plan_equals_offline_and_carries_the_offline_plans(tmp_path):
    """command_plan: every command carries the plan of the offline controller (its joints
    motor/plan/1..M), and the plan changes nothing in lockstep, where no command is ever missing."""
    from backlash_tools.sim import make_controller
    path = write_scenario(tmp_path / "short.yaml", duration=0.04)
    M = 5
    rec, plant, ctrl = run_loop(path, "mpc", controller_params={"control_delay": 2, "command_plan": M},
                                control_delay=2)
    sc = load_scenario(path)
    res = simulate(sc, "mpc", control_delay=2)
    compare(rec, res)
    assert plant["planned_steps"] == 0 and plant["deadline_misses"] == 0
    cmd = rec.by_stamp(T.MOTOR_TORQUE_COMMAND)
    offline = make_controller(sc, "mpc", control_delay=2, plan_horizon=M)
    offline.reset(sc.initial_state()[1])
    w_ref, T_l = sc.reference_samples(), sc.load_torque_samples()
    for k in range(sc.n_steps):
        x = res.x[k]
        offline.update(k * sc.period, sc.period, x[0], x[1], x[2] - x[3], w_ref[k], T_l[k])
        m = cmd[k * PNS]
        assert list(m.name) == ["motor"] + [T.PLAN_JOINT.format(j) for j in range(1, M + 1)]
        assert tuple(m.effort[1:]) == offline.plan(), k


@pytest.mark.parametrize("kind,delay", [("pi", 1), ("mpc", 2)])
def test_run_sim_clock_with_delay_equals_backlash_sim(kind, delay, tmp_path):
    path = write_scenario(tmp_path / "short.yaml", duration=0.05)
    out, ref = tmp_path / "bag", tmp_path / "ref"
    marker = f"delay-{kind}-{os.getpid()}-{time.monotonic_ns()}"
    p = run_cli(["run", str(path), "--controller", kind, "--control-delay", str(delay), "--out", str(out),
                 "--json"], env=marked_env(marker))
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads(p.stdout)
    assert m["control_delay"] == delay and m["clock"] == "sim"
    res = simulate(load_scenario(path), kind, control_delay=delay)
    assert_bag_equals_sim(out, res, atol=0.0)
    s = run_cli(["sim", str(path), "--controller", kind, "--control-delay", str(delay), "--out", str(ref),
                 "--json"])
    assert s.returncode == 0, s.stderr
    from test_run import same_metrics
    assert not same_metrics(m, json.loads(s.stdout))
    assert not stack_processes(marker)


# ------------------------------------------------------------------------------ wall tick logic
def _cmd(stamp, u, plan=()):
    return serialize_message(T.motor_torque_command(stamp, u, plan))


class FakeClockPlant:
    """A wall-clock plant node driven by hand: ticks at chosen (fake) monotonic times, commands
    injected as serialized messages; every decided interval recorded."""

    def __init__(self, h, **kw):
        self.node = h.add(PlantNode(context=h.ctx, parameter_overrides=params(clock="wall", **kw)))
        self.kinds = []
        sched = self.node.sched
        orig = sched.torque

        def torque(k):
            u, kind = orig(k)
            self.kinds.append((k, u, kind))
            return u, kind
        sched.torque = torque
        self.node._start()                     # publish x_0
        self.node._arm(0)                      # tick 0 at fake time 0: decide [t_0, t_1), step

    def tick(self, periods: float):
        self.node._wall_tick(int(periods * PNS))

    def command(self, k, u, plan=()):
        self.node._on_command(_cmd(k * PNS, u, plan))


def test_wall_tick_logic_on_a_fake_clock():
    with Harness() as h:
        f = FakeClockPlant(h, control_delay=1, steps=12, command_timeout=3 * 250e-6, x0=[0.0] * 5)
        p = f.node
        f.command(0, 1.0)
        f.tick(1.1)                            # on time: u_0 over [t_1, t_2)
        f.tick(2.05)                           # u_1 missing: u_0 held (a deadline miss)
        f.command(1, 2.0)                      # late ...
        f.command(2, 3.0)                      # ... and the next one on time
        f.tick(3.0)
        f.tick(3.5)                            # within the period: nothing
        # the plant's tick is 2.6 periods late: samples 4, 5, 6 are all published and stepped
        f.command(3, 4.0)
        f.tick(6.6)
        assert p.n["missed_periods"] == 2
        f.tick(7.0)
        f.tick(8.0)
        f.tick(9.0)
        f.tick(10.0)                           # from interval 8 the last command (sample 3) has outlived
        f.tick(11.0)                           # its interval [t_4, t_5) by > 3 periods: zero torque
        f.tick(12.0)
        assert p.done and p.k == 12
        got = [(k, u, kind) for k, u, kind in f.kinds]
        assert got == [(0, 0.0, "initial"), (1, 1.0, "command"), (2, 1.0, "held"), (3, 3.0, "command"),
                       (4, 4.0, "command"), (5, 4.0, "held"), (6, 4.0, "held"), (7, 4.0, "held"),
                       (8, 0.0, "zero"), (9, 0.0, "zero"), (10, 0.0, "zero"), (11, 0.0, "zero")]
        # u_1 arrived after its deadline and was superseded by u_2 before it could act
        assert p.n["late_commands"] == 1 and p.n["dropped_commands"] == 1
        assert p.n["deadline_misses"] == 8 and p.n["deadlines"] == 11
        assert p.n["watchdog_trips"] == 1 and p.watchdog_active
        # the plant's state is the exact plant stepped with those torques
        ref = BacklashPlant(p.plant.params, np.zeros(5))
        for _k, u, _kind in got:
            ref.step(u, 0.0, 250e-6)
        assert list(p.plant.state) == list(ref.state)
        st = p.stats()
        assert st["deadline_met_share"] == pytest.approx(3 / 11) and st["tick_ticks"] == 11


def test_each_watchdog_stretch_is_reported_with_its_first_interval_and_its_steps():
    """The plant's stats list each trip of the watchdog: the sample time of its first zero-torque
    interval, its zero-torque steps, and the monotonic times of the trip and of the commands'
    return (an open stretch up to now), which ``backlash run`` lays over the host's steal."""
    P = 250e-6
    with Harness() as h:
        f = FakeClockPlant(h, control_delay=1, steps=12, command_timeout=2 * P, x0=[0.0] * 5)
        p = f.node
        f.command(0, 1.0)
        for t in (1.05, 2.05, 3.05, 4.05, 5.05):
            f.tick(t)                          # u_0, then held until it is 2 periods old: zero from 4
        f.command(5, 2.0)
        for t in (6.05, 7.05, 8.05, 9.05, 10.05, 11.05, 12.05):
            f.tick(t)                          # u_5 from 6, held, zero again from 9 to the end
        assert p.done
        kinds = [kind for _k, _u, kind in f.kinds]
        assert [k for k, _u, kind in f.kinds if kind == "zero"] == [4, 5, 9, 10, 11], kinds
        st = p.stats()
        got = st["watchdog_stretches"]
        assert [(s["t"], s["steps"]) for s in got] == [(4 * P, 2), (9 * P, 3)]
        assert sum(s["steps"] for s in got) == st["zero_torque_steps"] and st["watchdog_trips"] == 2
        assert got[0]["from"] <= got[0]["to"] <= got[1]["from"] <= got[1]["to"] <= time.monotonic()
        assert st["command_timeout"] == 2 * P


def test_a_missed_deadline_takes_the_plan_entry_on_a_fake_clock():
    """A command's closed-loop plan (motor/plan/j): for a command that has not come at its tick the
    plant applies the newest plan's entry for that sample (planned_steps), then holds its last; a
    plan entry beyond max_torque or not finite refuses the command in one line, and the plant's
    state is the exact plant stepped with what was applied."""
    with Harness() as h:
        f = FakeClockPlant(h, control_delay=1, steps=9, x0=[0.0] * 5, max_torque=10.0)
        p = f.node
        f.command(0, 1.0, (1.5, 2.0))
        f.tick(1.05)                           # u_0
        f.tick(2.05)                           # u_1 missing: the plan's entry 1
        f.command(1, 9.0, (9.5,))              # late (its interval is decided) ...
        f.tick(3.05)                           # ... u_2 missing: the late command's own plan
        f.tick(4.05)                           # u_3 missing, no plan has it: u_1's plan's last held
        f.command(4, 4.0, (4.5, float("nan")))     # refused: a plan entry not finite
        f.command(4, 4.0, (4.5, 11.0))             # refused: beyond max_torque
        assert p.n["rejected_commands"] == 2
        f.command(4, 4.0, (4.5, 5.0))
        for t in (5.05, 6.05, 7.05, 8.05, 9.05):
            f.tick(t)
        assert p.done
        got = [(k, u, kind) for k, u, kind in f.kinds]
        assert got == [(0, 0.0, "initial"), (1, 1.0, "command"), (2, 1.5, "planned"), (3, 9.5, "planned"),
                       (4, 9.5, "held"), (5, 4.0, "command"), (6, 4.5, "planned"), (7, 5.0, "planned"),
                       (8, 5.0, "held")]
        assert p.n["planned_steps"] == 4 and p.n["deadline_misses"] == 6 and p.n["zero_torque_steps"] == 0
        ref = BacklashPlant(p.plant.params, np.zeros(5))
        for _k, u, _kind in got:
            ref.step(u, 0.0, 250e-6)
        assert list(p.plant.state) == list(ref.state)
        assert p.stats()["planned_steps"] == 4


def test_a_plant_catching_up_publishes_the_newest_sample_and_records_every_one():
    """A tick more than catchup_publish periods late steps every missed sample but publishes only
    the newest on DDS (the controller could only be late with the others); with record_batch the
    others still go into the plant's batch: the bag gets every sample."""
    from types import SimpleNamespace
    from backlash_common import record_batch as RB
    from backlash_common.cdr import parse_joint_state_cdr
    with Harness() as h:
        f = FakeClockPlant(h, control_delay=1, steps=40, x0=[0.0] * 5, catchup_publish=4, record_batch=10.0)
        p = f.node
        on_dds, batches = [], []
        p.pub_js._pub = SimpleNamespace(is_activated=True, publish=on_dds.append, get_subscription_count=lambda: 1)
        p.tap.publisher = SimpleNamespace(publish=batches.append)
        f.command(0, 1.0)
        f.tick(20.0)                           # 19 periods late: samples 1 to 20 stepped
        assert p.k == 20 and p.n["unpublished_samples"] == 19
        assert [parse_joint_state_cdr(d)[0] for d in on_dds] == [20 * PNS]
        assert p.tap.flush()
        js = [parse_joint_state_cdr(m)[0] for b in batches for t, _, m in RB.decode(b).entries()
              if t == "/joint_states"]
        assert js == [k * PNS for k in range(21)]
        f.tick(21.0)                           # on time again: published and recorded
        assert [parse_joint_state_cdr(d)[0] for d in on_dds] == [20 * PNS, 21 * PNS]


def test_a_plant_catching_up_publishes_the_samples_whose_commands_can_still_be_on_time():
    """With a delay N the newest N - 1 samples of a long catch-up go out on DDS: their commands
    are due at least a period from now (the older ones could only be late)."""
    from types import SimpleNamespace
    from backlash_common.cdr import parse_joint_state_cdr
    with Harness() as h:
        f = FakeClockPlant(h, control_delay=5, steps=40, x0=[0.0] * 5, catchup_publish=4, record_batch=10.0)
        p = f.node
        on_dds = []
        p.pub_js._pub = SimpleNamespace(is_activated=True, publish=on_dds.append, get_subscription_count=lambda: 1)
        f.command(0, 1.0)
        f.tick(20.0)                           # 19 periods late: samples 1 to 20 stepped
        assert [parse_joint_state_cdr(d)[0] // PNS for d in on_dds] == [17, 18, 19, 20]
        assert p.n["unpublished_samples"] == 16


def test_wall_clock_starts_once_sample_0_is_answered():
    """The sampling clock starts when the controller has answered sample 0 (resent until then):
    the first round trip (discovery, first messages through new shared-memory segments) takes
    milliseconds and is no deadline; from then on the first command is on time."""
    from support import Collector
    from sensor_msgs.msg import JointState
    with Harness() as h:
        c = h.client("wall_client")
        rec = Collector(c, [T.JOINT_STATES])
        pub = c.create_publisher(JointState, T.MOTOR_TORQUE_COMMAND, T.qos(T.MOTOR_TORQUE_COMMAND))
        plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(
            clock="wall", wait_for_subscribers=1, resend_period=0.05, control_delay=2)))
        assert h.spin_until(lambda: rec.count(T.JOINT_STATES) >= 1, 10)
        h.spin_for(0.3)
        assert plant.started and not plant.armed and plant.k == 0 and plant.ticks == 0
        assert rec.distinct(T.JOINT_STATES) == 1 and rec.count(T.JOINT_STATES) >= 3 and plant.n["resends"] >= 2
        pub.publish(T.motor_torque_command(0, 1.0))
        assert h.spin_until(lambda: plant.k >= 5, 10)
        assert plant.armed and plant.n["on_time_steps"] >= 1       # u_0 acted over [t_2, t_3)
        assert rec.by_stamp(T.JOINT_STATES)[0].effort[0] == 0.0


def test_wall_clock_refuses_delay_zero(tmp_path):
    with Harness() as h:
        from backlash_common.parameters import NodeConfigError
        with pytest.raises(NodeConfigError, match=r"^parameter 'control_delay' = 0: must be >= 1 on the wall clock"):
            PlantNode(context=h.ctx, parameter_overrides=params(clock="wall", control_delay=0))
        from backlash_pi.pi_node import PINode
        with pytest.raises(NodeConfigError, match="'control_delay' = 0"):
            PINode(context=h.ctx, parameter_overrides=params(clock="wall", control_delay=0))
        # default: the scenario's (0 here) on the sim clock, 2 on the wall clock
        assert PlantNode(context=h.ctx, parameter_overrides=params(clock="wall")).delay == 2
        assert PlantNode(context=h.ctx, node_name="p2").delay == 0
    for args, text in ((["--clock", "wall", "--control-delay", "0"], "--control-delay 0: the wall clock needs >= 1"),
                       (["--control-delay", "-1"], "--control-delay -1: must be an integer in [0, 100]"),
                       (["--control-delay", "101"], "--control-delay 101")):
        p = run_cli(["run", "paper_fig3", "--controller", "pi", "--out", str(tmp_path / "bag")] + args, timeout=60)
        assert p.returncode == 2, p.stderr
        assert text in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert not (tmp_path / "bag").exists()


# ------------------------------------------------------------------------------ real-time settings
def test_realtime_refused_warns_once_and_goes_on(monkeypatch):
    import backlash_common.realtime as R

    def refuse(*_a):
        raise PermissionError(1, "Operation not permitted")

    class NoLock:
        def mlockall(self, flags):
            return -1

        def prctl(self, *args):
            return -1
    monkeypatch.setattr(R.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(R.os, "sched_setaffinity", refuse)
    monkeypatch.setattr(R, "_lib", lambda: NoLock())
    warnings = []
    cpus = sorted(os.sched_getaffinity(0))
    got = R.apply_realtime(50, cpus[:1], True, warnings.append)
    assert got == {"thread_priority": 0, "cpu_affinity": None, "lock_memory": False, "timer_slack_ns": None}
    assert len(warnings) == 4
    assert warnings[0].startswith("timer slack 1 ns: refused by the OS")
    assert "thread_priority 50: SCHED_FIFO refused by the OS" in warnings[2]
    assert "cpu_affinity" in warnings[1] and "lock_memory" in warnings[3]
    monkeypatch.undo()
    warnings.clear()
    # a CPU this process may not use: one warning, not pinned; the timer slack is the thread's own
    got = R.apply_realtime(0, [1023], False, warnings.append)
    assert got["cpu_affinity"] is None and len(warnings) == 1 and "not available" in warnings[0]
    assert R.apply_realtime(0, None, False, warnings.append) == \
        {"thread_priority": 0, "cpu_affinity": None, "lock_memory": False, "timer_slack_ns": R.TIMER_SLACK_NS}


def test_a_loop_woken_by_arrivals_gets_its_reception_threads_above_it(monkeypatch):
    """Only the loop thread gets SCHED_FIFO; the middleware's other threads SCHED_RR 1; with
    reception_above (a controller on trigger sample) Fast DDS's transport reception threads SCHED_RR
    one above the loop, its SHM watchdog and event threads not; a loop at 99 has none above it."""
    import backlash_common.realtime as R
    names = {10: "python", 11: "dds.shm.7411", 12: "dds.udp.7411", 13: "dds.shm.wdog", 14: "dds.ev.0",
             15: "dds.shm.25919", 16: "dds.udp.7400x"}
    calls = {}
    monkeypatch.setattr(R, "_threads", lambda: sorted(names))
    monkeypatch.setattr(R, "_thread_name", names.get)
    monkeypatch.setattr(R.threading, "get_native_id", lambda: 10)
    monkeypatch.setattr(R.os, "sched_setscheduler", lambda t, pol, prm: calls.__setitem__(t, (pol, prm.sched_priority)))
    monkeypatch.setattr(R, "set_timer_slack", lambda ns, warn=None: ns)
    fifo = R.os.SCHED_FIFO | getattr(R.os, "SCHED_RESET_ON_FORK", 0)
    rr = R.os.SCHED_RR
    got = R.apply_realtime(55, None, False, reception_above=True)
    assert calls == {10: (fifo, 55), 11: (rr, 56), 12: (rr, 56), 13: (rr, 1), 14: (rr, 1), 15: (rr, 56), 16: (rr, 1)}
    assert (got["thread_priority"], got["middleware_threads"], got["reception_threads"]) == (55, 6, 3)
    calls.clear()
    got = R.apply_realtime(60, None, False)                 # the plant: it takes its commands at its tick
    assert calls == {10: (fifo, 60), **{t: (rr, 1) for t in names if t != 10}} and "reception_threads" not in got
    calls.clear()
    got = R.apply_realtime(99, None, False, reception_above=True)
    assert all(v == (rr, 1) for t, v in calls.items() if t != 10) and got["reception_threads"] == 0
    calls.clear()
    got = R.apply_realtime(0, None, False, reception_above=True)   # normal scheduling: nothing moved
    assert calls == {} and "reception_threads" not in got


def test_the_loop_thread_gets_the_timer_slack_and_other_threads_keep_theirs():
    """A normal thread's timed sleep may end up to its timer slack late (50 us by default):
    apply_realtime gives the calling thread (the node's loop) TIMER_SLACK_NS, and only it."""
    import threading

    import backlash_common.realtime as R
    seen = {}

    def loop():
        seen["before"] = R._lib().prctl(R.PR_GET_TIMERSLACK, 0, 0, 0, 0)
        seen["got"] = R.apply_realtime(0, None, False)
        seen["after"] = R._lib().prctl(R.PR_GET_TIMERSLACK, 0, 0, 0, 0)
    lib = R._lib()
    was = lib.prctl(R.PR_GET_TIMERSLACK, 0, 0, 0, 0)
    assert lib.prctl(R.PR_SET_TIMERSLACK, 50_000, 0, 0, 0) == 0     # Linux's default (an earlier test's
    try:                                                            # apply_realtime may have set this one's)
        t = threading.Thread(target=loop)
        t.start()
        t.join()
        assert seen["before"] == 50_000                   # a new thread starts with its creator's
        assert seen["after"] == seen["got"]["timer_slack_ns"] == R.TIMER_SLACK_NS
        assert lib.prctl(R.PR_GET_TIMERSLACK, 0, 0, 0, 0) == 50_000
    finally:
        lib.prctl(R.PR_SET_TIMERSLACK, was, 0, 0, 0)


def test_cpu_dma_latency_is_held_while_the_process_runs_and_refused_in_one_warning(tmp_path):
    """The PM QoS request: one s32 of microseconds written to the file, the file kept open (the
    kernel drops the request when it is closed); a second apply_realtime replaces it; a path the
    OS refuses is one warning and None. A regular file stands in for /dev/cpu_dma_latency."""
    import struct

    import backlash_common.realtime as R
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    warnings = []
    got = R.apply_realtime(0, None, False, warnings.append, cpu_dma_latency=0, latency_path=str(dev))
    first = R._latency_request
    assert got["cpu_dma_latency"] == 0 and warnings == [] and first.held
    assert dev.read_bytes() == struct.pack("=i", 0)
    assert os.readlink(f"/proc/self/fd/{first._fd}") == str(dev)          # held open
    got = R.apply_realtime(0, None, False, warnings.append, cpu_dma_latency=20, latency_path=str(dev))
    assert got["cpu_dma_latency"] == 20 and not first.held and R._latency_request.held
    assert dev.read_bytes()[-4:] == struct.pack("=i", 20)
    got = R.apply_realtime(0, None, False, warnings.append, cpu_dma_latency=0,
                           latency_path=str(tmp_path / "none" / "cpu_dma_latency"))
    assert got["cpu_dma_latency"] is None and R._latency_request is None
    assert len(warnings) == 1 and warnings[0].startswith("cpu_dma_latency 0: ") and "refused by the OS" in warnings[0]
    # -1 (the node default): no request, nothing reported
    assert "cpu_dma_latency" not in R.apply_realtime(0, None, False, warnings.append)
    assert len(warnings) == 1


def test_a_sim_run_holds_a_cpu_latency_request_over_the_run_unless_not_realtime(tmp_path, monkeypatch):
    """backlash run on the sim clock: run() holds launch.CPU_LATENCY while the nodes run and
    releases it at the end; realtime=False (--no-realtime): none. A regular file stands in for
    /dev/cpu_dma_latency."""
    import backlash_common.realtime as R
    from backlash_tools.launch import CPU_LATENCY, run

    from support import write_scenario
    made = []
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")

    class Recorded(R.CpuLatencyRequest):
        def __init__(self, us, path=None):
            super().__init__(us, str(dev))
            made.append(self)
    monkeypatch.setattr(R, "CpuLatencyRequest", Recorded)
    sc = load_scenario(str(write_scenario(tmp_path / "short.yaml", duration=0.01)))
    facts = run(sc, "pi", tmp_path / "bag", record=False, timeout=120)
    assert facts["cpu_dma_latency"] == CPU_LATENCY and len(made) == 1 and not made[0].held
    facts = run(sc, "pi", tmp_path / "bag2", record=False, realtime=False, timeout=120)
    assert facts["cpu_dma_latency"] is None and len(made) == 1


def test_pin_cpus_pins_plant_and_controller_to_the_first_two_cpus(tmp_path):
    """backlash run --pin-cpus pins plant and controller to the first two CPUs this process may
    use (the OS reads each affinity back); by default, or on one CPU: not pinned."""
    import os

    from backlash_tools.launch import run

    from support import write_scenario
    cpus = sorted(os.sched_getaffinity(0))
    sc = load_scenario(str(write_scenario(tmp_path / "short.yaml", duration=0.01)))
    facts = run(sc, "pi", tmp_path / "bag", record=False, pin_cpus=True, timeout=120)
    if len(cpus) >= 2:
        assert facts["pinned_cpus"] == {"plant": [cpus[0]], "controller": [cpus[1]]}
    else:
        assert "pinned_cpus" not in facts
    assert "pinned_cpus" not in run(sc, "pi", tmp_path / "bag2", record=False, timeout=120)
    os.sched_setaffinity(0, cpus[:1])
    try:
        assert "pinned_cpus" not in run(sc, "pi", tmp_path / "bag4", record=False, pin_cpus=True, timeout=120)
    finally:
        os.sched_setaffinity(0, cpus)


def test_wait_until_sleeps_to_the_margin_then_spins_to_the_deadline(monkeypatch):
    """wait_until(t, margin): one sleep to t - margin, then the clock is polled until t; a wake-up
    past t returns at once; a sleep a signal ended early (before t - margin) returns without
    spinning (the caller sees now < t). Fake clock: no timing."""
    import backlash_common.realtime as R
    slept, clock = [], []

    def fake_sleep(t):
        slept.append(t)

    def fake_now():
        return clock.pop(0)
    monkeypatch.setattr(R, "sleep_until", fake_sleep)
    monkeypatch.setattr(R.time, "monotonic_ns", fake_now)
    clock[:] = [960, 975, 990, 1000, 1005]         # woke 40 ns early, polled until the deadline
    assert R.wait_until(1000, 40) == 1000 and slept == [960] and clock == [1005]
    slept.clear()
    clock[:] = [1012]                             # woke late: nothing to spin
    assert R.wait_until(1000, 40) == 1012 and slept == [960] and clock == []
    clock[:] = [700, 800]                         # a signal ended the sleep: back to the caller
    assert R.wait_until(1000, 40) == 700 and clock == [800]
    slept.clear()
    clock[:] = [990]                              # no margin: sleep to the deadline, no polling
    assert R.wait_until(1000) == 990 and slept == [1000] and clock == []


def test_realtime_parameters_of_the_wall_run():
    from backlash_tools.launch import realtime_params
    # by default free on every CPU; --pin-cpus: plant on the first, controller on the second
    assert realtime_params("plant", [0, 1]) == {"thread_priority": 60, "lock_memory": True, "cpu_dma_latency": 0}
    assert realtime_params("controller", [0, 1]) == {"thread_priority": 55, "lock_memory": True}
    assert realtime_params("plant", [0, 1], pin=True) == {"thread_priority": 60, "lock_memory": True,
                                                          "cpu_affinity": [0], "cpu_dma_latency": 0}
    assert realtime_params("controller", [0, 1], pin=True) == {"thread_priority": 55, "lock_memory": True,
                                                               "cpu_affinity": [1]}
    assert realtime_params("profile", [0, 1], pin=True) == {"thread_priority": 50, "lock_memory": True}
    assert "cpu_affinity" not in realtime_params("plant", [3], pin=True)      # one CPU: no pinning


def test_no_realtime_plans_normal_scheduling_for_the_wall_nodes(tmp_path):
    """--no-realtime (realtime=False) on the wall clock: every node at thread_priority 0 with
    unlocked memory and no CPU latency request, overriding the nodes' own defaults (FIFO 50,
    locked); on the sim clock no real-time parameter at all."""
    from backlash_common import node_parameters as N
    from backlash_tools.launch import plan

    from support import write_scenario
    path = str(write_scenario(tmp_path / "short.yaml", duration=0.01))
    assert (N.THREAD_PRIORITY.default, N.LOCK_MEMORY.default) == (50, True)
    for realtime in (True, False):
        nodes = {n.role: n.params for n in plan(path, "pi", tmp_path / "bag", clock="wall", delay=2,
                                                realtime=realtime)}
        for role in ("controller", "plant", "profile"):
            p = nodes[role]
            if realtime:
                assert p["thread_priority"] > 0 and p["lock_memory"] is True
            else:
                assert (p["thread_priority"], p["lock_memory"]) == (0, False) and "cpu_dma_latency" not in p
        assert "thread_priority" not in nodes["recorder"]
    sim = {n.role: n.params for n in plan(path, "pi", tmp_path / "bag", clock="sim")}
    assert not any(k in p for p in sim.values() for k in ("thread_priority", "lock_memory", "cpu_dma_latency"))

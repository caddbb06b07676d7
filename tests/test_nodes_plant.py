"""plant_node alone, driven by a test client that knows only its topics: stepping on command,
repeated commands, the watchdog (sim and wall clock), bad commands and bad load torques."""
import math

import numpy as np
import pytest

from backlash_plant import BacklashPlant
from backlash_common import topics as T
from backlash_plant.plant_node import PlantNode
from sensor_msgs.msg import JointState

from support import Collector, Harness, params

pytestmark = pytest.mark.ros

PNS = 250_000


class Client:
    def __init__(self, h):
        self.node = h.client("plant_client")
        self.rec = Collector(self.node, [T.JOINT_STATES, T.GEAR_STATE, T.DIAGNOSTICS, T.GEAR_EVENTS])
        self.pub = self.node.create_publisher(JointState, T.MOTOR_TORQUE_COMMAND, T.qos(T.MOTOR_TORQUE_COMMAND))
        self.pub_load = self.node.create_publisher(JointState, T.LOAD_TORQUE, T.qos(T.LOAD_TORQUE))

    def stamps(self):
        return sorted({s for s, _ in self.rec.msgs[T.JOINT_STATES]})

    def latest(self):
        """Latest sample with both /joint_states and /gear_state received."""
        both = set(self.stamps()) & {s for s, _ in self.rec.msgs[T.GEAR_STATE]}
        return max(both) if both else None

    def state(self, stamp):
        m = self.rec.by_stamp(T.JOINT_STATES)[stamp]
        return m

    def send(self, stamp, T_m):
        self.pub.publish(T.motor_torque_command(stamp, T_m))

    def send_raw(self, msg):
        self.pub.publish(msg)

    def plant_diag(self):
        """Values of the latest plant /diagnostics status."""
        for _, m in reversed(self.rec.msgs[T.DIAGNOSTICS]):
            for st in m.status:
                if st.name.endswith(": plant"):
                    return {kv.key: kv.value for kv in st.values}, st
        return None, None


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def test_standalone_defaults_steps_once_per_command(harness):
    h = harness
    c = Client(h)
    plant = h.add(PlantNode(context=h.ctx))
    assert h.spin_until(lambda: c.latest() == 0, 10), "no sample 0 from a plant with defaults"
    m0 = c.state(0)
    assert list(m0.name) == ["motor", "load"] and list(m0.effort) == [0.0, 0.0]
    c.send(0, 1.5)
    assert h.spin_until(lambda: c.latest() == PNS, 5)
    ref = BacklashPlant()
    x1 = ref.step(1.5, 0.0, 250e-6)
    m1 = c.state(PNS)
    assert list(m1.velocity) == [x1[0], x1[1]] and list(m1.position) == [x1[2], x1[3]]
    assert list(m1.effort) == [1.5, 0.0]           # the torques over the interval ending here
    gs = c.rec.by_stamp(T.GEAR_STATE)[PNS]
    assert gs.th_b == x1[4] and gs.dtheta == x1[2] - x1[3] and gs.flank == ref.mode_code
    assert gs.mode == (gs.flank != 0) and gs.gear_torque == ref.gear_torque
    # a repeated command for a sample already taken, and a command for a future sample: nothing
    c.send(0, 1.5)
    c.send(0, -3.0)
    c.send(5 * PNS, 1.0)
    h.spin_for(0.3)
    assert c.latest() == PNS and plant.k == 1
    assert plant.n["stale_commands"] == 2 and plant.n["future_commands"] == 1
    c.send(PNS, -1.0)
    assert h.spin_until(lambda: c.latest() == 2 * PNS, 5)
    assert list(c.state(2 * PNS).effort) == [-1.0, 0.0]
    # unlimited by default: it keeps answering
    for k in range(2, 40):
        c.send(k * PNS, 0.5)
        assert h.spin_until(lambda: c.latest() == (k + 1) * PNS, 5)
    assert plant.k == 40 and not plant.done
    # the node's own clock is the simulated time of the sample it published last
    assert plant.get_clock().now().nanoseconds == 40 * PNS


def test_sample_0_waits_for_the_recorder_of_its_batches(harness):
    """wait_for_recorder: with record_batch the plant publishes sample 0 only once its record_batch
    writer has matched that many readers. Batches are transient-local, but a history no reader
    matched leaves with the process (a 240-step run under load once left a bag without one of the
    plant's entries; the graph shows a reader before it has matched every writer). In a
    namespace of its own (a reader of a dead process matches until its DDS lease expires)."""
    import os
    from backlash_msgs.msg import RecordBatch
    from backlash_common.record_batch import decode
    h = harness
    N = T.names(f"/wfr_{os.getpid()}")
    n = h.client("wfr_plant_client")
    got = Collector(n, [N.JOINT_STATES])
    plant = h.add(PlantNode(context=h.ctx, namespace=N.namespace, parameter_overrides=params(
        record_batch=0.05, wait_for_recorder=1)))
    assert h.spin_until(lambda: got.matched(), 10)
    h.spin_for(0.5)
    assert got.msgs[N.JOINT_STATES] == [] and not plant.started
    batches = []
    n.create_subscription(RecordBatch, N.RECORD_BATCH, batches.append, T.qos(N.RECORD_BATCH), raw=True)
    assert h.spin_until(lambda: got.distinct(N.JOINT_STATES) == 1, 10) and plant.started
    assert plant.tap.publisher.get_subscription_count() >= 1
    # sample 0 reaches the reader of the batches too, as the entry it is
    assert h.spin_until(lambda: any(t == N.JOINT_STATES for b in batches for t, _, _ in decode(b).entries()), 10)


def test_sim_watchdog_holds_then_zero_torque(harness):
    h = harness
    c = Client(h)
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(sim_wait_timeout=0.05,
                                                                      command_timeout=2 * 250e-6)))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    c.send(0, 2.0)
    # the client goes silent: the plant waits 50 ms per sample, holds 2 periods, then zero torque
    assert h.spin_until(lambda: (c.latest() or 0) >= 6 * PNS, 10)
    eff = [c.state(k * PNS).effort[0] for k in range(1, 7)]
    assert eff == [2.0, 2.0, 2.0, 0.0, 0.0, 0.0]
    assert h.spin_until(lambda: (c.plant_diag()[0] or {}).get("watchdog_trips") == "1", 5)
    values, st = c.plant_diag()
    assert values["watchdog_active"] == "True" and "watchdog" in st.message and st.level == st.WARN
    assert plant.n["watchdog_trips"] == 1 and plant.n["zero_torque_steps"] >= 3
    # commands come back: stepping on command again, watchdog cleared
    k = plant.k
    c.send(k * PNS, 1.0)
    assert h.spin_until(lambda: c.latest() == (k + 1) * PNS, 5)
    assert c.state((k + 1) * PNS).effort[0] == 1.0
    assert h.spin_until(lambda: not plant.watchdog_active, 2)


def test_sim_watchdog_timeout_is_configurable(harness):
    h = harness
    c = Client(h)
    h.add(PlantNode(context=h.ctx, parameter_overrides=params(sim_wait_timeout=0.02, command_timeout=0.0)))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    c.send(0, 2.0)
    assert h.spin_until(lambda: (c.latest() or 0) >= 3 * PNS, 10)
    assert [c.state(k * PNS).effort[0] for k in (1, 2, 3)] == [2.0, 0.0, 0.0]


def test_wall_watchdog_holds_then_zero_after_command_timeout(harness):
    """Wall clock (in process: the 4 kHz timer), delay 1: a client answers a few samples, then goes
    silent. The plant free-runs, holds the last command and applies zero torque exactly where it
    has outlived its interval by more than command_timeout (on the sample timeline, whatever the
    timing of this machine)."""
    h = harness
    c = Client(h)
    timeout = 0.005
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(
        clock="wall", wait_for_subscribers=1, control_delay=1, command_timeout=timeout)))
    assert h.spin_until(lambda: c.latest() is not None, 10)
    answered = []
    for _ in range(200):
        s = c.latest()
        if s is not None and s not in answered:
            c.send(s, 3.0)
            answered.append(s)
        if len(answered) >= 5:
            break
        h.spin_for(0.0005)
    last_cmd = answered[-1]
    h.spin_for(0.3)
    assert plant.k > last_cmd // PNS + 100, "the wall-clock plant does not free-run"
    eff = {s: m.effort[0] for s, m in c.rec.msgs[T.JOINT_STATES]}
    assert all(v in (0.0, 3.0) for v in eff.values()), set(eff.values())
    # interval m-1 (ending at sample m): zero iff t_{m-1} - (t_last + N tau) > command_timeout
    gone = [s for s in eff if s - PNS - (last_cmd + PNS) > timeout * 1e9]
    assert gone and all(eff[s] == 0.0 for s in gone), "torque not zero after the command timeout"
    assert plant.n["watchdog_trips"] >= 1 and plant.watchdog_active
    st = plant.stats()
    assert st["tick_ticks"] > 0 and "tick_missed_share" in st and st["control_delay"] == 1
    assert st["deadline_misses"] >= len(gone)


BAD = [
    ("nan", T.motor_torque_command(0, math.nan)),
    ("inf", T.motor_torque_command(0, math.inf)),
    ("-inf", T.motor_torque_command(0, -math.inf)),
    ("out of range", T.motor_torque_command(0, 1e3)),
]


def _malformed():
    m = JointState()
    m.header.stamp = T.stamp(0)
    m.name = ["load"]
    m.effort = [1.0]
    m2 = JointState()
    m2.header.stamp = T.stamp(0)
    m2.name = ["motor"]
    return [("wrong joint", m), ("no effort", m2)]


def test_bad_commands_are_never_applied(harness):
    h = harness
    c = Client(h)
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(sim_wait_timeout=0.0)))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    bad = BAD + _malformed()
    for _, msg in bad:
        c.send_raw(msg)
    assert h.spin_until(lambda: plant.n["rejected_commands"] == len(bad), 5)
    h.spin_for(0.2)
    assert plant.k == 0 and c.latest() == 0, "a bad command made the plant step"
    c.send(0, 4.0)
    assert h.spin_until(lambda: c.latest() == PNS, 5)
    assert c.state(PNS).effort[0] == 4.0
    assert all(math.isfinite(v) for _, m in c.rec.msgs[T.JOINT_STATES] for v in m.effort)


def test_bad_command_then_watchdog_uses_last_valid(harness):
    h = harness
    c = Client(h)
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(sim_wait_timeout=0.03)))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    c.send(0, 1.0)
    assert h.spin_until(lambda: c.latest() == PNS, 5)
    c.send(PNS, math.nan)
    assert h.spin_until(lambda: c.latest() == 2 * PNS, 5)
    assert c.state(2 * PNS).effort[0] == 1.0       # the NaN was refused; the last valid one held
    assert plant.n["rejected_commands"] == 1


def test_bad_load_torque_is_refused(harness):
    h = harness
    c = Client(h)
    plant = h.add(PlantNode(context=h.ctx))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    c.pub_load.publish(T.load_torque(0, -1.0))
    assert h.spin_until(lambda: plant.load.count == 1, 5)
    for v in (math.nan, math.inf, 1e6):
        c.pub_load.publish(T.load_torque(0, v))
    assert h.spin_until(lambda: plant.n["rejected_load"] == 3, 5)
    c.send(0, 0.0)
    assert h.spin_until(lambda: c.latest() == PNS, 5)
    assert list(c.state(PNS).effort) == [0.0, -1.0]


def test_initial_state_from_parameters(harness):
    h = harness
    c = Client(h)
    x0 = [1.0, 2.0, 0.5, 0.4, 0.001]
    h.add(PlantNode(context=h.ctx, parameter_overrides=params(x0=x0, initial_torque=0.25)))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    m = c.state(0)
    assert list(m.velocity) == x0[:2] and list(m.position) == x0[2:4] and m.effort[0] == 0.25
    assert c.rec.by_stamp(T.GEAR_STATE)[0].th_b == x0[4]


def test_steps_limit_and_exit(harness):
    h = harness
    c = Client(h)
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(steps=3, exit_when_done=True)))
    assert h.spin_until(lambda: c.latest() == 0, 10)
    for k in range(3):
        c.send(k * PNS, 0.1)
        assert h.spin_until(lambda: c.latest() == (k + 1) * PNS, 5)
    assert plant.done and plant.finished
    c.send(3 * PNS, 0.1)
    h.spin_for(0.1)
    assert c.latest() == 3 * PNS
    np.testing.assert_equal(plant.k, 3)

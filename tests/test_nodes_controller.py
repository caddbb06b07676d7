"""pi_node / mpc_node alone, driven by a test client: matching by stamp, repeated samples,
wait_for_profile, bad messages (NaN, Inf, out of range) never becoming torque."""
import math

import pytest

from backlash_pi import PIController
from backlash_common import topics as T
from backlash_msgs.msg import ProfileHorizon
from backlash_common.profile_sync import FOREVER_NS, PROFILE_HORIZON, horizon_message, horizon_qos
from backlash_pi.pi_node import PINode
from sensor_msgs.msg import JointState

from support import Collector, Harness, params

pytestmark = pytest.mark.ros

PNS = 250_000


class Client:
    def __init__(self, h):
        n = self.node = h.client("ctrl_client")
        self.rec = Collector(n, [T.MOTOR_TORQUE_COMMAND, T.CONTROLLER_STATE, T.DIAGNOSTICS])
        self.js = n.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
        self.ref = n.create_publisher(JointState, T.SPEED_REFERENCE, T.qos(T.SPEED_REFERENCE))
        self.load = n.create_publisher(JointState, T.LOAD_TORQUE, T.qos(T.LOAD_TORQUE))
        self.hor = n.create_publisher(ProfileHorizon, PROFILE_HORIZON, horizon_qos())

    def state(self, k, w_m=0.0, w_l=0.0, th_m=0.0, th_l=0.0):
        self.js.publish(T.joint_states(k * PNS, [w_m, w_l, th_m, th_l, 0.0], 0.0, 0.0))

    def commands(self):
        return [(s, m.effort[0]) for s, m in self.rec.msgs[T.MOTOR_TORQUE_COMMAND]]


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def _ready(h, c, node):
    """Wait until the node's subscriptions are matched with the client's publishers."""
    assert h.spin_until(lambda: c.js.get_subscription_count() >= 1 and c.ref.get_subscription_count() >= 1
                        and c.load.get_subscription_count() >= 1, 10)


def test_standalone_pi_answers_by_stamp(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 10.0))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    ref = PIController()
    for k, w_l in enumerate((0.0, 1.0, 2.5)):
        c.state(k, w_m=w_l, w_l=w_l)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5)
        u = ref.update(k * 250e-6, 250e-6, w_l, w_l, 0.0, 10.0, 0.0)
        assert c.commands()[-1] == (k * PNS, u)
    # repeated sample: the same command again, no second update; older sample: ignored
    c.state(2, w_m=2.5, w_l=2.5)
    c.state(1, w_m=1.0, w_l=1.0)
    assert h.spin_until(lambda: len(c.commands()) == 4, 5)
    h.spin_for(0.1)
    assert c.commands()[-1] == c.commands()[-2] and len(c.commands()) == 4
    assert node.n["samples"] == 3 and node.n["repeated_states"] == 1 and node.n["stale_states"] == 1
    cs = c.rec.msgs[T.CONTROLLER_STATE]
    assert h.spin_until(lambda: len(cs) == 3, 2)
    assert [m.sample for _, m in cs] == [0, 1, 2]
    assert all(m.mode == 0 and not m.fallback and m.compute_time > 0 for _, m in cs)
    u = [u for _, u in c.commands()[:3]]
    assert [m.u for _, m in cs] == u and [m.delta_u for _, m in cs] == [u[0] - node.u_init, u[1] - u[0], u[2] - u[1]]


def test_profile_values_by_stamp(harness):
    """A reference change published ahead of time applies from its stamp on."""
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(p=1.0, i=0.0)))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 1.0))
    c.ref.publish(T.speed_reference(3 * PNS, 5.0))
    c.load.publish(T.load_torque(2 * PNS, -1.0))
    assert h.spin_until(lambda: node.ref.count == 2 and node.load.count == 1, 5)
    for k in range(5):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5)
    assert [u for _, u in c.commands()] == [1.0, 1.0, 1.0, 5.0, 5.0]


def test_wait_for_profile_holds_until_horizon(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(wait_for_profile=True, p=1.0, i=0.0)))
    _ready(h, c, node)
    assert h.spin_until(lambda: c.hor.get_subscription_count() >= 1, 10)
    c.state(0)
    h.spin_for(0.2)
    assert c.commands() == [] and node.n["profile_waits"] >= 1
    c.ref.publish(T.speed_reference(0, 2.0))
    c.load.publish(T.load_torque(0, 0.0))
    h.spin_for(0.1)
    assert c.commands() == []          # values received but not proven complete
    c.hor.publish(horizon_message(FOREVER_NS, 0, 0))
    assert h.spin_until(lambda: len(c.commands()) == 1, 5)
    assert c.commands()[0] == (0, 2.0)


def test_wall_clock_sample_0_resent_after_the_profile_is_answered(harness):
    """Wall clock: sample 0 that came before the profile was known is not answered (the plant holds
    and resends it until it is); the resend once the profile is complete is answered, though the
    stream has seen that sample already."""
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(wait_for_profile=True, p=1.0, i=0.0,
                                                                  clock="wall", control_delay=1)))
    _ready(h, c, node)
    assert h.spin_until(lambda: c.hor.get_subscription_count() >= 1, 10)
    c.state(0)
    h.spin_for(0.2)
    assert c.commands() == [] and node.n["profile_waits"] == 1
    c.ref.publish(T.speed_reference(0, 2.0))
    c.load.publish(T.load_torque(0, 0.0))
    c.hor.publish(horizon_message(FOREVER_NS, 0, 0))
    assert h.spin_until(lambda: node.sync.ready(0, node.ref, node.load), 5)
    c.state(0)                                     # the plant's resend
    assert h.spin_until(lambda: len(c.commands()) == 1, 5), node.n
    assert c.commands()[0] == (0, 2.0)


def _state_msg(**over):
    m = T.joint_states(0, [0.0, 0.0, 0.0, 0.0, 0.0], 0.0, 0.0)
    for k, v in over.items():
        setattr(m, k, v)
    return m


BAD_STATES = [
    ("nan speed", _state_msg(velocity=[math.nan, 0.0])),
    ("inf position", _state_msg(position=[0.0, math.inf])),
    ("speed out of range", _state_msg(velocity=[0.0, 1e6])),
    ("wrong names", _state_msg(name=["a", "b"])),
    ("missing velocity", _state_msg(velocity=[])),
]


def test_bad_joint_states_never_become_torque(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx))
    _ready(h, c, node)
    for _, m in BAD_STATES:
        c.js.publish(m)
    assert h.spin_until(lambda: node.n["rejected_states"] == len(BAD_STATES), 5)
    h.spin_for(0.1)
    assert c.commands() == []
    c.state(0, w_l=1.0)                 # a valid state for the same sample still works
    assert h.spin_until(lambda: len(c.commands()) == 1, 5)
    assert math.isfinite(c.commands()[0][1])


def test_bad_profile_values_are_refused(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(p=1.0, i=0.0)))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 3.0))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    for v in (math.nan, math.inf, -1e9):
        c.ref.publish(T.speed_reference(0, v))
    for v in (math.nan, -math.inf, 1e4):
        c.load.publish(T.load_torque(0, v))
    assert h.spin_until(lambda: node.n["rejected_reference"] == 3 and node.n["rejected_load"] == 3, 5)
    c.state(0)
    assert h.spin_until(lambda: len(c.commands()) == 1, 5)
    assert c.commands()[0] == (0, 3.0)


def test_core_output_nan_is_not_published(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx))
    _ready(h, c, node)

    class Broken:
        info = node.ctrl.info
        fallback_count = 0

        def update(self, *a):
            return math.nan

    node.ctrl = Broken()
    c.state(0)
    assert h.spin_until(lambda: node.n["bad_outputs"] == 1, 5)
    h.spin_for(0.1)
    assert c.commands() == []


def test_output_clamped_to_max_torque(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(config="unsaturated", max_torque=5.0)))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 100.0))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    c.state(0)
    assert h.spin_until(lambda: len(c.commands()) == 1, 5)
    assert c.commands()[0][1] == 5.0 and node.n["clamped_outputs"] == 1


def test_mpc_node_standalone(harness):
    from backlash_mpc.mpc_node import MPCNode
    h = harness
    c = Client(h)
    node = h.add(MPCNode(context=h.ctx))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 50.0))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    for k in range(3):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 10)
    assert all(math.isfinite(u) and abs(u) <= 10.0 + 1e-9 for _, u in c.commands())
    cs = c.rec.msgs[T.CONTROLLER_STATE]
    assert h.spin_until(lambda: len(cs) == 3, 2)
    assert {m.mode for _, m in cs} <= {1, -1, 2, -2}


def _mpc_with_a_gap(h, **over):
    """An MPC node (delay 3) given samples 0-4, then 9: (client, node) once all six are answered."""
    from backlash_mpc.mpc_node import MPCNode
    c = Client(h)
    node = h.add(MPCNode(context=h.ctx, parameter_overrides=params(control_delay=3, **over)))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 50.0))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    for i, k in enumerate([0, 1, 2, 3, 4, 9]):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == i + 1, 10)
    return c, node


def test_the_node_tells_the_mpc_of_the_samples_it_skipped(harness):
    """A gap in the samples the node computes (skipped on the wall clock, never come): the node
    calls ``skip`` first, so the delay compensation predicts over the command the plant holds."""
    c, node = _mpc_with_a_gap(harness)
    u = {s // PNS: v for s, v in c.commands()}
    # u_4 held over the intervals of samples 5 to 8, then u_9: the last N acting are u_4, u_4, u_9
    assert node.ctrl._memory()[2] == [u[4], u[4], u[9]]


def test_with_a_plan_the_node_resumes_the_mpc_from_it_after_a_gap(harness):
    """command_plan: each command carries the plan (motor/plan/1..M); after a gap the node calls
    ``resume``, so the MPC's memory is that of the planned samples the plant applied, and its
    committed torques are the plan's entries, not u_(k-1) held (compare the test above)."""
    M = 6
    c, node = _mpc_with_a_gap(harness, command_plan=M)
    msgs = c.rec.by_stamp(T.MOTOR_TORQUE_COMMAND)
    assert all(list(m.name) == ["motor"] + [f"motor/plan/{j}" for j in range(1, M + 1)] for m in msgs.values())
    plan4 = tuple(msgs[4 * PNS].effort[1:])
    # the plant applied plan4's entries for samples 5 to 8: the last N acting are u_7, u_8 planned, u_9
    assert node.ctrl._memory()[2] == [plan4[2], plan4[3], msgs[9 * PNS].effort[0]]
    assert plan4[2] != plan4[3] or plan4[3] != msgs[4 * PNS].effort[0]      # not a held u_4


def test_command_plan_is_refused_in_one_line_where_it_cannot_be(harness):
    from backlash_common.parameters import NodeConfigError
    from backlash_mpc.mpc_node import MPCNode
    with pytest.raises(NodeConfigError, match=r"^parameter 'command_plan' = 65: must be >= 0 and <= 64 samples$"):
        MPCNode(context=harness.ctx, parameter_overrides=params(command_plan=65))
    with pytest.raises(NodeConfigError, match="command_plan = 4: plan_horizon >= 1 needs compensate_delay"):
        MPCNode(context=harness.ctx, parameter_overrides=params(command_plan=4, control_delay=2,
                                                               compensate_delay=False))


def _unanswered_pi(h, prefix: str, topics, **over):
    """A PI node in a namespace of its own (a reader of another test's process that died keeps
    matching its topics until its DDS lease expires) whose sample 0, sent three times, has not been
    answered; (names, client node, collector of ``topics``, node, state(k) sender)."""
    import os
    N = T.names(f"/{prefix}_{os.getpid()}")
    n = h.client(f"{prefix}_client")
    js = n.create_publisher(JointState, N.JOINT_STATES, T.qos(N.JOINT_STATES))
    got = Collector(n, [getattr(N, t) for t in topics])
    node = h.add(PINode(context=h.ctx, namespace=N.namespace, parameter_overrides=params(**over)))
    assert h.spin_until(lambda: js.get_subscription_count() >= 1 and got.matched(), 10)

    def state(k):
        js.publish(T.joint_states(k * PNS, [0.0, 0.0, 0.0, 0.0, 0.0], 0.0, 0.0))
    for _ in range(3):
        state(0)
        h.spin_for(0.05)
    assert got.msgs[N.MOTOR_TORQUE_COMMAND] == [] and node.n["start_waits"] >= 1 and node.n["samples"] == 0
    return N, n, got, node, state


def test_sample_0_waits_for_the_readers_of_the_commands(harness):
    """wait_for_command_subscribers: sample 0 is answered only once /motor_torque_command has that many
    matched readers (the plant resends it until then), so that a recorder misses no command."""
    h = harness
    N, _, got, node, state = _unanswered_pi(h, "wfs", ["MOTOR_TORQUE_COMMAND", "CONTROLLER_STATE"],
                                            wait_for_command_subscribers=2, wait_for_state_subscribers=1)
    late = Collector(h.client("late_reader"), [N.MOTOR_TORQUE_COMMAND])      # a second reader joins
    assert h.spin_until(lambda: node.pub_cmd.get_subscription_count() >= 2, 10)
    state(0)
    assert h.spin_until(lambda: len(got.msgs[N.MOTOR_TORQUE_COMMAND]) == 1
                        and len(late.msgs[N.MOTOR_TORQUE_COMMAND]) == 1, 5)
    waits = node.n["start_waits"]
    state(1)
    assert h.spin_until(lambda: len(got.msgs[N.MOTOR_TORQUE_COMMAND]) == 2, 5) and node.n["start_waits"] == waits


def test_sample_0_waits_for_the_recorder_of_the_batches(harness):
    """wait_for_recorder: with record_batch sample 0 is answered only once the controller's
    record_batch writer has matched that many readers (the plant resends it until then): a batch
    history no reader matched would leave with the process."""
    from backlash_msgs.msg import RecordBatch
    h = harness
    N, n, got, node, state = _unanswered_pi(h, "wfr", ["MOTOR_TORQUE_COMMAND"], record_batch=0.05,
                                            wait_for_recorder=1)
    n.create_subscription(RecordBatch, N.RECORD_BATCH, lambda _m: None, T.qos(N.RECORD_BATCH), raw=True)
    assert h.spin_until(lambda: node.tap.publisher.get_subscription_count() >= 1, 10)
    state(0)
    assert h.spin_until(lambda: len(got.msgs[N.MOTOR_TORQUE_COMMAND]) == 1, 5) and node.n["samples"] == 1


def test_the_sim_clock_summary_follows_simulated_time(harness):
    """On the sim clock the /diagnostics summary comes every diagnostics_period of simulated time
    (the sample stamps): none while no sample comes however long that takes, then one per period
    of samples, stamped with the sample that completed it."""
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(p=1.0, i=0.0, diagnostics_period=0.001)))
    _ready(h, c, node)
    name = f"{node.get_name()}: pi controller"

    def summaries():
        return [s.sec * 1_000_000_000 + s.nanosec for s in
                (m.header.stamp for _, m in c.rec.msgs[T.DIAGNOSTICS] if any(st.name == name for st in m.status))]
    c.state(0)
    assert h.spin_until(lambda: len(c.commands()) == 1, 5)
    before = summaries()
    h.spin_for(0.3)                       # wall time passes, simulated time does not
    assert summaries() == before
    for k in range(1, 13):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5)
    assert h.spin_until(lambda: len(summaries()) >= len(before) + 3, 5)
    h.spin_for(0.1)
    assert summaries()[len(before):] == [4 * PNS, 8 * PNS, 12 * PNS]
    assert node.get_clock().now().nanoseconds == 12 * PNS     # the node clock: the last sample

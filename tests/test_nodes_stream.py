"""pi_node / mpc_node follow the sample stream they serve: a stray /joint_states does not silence
them, a restarted stream (a restarted plant) resets them and is answered, both said on
/diagnostics; the plant survives a restarted controller."""
import math
import time

import pytest

from backlash_common import topics as T
from backlash_pi import PIController
from backlash_pi.pi_node import PINode

from support import Harness, params
from test_nodes_controller import PNS, Client, _ready

pytestmark = pytest.mark.ros


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def _diag_values(c, name_part="pi controller"):
    out = {}
    for _, m in c.rec.msgs[T.DIAGNOSTICS]:
        for st in m.status:
            if name_part in st.name:
                out = {kv.key: kv.value for kv in st.values}
    return out


def test_a_stray_sample_does_not_silence_the_controller(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(p=1.0, i=0.0, diagnostics_period=0.05)))
    _ready(h, c, node)
    for k in range(3):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5)
    c.state(1600)                        # a sample of another run, 0.4 s later
    for k in (3, 4, 5):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5), node.n
    assert [s for s, _ in c.commands()] == [k * PNS for k in range(6)]
    assert node.n["stray_states"] == 1 and node.n["stream_restarts"] == 0
    assert h.spin_until(lambda: _diag_values(c).get("stray_states") == "1", 5)


def test_a_stray_sample_does_not_silence_the_wall_clock_controller(harness):
    """On the wall clock the controller skips a sample that arrives too late for its command to meet
    the deadline (``skipped_samples``), judged against the fastest delivery seen: the client here
    stamps its samples as a plant does, from its own clock on the period grid, so that a slow
    test run is a late plant, not a silenced controller; a sample skipped all the same (a loaded
    machine) is counted and the next one sent."""
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(
        p=1.0, i=0.0, diagnostics_period=0.05, clock="wall", control_delay=4, max_jump=0.5)))
    _ready(h, c, node)
    sent = []
    t0 = time.monotonic_ns()

    def answer_one():
        """Send samples stamped by the wall clock until one is answered (each answered or skipped)."""
        for _ in range(20):
            k = max(sent[-1] + 1 if sent else 0, (time.monotonic_ns() - t0) // PNS)
            sent.append(k)
            done = len(c.commands()) + node.n["skipped_samples"]
            c.state(k)
            assert h.spin_until(lambda: len(c.commands()) + node.n["skipped_samples"] == done + 1, 5), node.n
            if c.commands() and c.commands()[-1][0] == k * PNS:
                return
        raise AssertionError(f"20 samples in a row skipped: {node.n}")

    for _ in range(3):
        answer_one()
    c.state(sent[-1] + 4 * 4000)         # a sample of another run, 4 s later
    for _ in range(3):
        answer_one()
    got = [s for s, _ in c.commands()]
    assert len(got) == 6 and set(got) <= {k * PNS for k in sent}
    assert len(sent) - len(got) == node.n["skipped_samples"]
    assert node.n["stray_states"] == 1 and node.n["stream_restarts"] == 0
    assert h.spin_until(lambda: _diag_values(c).get("stray_states") == "1", 5)


def test_the_wall_clock_controller_catches_up_on_the_samples_that_can_still_be_on_time(harness, monkeypatch):
    """Samples that queued up while the controller was held off (``_serve_queue``, the loop of
    its own process): oldest first, each whose command can still meet its deadline with two
    periods to spare is computed, the older ones are skipped; the newest is computed unless more
    than N periods late. The node's clock is a fake one here."""
    from types import SimpleNamespace
    from rclpy.serialization import serialize_message
    from backlash_common import controller_node as CN
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(
        p=1.0, i=0.0, diagnostics_period=10.0, clock="wall", control_delay=5)))
    _ready(h, c, node)
    now = [10**12]

    def queue(*ks):
        msgs = [(serialize_message(T.joint_states(k * PNS, [0.0] * 5, 0.0, 0.0)), None) for k in ks]
        return lambda: msgs.pop(0) if msgs else None
    with monkeypatch.context() as m:
        m.setattr(CN, "time", SimpleNamespace(monotonic_ns=lambda: now[0], perf_counter=time.perf_counter,
                                             process_time=time.process_time))
        node._serve_queue(queue(0))
        now[0] += PNS
        node._serve_queue(queue(1))            # on time: the fastest delivery
        now[0] += 12 * PNS                     # held off for 12 periods: samples 2 to 13 queued
        node._serve_queue(queue(*range(2, 14)))
    # sample j is (13 - j) periods late: 2..9 more than N - 2 = 3 (skipped), 10..12 and the newest not
    assert h.spin_until(lambda: len(c.commands()) == 6, 5), node.n
    assert [s // PNS for s, _ in c.commands()] == [0, 1, 10, 11, 12, 13]
    assert node.n["skipped_samples"] == 8 and node.n["backlog_max"] == 12


def _fake_clock(monkeypatch, now):
    from types import SimpleNamespace
    from backlash_common import controller_node as CN
    monkeypatch.setattr(CN, "time", SimpleNamespace(monotonic_ns=lambda: now[0], perf_counter=time.perf_counter,
                                                    process_time=time.process_time))


def _wall_pi(h):
    """A client and a ready wall-clock PI node (delay 2) of harness ``h``."""
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(diagnostics_period=10.0, clock="wall",
                                                                  control_delay=2)))
    _ready(h, c, node)
    return c, node


def test_the_wall_clock_controller_goes_on_after_the_plant_stalled(harness, monkeypatch):
    """A plant held up for longer than max_jump (a loaded VM: 55 periods, max_jump 40) publishes
    only its newest sample once it caught up: the stream goes on (it is where the plant's clock
    is, judged from the fastest delivery seen), the controller computes it, skipping the samples
    between as the offline controller does, and is not reset; a sample far ahead of the plant's
    clock is still a stray. Then the plant restarts (sample 0 again, a new timeline, much later on
    the node's clock): its samples are computed, not judged late against the old timeline. The
    node's clock is a fake one here."""
    from rclpy.serialization import serialize_message
    h = harness
    c, node = _wall_pi(h)
    now = [10**12]
    w = {k: 0.01 * k for k in range(2000)}

    def serve(k, late=0):
        """Sample k, taken ``late`` ns after its fastest delivery."""
        raw = serialize_message(T.joint_states(k * PNS, [w[k], w[k], 0.0, 0.0, 0.0], 0.0, 0.0))
        now[0] = t0 + k * PNS + late
        msgs = [(raw, None)]
        node._serve_queue(lambda: msgs.pop(0) if msgs else None)
    _fake_clock(monkeypatch, now)
    t0 = now[0]
    for k in range(5):
        serve(k)
    serve(60, late=2_000)        # samples 5-59 never published (the plant caught up)
    serve(61)
    serve(1000, late=-(1000 - 62) * PNS)     # another run's sample, far ahead of the plant's clock
    serve(62)
    assert h.spin_until(lambda: len(c.commands()) == 8, 5), node.n
    got = c.commands()
    assert [s // PNS for s, _ in got] == [0, 1, 2, 3, 4, 60, 61, 62]
    ref = PIController(node.ctrl.params)         # (the PI's sum runs over the samples it computed)
    w_ref, T_l = node.ref.value_at(0), node.load.value_at(0)
    assert [u for _, u in got] == [ref.update(k * 250e-6, 250e-6, w[k], w[k], 0.0, w_ref, T_l)
                                   for k in (0, 1, 2, 3, 4, 60, 61, 62)]
    assert node.n["stray_states"] == 1 and node.n["stream_resyncs"] == 0 and node.n["skipped_samples"] == 0
    # the plant restarts 10 s later on the node's clock: a new timeline
    t0 = now[0] + 10**10
    for k in range(4):
        serve(k)
    assert h.spin_until(lambda: len(c.commands()) == 12, 5), node.n
    assert [s // PNS for s, _ in c.commands()[8:]] == [0, 1, 2, 3]
    assert node.n["stream_restarts"] == 1 and node.n["skipped_samples"] == 0


def test_a_controller_held_off_from_the_start_judges_by_the_reception_not_by_its_taking(harness, monkeypatch):
    """The plant's clock is judged from when the middleware received the samples (the receive
    thread's ``received_timestamp``), not from when the controller's loop took them: a controller
    that took every sample 50 periods late from the start (a loaded machine at normal scheduling)
    skips those whose commands could only be late, and a plant's newest sample after a stall
    longer than max_jump goes on: not a stray (taking times alone would have made the late
    deliveries the fastest seen, the plant's clock 50 periods behind). Fake node clock."""
    from rclpy.serialization import serialize_message
    h = harness
    c, node = _wall_pi(h)
    now = [10**12]
    t0 = now[0]

    def serve(k, late):
        """Sample k, received on time by the middleware, taken ``late`` ns after that."""
        raw = serialize_message(T.joint_states(k * PNS, [0.0] * 5, 0.0, 0.0))
        recv = t0 + k * PNS
        now[0] = recv + late
        msgs = [(raw, {"received_timestamp": recv + node._rt_off})]
        node._serve_queue(lambda: msgs.pop(0) if msgs else None)
    _fake_clock(monkeypatch, now)
    for k in range(5):
        serve(k, late=50 * PNS)      # 12.5 ms late: more than max_jump (10 ms) and the delay
    serve(60, late=0)                # samples 5-59 never published (the plant caught up)
    serve(61, late=0)
    assert h.spin_until(lambda: len(c.commands()) == 3, 5), node.n
    assert [s // PNS for s, _ in c.commands()] == [0, 60, 61]
    assert node.n["skipped_samples"] == 4 and node.n["stray_states"] == 0 and node.n["stream_resyncs"] == 0


def test_the_timer_triggered_controller_takes_up_the_sample_after_a_stall(harness, monkeypatch):
    """``trigger`` timer: the node's own tick computes from the latest sample; after a plant stall
    longer than max_jump that sample is the one it caught up to, not a stray (the node's clock a
    fake one; its ticks do not run here: the samples go to the handler directly)."""
    from rclpy.serialization import serialize_message
    h = harness
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(diagnostics_period=10.0, clock="wall",
                                                                  control_delay=2, trigger="timer")))
    now = [10**12]
    _fake_clock(monkeypatch, now)
    for k in (*range(5), 60, 61):               # 5-59 never published: the plant caught up
        now[0] = 10**12 + k * PNS + (2_000 if k == 60 else 0)
        node._on_joint_states(serialize_message(T.joint_states(k * PNS, [0.0] * 5, 0.0, 0.0)))
        assert node.latest[0] == k * PNS, (k, node.n)
    now[0] += PNS
    node._on_joint_states(serialize_message(T.joint_states(2000 * PNS, [0.0] * 5, 0.0, 0.0)))   # another run's
    assert node.latest[0] == 61 * PNS
    assert node.n["stray_states"] == 1 and node.n["stream_resyncs"] == 0 and node.n["stream_restarts"] == 0


def test_a_restarted_stream_resets_the_controller_and_is_answered(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(diagnostics_period=10.0)))
    _ready(h, c, node)
    c.ref.publish(T.speed_reference(0, 10.0))
    assert h.spin_until(lambda: node.ref.count == 1, 5)
    for k in range(20):
        c.state(k, w_l=0.5 * k, w_m=0.5 * k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5)
    # the plant restarts: sample 0 (resent until answered), 1, 2 again
    fresh = PIController()
    c.state(0)
    assert h.spin_until(lambda: len(c.commands()) == 21, 5), node.n
    c.state(0)
    assert h.spin_until(lambda: len(c.commands()) == 22, 5)
    for k in (1, 2):
        c.state(k, w_l=1.0, w_m=1.0)
        assert h.spin_until(lambda: len(c.commands()) == 22 + k, 5)
    want = [fresh.update(0.0, 250e-6, 0.0, 0.0, 0.0, 10.0, 0.0)]
    want += [fresh.update(k * 250e-6, 250e-6, 1.0, 1.0, 0.0, 10.0, 0.0) for k in (1, 2)]
    got = c.commands()[20:]
    assert [s for s, _ in got] == [0, 0, PNS, 2 * PNS]
    assert [u for _, u in got] == [want[0], want[0], want[1], want[2]]     # as a fresh controller
    assert node.n["stream_restarts"] == 1 and node.n["repeated_states"] == 1
    # said on /diagnostics at once (not only at the diagnostics period)
    assert h.spin_until(lambda: _diag_values(c).get("stream_restarts") == "1", 5)


def test_a_stray_sample_zero_costs_no_sample(harness):
    h = harness
    c = Client(h)
    node = h.add(PINode(context=h.ctx, parameter_overrides=params(p=1.0, i=0.0)))
    _ready(h, c, node)
    for k in range(10):
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 1, 5)
    c.state(0)                           # a stray sample 0 (another plant): taken as a restart ...
    assert h.spin_until(lambda: len(c.commands()) == 11, 5)
    for k in (10, 11):                   # ... but the live stream goes on: it resumes at once
        c.state(k)
        assert h.spin_until(lambda: len(c.commands()) == k + 2, 5)
    assert [s for s, _ in c.commands()[-2:]] == [10 * PNS, 11 * PNS]
    assert node.n["stream_restarts"] == 1 and node.n["stream_resumes"] == 1
    assert all(math.isfinite(u) for _, u in c.commands())


def test_the_plant_survives_a_restarted_controller(harness):
    """Lockstep, delay 1: the controller goes away mid-run and a new one starts. The plant resends
    its current sample while the command due is late, the new controller answers it, and the plant
    steps on at once (a newer command than the one due: that one never comes), well before its
    sim_wait_timeout watchdog."""
    from backlash_plant.plant_node import PlantNode
    h = harness
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(
        control_delay=1, sim_wait_timeout=60.0, resend_period=0.05)))
    pi = h.add(PINode(context=h.ctx, parameter_overrides=params(control_delay=1)))
    assert h.spin_until(lambda: plant.k >= 50, 20)
    pi._compute = lambda *a: None         # the controller dies: it answers nothing more ...
    h.spin_for(0.2)
    h.executor.remove_node(pi)            # ... and leaves the graph
    h.nodes.remove(pi)
    pi.destroy_node()
    h.spin_for(0.1)
    k0 = plant.k
    h.spin_for(0.2)
    assert plant.k == k0                  # nobody answers: the plant waits (no watchdog for 60 s)
    pi2 = h.add(PINode(context=h.ctx, parameter_overrides=params(control_delay=1)))
    assert h.spin_until(lambda: plant.k >= k0 + 50, 20), (plant.k, plant.n)
    assert plant.n["resends"] >= 1 and pi2.n["samples"] >= 45
    assert pi2.n["stray_states"] == 0

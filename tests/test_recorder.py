"""RecorderNode in-process: no loss at a high rate, latched topics, sim time, bad output."""
from __future__ import annotations

import time

import pytest
from rclpy.parameter import Parameter

from backlash_common import topics as T
from backlash_tools.bag import BagError, BagReader
from backlash_tools.recorder_node import RecorderNode
from support import events_executor, plain, ros_context, spin_for, spin_until

pytestmark = pytest.mark.ros


def _params(**kw):
    out = []
    for k, v in kw.items():
        if isinstance(v, list):
            out.append(Parameter(k, Parameter.Type.STRING_ARRAY, v))
        elif isinstance(v, bool):
            out.append(Parameter(k, Parameter.Type.BOOL, v))
        else:
            out.append(Parameter(k, Parameter.Type.STRING, str(v)))
    return out


def test_high_rate_no_loss_and_latched(tmp_path):
    """8000 /joint_states in bursts of 250 (each burst = 62.5 ms of 4 kHz data, sent at once),
    plus /gear_events and a latched /speed_reference published before the recorder started."""
    from rosbags.highlevel import AnyReader
    out = tmp_path / "rec"
    n_total, burst = 8000, 250
    with ros_context() as ctx:
        ex = events_executor(ctx)
        pub_node = __import__("rclpy").create_node("test_publisher", context=ctx)
        from sensor_msgs.msg import JointState
        from backlash_msgs.msg import GearEvents
        js = pub_node.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
        ev = pub_node.create_publisher(GearEvents, T.GEAR_EVENTS, T.qos(T.GEAR_EVENTS))
        ref = pub_node.create_publisher(JointState, T.SPEED_REFERENCE, T.qos(T.SPEED_REFERENCE))
        ref.publish(T.speed_reference(0, 100.0))  # before the recorder exists: latched
        rec = RecorderNode(context=ctx, parameter_overrides=_params(
            output=out, topics=[T.JOINT_STATES, T.GEAR_EVENTS, T.SPEED_REFERENCE]))
        try:
            ex.add_node(pub_node)
            ex.add_node(rec)
            assert spin_until(ex, lambda: js.get_subscription_count() > 0 and
                              ev.get_subscription_count() > 0, 10.0), "recorder not discovered"
            assert spin_until(ex, lambda: rec.counts[T.SPEED_REFERENCE] == 1, 5.0)
            sent = 0
            t0 = time.monotonic()
            while sent < n_total:
                for _ in range(burst):
                    js.publish(T.joint_states(sent * 250_000, [sent, 0, 0, 0, 0], 0.0, 0.0))
                    sent += 1
                ev.publish(T.gear_events(sent * 250_000, []))
                assert spin_until(ex, lambda: rec.counts[T.JOINT_STATES] >= sent, 10.0), \
                    f"recorder stuck at {rec.counts[T.JOINT_STATES]} of {sent}"
                rec.poll()
            elapsed = time.monotonic() - t0
            spin_until(ex, lambda: rec.counts[T.GEAR_EVENTS] >= n_total // burst, 5.0)
        finally:
            counts = rec.close()
            rec.destroy_node()
            pub_node.destroy_node()
            ex.shutdown()
    assert counts == {T.JOINT_STATES: n_total, T.GEAR_EVENTS: n_total // burst,
                      T.SPEED_REFERENCE: 1}
    assert elapsed < 30
    with BagReader(out) as r:
        assert not r.truncated
        stamps = [t for _, t, _ in r.messages(topics=[T.JOINT_STATES])]
        assert stamps == [k * 250_000 for k in range(n_total)]  # no gap, log time = stamp
        ref_msgs = list(r.messages(topics=[T.SPEED_REFERENCE]))
        assert [plain(m)["velocity"] for _, _, m in ref_msgs] == [[100.0]]
        assert r.topics[T.SPEED_REFERENCE].qos[0]["durability"] == "transient_local"
        assert r.topics[T.JOINT_STATES].qos[0]["reliability"] == "reliable"
        assert r.topics[T.JOINT_STATES].qos[0]["depth"] == T.SAMPLE_DEPTH   # as offered
    with AnyReader([out]) as ar:  # independent reader, every message decodes
        decoded = [ar.deserialize(raw, c.msgtype) for c, _, raw in ar.messages()]
    assert len(decoded) == sum(counts.values())
    assert [d.velocity[0] for d in decoded if d.__msgtype__ == "sensor_msgs/msg/JointState"
            and len(d.position) == 2] == [float(k) for k in range(n_total)]


def test_sim_time_receive_time_for_unstamped_and_discovered_type(tmp_path):
    """/chatter (std_msgs/String: no stamp, not a stack topic, type found in the graph) is logged
    at the node clock, which follows /clock with use_sim_time; /clock itself at its stamp."""
    import rclpy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    out = tmp_path / "sim"
    with ros_context() as ctx:
        ex = events_executor(ctx)
        pub_node = rclpy.create_node("test_sim_publisher", context=ctx)
        clock_pub = pub_node.create_publisher(Clock, T.CLOCK, T.qos(T.CLOCK))
        chatter = pub_node.create_publisher(String, "/chatter", 10)
        rec = RecorderNode(context=ctx, parameter_overrides=_params(
            output=out, topics=[T.CLOCK, "/chatter"], use_sim_time=True))
        try:
            ex.add_node(pub_node)
            ex.add_node(rec)
            assert spin_until(ex, lambda: (rec.poll() or True) and "/chatter" in rec._subs
                              and chatter.get_subscription_count() > 0
                              and clock_pub.get_subscription_count() >= 2, 10.0)
            for sim_s in (5, 6):
                clock_pub.publish(T.clock(sim_s * 1_000_000_000))
                assert spin_until(ex, lambda: rec.get_clock().now().nanoseconds ==
                                  sim_s * 1_000_000_000, 5.0)
                chatter.publish(String(data=f"at {sim_s}"))
                n = sim_s - 4
                assert spin_until(ex, lambda: rec.counts["/chatter"] == n, 5.0)
        finally:
            rec.close()
            rec.destroy_node()
            pub_node.destroy_node()
            ex.shutdown()
    with BagReader(out) as r:
        assert r.topics["/chatter"].type == "std_msgs/msg/String"
        assert [(t, m.data) for _, t, m in r.messages(topics=["/chatter"])] == \
            [(5_000_000_000, "at 5"), (6_000_000_000, "at 6")]
        assert [t for _, t, _ in r.messages(topics=[T.CLOCK])] == [5_000_000_000, 6_000_000_000]


def test_bad_output_refused_before_subscribing(tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "metadata.yaml").write_text("x")
    with ros_context() as ctx:
        for output, words in ((tmp_path / "used", "not empty"),
                              ("/proc/backlash_recorder_bag", "cannot create")):
            with pytest.raises(BagError, match=words):
                RecorderNode(context=ctx, parameter_overrides=_params(output=output))
        with pytest.raises(BagError, match="log_time"):
            RecorderNode(context=ctx, parameter_overrides=_params(
                output=tmp_path / "x", log_time="bogus"))
    assert not (tmp_path / "x").exists()


def test_adapts_to_best_effort_publisher(tmp_path):
    """A best-effort publisher does not match the recorder's reliable subscription: the graph
    check resubscribes best effort, and the offered QoS stored is the publisher's."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    out = tmp_path / "be"
    with ros_context() as ctx:
        ex = events_executor(ctx)
        pub_node = rclpy.create_node("test_be_publisher", context=ctx)
        pub = pub_node.create_publisher(JointState, T.JOINT_STATES, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        rec = RecorderNode(context=ctx, parameter_overrides=_params(
            output=out, topics=[T.JOINT_STATES]))
        try:
            ex.add_node(pub_node)
            ex.add_node(rec)
            assert spin_until(ex, lambda: (rec.poll(force=True) or True)
                              and pub.get_subscription_count() > 0, 10.0)
            assert rec._sub_qos[T.JOINT_STATES].reliability == ReliabilityPolicy.BEST_EFFORT
            for k in range(20):
                pub.publish(T.joint_states(k, [0] * 5, 0, 0))
                spin_for(ex, 0.005)
            spin_until(ex, lambda: rec.counts[T.JOINT_STATES] >= 20, 5.0)
        finally:
            rec.close()
            rec.destroy_node()
            pub_node.destroy_node()
            ex.shutdown()
    with BagReader(out) as r:
        assert r.topics[T.JOINT_STATES].count >= 18  # best effort: a loss is allowed
        assert r.topics[T.JOINT_STATES].qos[0]["reliability"] == "best_effort"


def test_namespace_records_the_stack_of_that_namespace(tmp_path):
    """namespace:=/drive2 (or the node's own namespace): the stack's relative names resolve under
    it, /clock and /diagnostics stay global; another namespace's (or the root's) stack is not
    recorded; the bag holds the resolved names."""
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    out = tmp_path / "ns"
    N = T.names("/drive2")
    with ros_context() as ctx:
        ex = events_executor(ctx)
        in_ns = rclpy.create_node("test_ns_publisher", namespace="/drive2", context=ctx)
        at_root = rclpy.create_node("test_root_publisher", context=ctx)
        js2 = in_ns.create_publisher(JointState, T.REL.JOINT_STATES, T.qos(T.REL.JOINT_STATES))
        ref2 = in_ns.create_publisher(JointState, T.REL.SPEED_REFERENCE, T.qos(T.REL.SPEED_REFERENCE))
        js0 = at_root.create_publisher(JointState, T.REL.JOINT_STATES, T.qos(T.REL.JOINT_STATES))
        clock = at_root.create_publisher(Clock, T.CLOCK, T.qos(T.CLOCK))
        ref2.publish(T.speed_reference(0, 5.0))           # latched, before the recorder
        rec = RecorderNode(context=ctx, parameter_overrides=_params(output=out, namespace="/drive2"))
        # relative names in `topics` resolve in the node's namespace when the parameter is empty
        other = RecorderNode(node_name="test_other_recorder", context=ctx, namespace="/drive3",
                             parameter_overrides=_params(output=tmp_path / "other",
                                                         topics=["joint_states", "/clock", "/abs/x"]))
        try:
            assert rec.topics == N.recorded() and rec.namespace == "/drive2"
            assert other.topics == ["/drive3/joint_states", "/clock", "/abs/x"]
            ex.add_node(in_ns)
            ex.add_node(at_root)
            ex.add_node(rec)
            assert spin_until(ex, lambda: js2.get_subscription_count() > 0 and js0.get_subscription_count() == 0
                              and clock.get_subscription_count() > 0, 10.0)
            for k in range(5):
                js2.publish(T.joint_states(k * 250_000, [k, 0, 0, 0, 0], 0.0, 0.0))
                js0.publish(T.joint_states(k * 250_000, [-k, 0, 0, 0, 0], 0.0, 0.0))
            clock.publish(T.clock(250_000))
            assert spin_until(ex, lambda: rec.counts[N.JOINT_STATES] == 5 and rec.counts[T.CLOCK] == 1
                              and rec.counts[N.SPEED_REFERENCE] == 1, 10.0)
            spin_for(ex, 0.1)
        finally:
            counts = rec.close()
            other.close()
            for n in (rec, other, in_ns, at_root):
                n.destroy_node()
            ex.shutdown()
    assert T.JOINT_STATES not in counts and counts[N.JOINT_STATES] == 5
    with BagReader(out) as r:
        assert set(r.topics) == {N.JOINT_STATES, N.SPEED_REFERENCE, T.CLOCK}
        assert [plain(m)["velocity"][0] for _, _, m in r.messages(topics=[N.JOINT_STATES])] == [0, 1, 2, 3, 4]


def test_bad_namespace_refused(tmp_path):
    with ros_context() as ctx:
        with pytest.raises(BagError, match="namespace"):
            RecorderNode(context=ctx, parameter_overrides=_params(output=tmp_path / "x", namespace="/a b"))
    assert not (tmp_path / "x").exists()


def test_drain_writes_what_keeps_arriving_after_the_stop(tmp_path):
    """recorder_node.drain (after SIGINT/SIGTERM): messages still arriving, here one every 20 ms for
    0.6 s (a recorder starved by the loop catching up), are all written: the drain ends only after a
    quiet slice; bounded by its limit when they never stop."""
    import rclpy
    from sensor_msgs.msg import JointState
    from backlash_tools.recorder_node import drain
    with ros_context() as ctx:
        ex = events_executor(ctx)
        pub_node = rclpy.create_node("test_drain_publisher", context=ctx)
        js = pub_node.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
        rec = RecorderNode(context=ctx, parameter_overrides=_params(output=tmp_path / "rec", topics=[T.JOINT_STATES]))
        sent = []

        def tick():
            if len(sent) < 30:
                js.publish(T.joint_states(len(sent) * 250_000, [0, 0, 0, 0, 0], 0.0, 0.0))
                sent.append(1)
        try:
            ex.add_node(pub_node)
            ex.add_node(rec)
            assert spin_until(ex, lambda: js.get_subscription_count() > 0, 10.0)
            pub_node.create_timer(0.02, tick)
            drain(ex, rec, quiet=0.5, limit=20.0)
            assert len(sent) == 30 and rec.counts[T.JOINT_STATES] == 30
            t0 = time.monotonic()
            pub_node.create_timer(0.01, lambda: js.publish(T.joint_states(0, [0, 0, 0, 0, 0], 0.0, 0.0)))
            drain(ex, rec, quiet=0.5, limit=1.0)           # never quiet: the limit ends it
            assert time.monotonic() - t0 < 10.0
        finally:
            rec.close()
            rec.destroy_node()
            pub_node.destroy_node()
            ex.shutdown()


def test_from_batches_writes_each_entry_on_its_topic_and_counts_a_lost_batch(tmp_path):
    """from_batches: no reader on the per-sample topics; the entries of a node's RecordBatch
    messages land on their own topics at their stamps, with their publication times; a topic the
    recorder does not record is left out; a gap in a source's entries is counted as lost."""
    import rclpy
    from backlash_msgs.msg import RecordBatch
    from rclpy.serialization import serialize_message
    from backlash_common.record_batch import RecordTap
    out = tmp_path / "batched"
    with ros_context() as ctx:
        ex = events_executor(ctx)
        node = rclpy.create_node("test_batcher", context=ctx)
        pub = node.create_publisher(RecordBatch, T.RECORD_BATCH, T.qos(T.RECORD_BATCH))
        js_pub = node.create_publisher(__import__("sensor_msgs.msg", fromlist=["JointState"]).JointState,
                                       T.JOINT_STATES, T.qos(T.JOINT_STATES))
        clock = iter(range(10 ** 9, 2 * 10 ** 9, 1000))
        tap = RecordTap(pub, "/test_batcher", period=1.0, now=lambda: next(clock))
        js = tap.wrap(js_pub)
        # a batch published before the recorder exists: record_batch is transient-local
        for k in range(3):
            js.publish(serialize_message(T.joint_states(k * 250_000, [k, 0, 0, 0, 0], 0.0, 0.0)))
        tap.flush()
        rec = RecorderNode(context=ctx, parameter_overrides=_params(
            output=out, topics=[T.JOINT_STATES, T.MOTOR_TORQUE_COMMAND], from_batches=True))
        try:
            ex.add_node(node)
            ex.add_node(rec)
            assert rec.batched == {T.JOINT_STATES, T.MOTOR_TORQUE_COMMAND} and not rec._subs
            assert spin_until(ex, lambda: rec.counts[T.JOINT_STATES] == 3, 10.0)
            assert js_pub.get_subscription_count() == 0      # the recorder reads the batches only
            tap.entries += 5                                 # as if a batch of 5 entries was lost
            for k in range(3, 6):
                js.publish(serialize_message(T.joint_states(k * 250_000, [k, 0, 0, 0, 0], 0.0, 0.0)))
            tap.flush()
            assert spin_until(ex, lambda: rec.counts[T.JOINT_STATES] == 6, 10.0)
            assert rec.lost_entries == 5
            # a batch whose entries were written already (delivered again) adds nothing; bytes
            # that are no batch are refused and counted
            from array import array
            from backlash_common.record_batch import encode
            again = [serialize_message(T.joint_states(k * 250_000, [k, 0, 0, 0, 0], 0.0, 0.0)) for k in range(3)]
            pub.publish(encode(0, "/test_batcher", tap.stream, 0, [T.JOINT_STATES], bytes(3), array("q", [1, 2, 3]),
                               array("I", map(len, again)), b"".join(again)))
            pub.publish(b"\x00\x01\x00\x00" + bytes(20))
            assert spin_until(ex, lambda: rec.refused_batches == 1, 10.0)
            spin_for(ex, 0.2)
            assert rec.counts[T.JOINT_STATES] == 6 and rec.lost_entries == 5
            # the node restarted (a new tap: a new stream from entry 0): every entry is written
            tap2 = RecordTap(pub, "/test_batcher", period=1.0, now=lambda: next(clock))
            assert tap2.stream != tap.stream
            js2 = tap2.wrap(js_pub)
            for k in range(2):
                js2.publish(serialize_message(T.joint_states(k * 250_000, [10 + k, 0, 0, 0, 0], 0.0, 0.0)))
            tap2.flush()
            assert spin_until(ex, lambda: rec.counts[T.JOINT_STATES] == 8, 10.0)
            assert rec.lost_entries == 5
        finally:
            counts = rec.close()
            rec.destroy_node()
            node.destroy_node()
            ex.shutdown()
    assert counts == {T.JOINT_STATES: 8, T.MOTOR_TORQUE_COMMAND: 0}
    with BagReader(out) as r:
        got = [(t, m.velocity[0]) for _, t, m in r.messages(topics=[T.JOINT_STATES])]
        assert sorted(got) == sorted([(k * 250_000, float(k)) for k in range(6)] + [(0, 10.0), (250_000, 11.0)])
        assert r.topics[T.JOINT_STATES].qos[0]["depth"] == T.SAMPLE_DEPTH   # the publisher's, from the graph

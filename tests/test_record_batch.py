"""Recording in batches (backlash_common.record_batch): the RecordBatch codec against rclpy's and
rosbags' serializers, the tap's batching and its mirror of the wrapped publishers."""
from __future__ import annotations

from array import array

import pytest
from hypothesis import given, settings, strategies as st
from rclpy.serialization import deserialize_message, serialize_message

from backlash_common import record_batch as RB, topics as T
from backlash_msgs.msg import RecordBatch

from support import canonical, plain, rclpy_cdr

_NAME = st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7e), min_size=1, max_size=30)
_MSG = st.binary(min_size=0, max_size=64)


@st.composite
def batches(draw):
    topics = draw(st.lists(_NAME, min_size=0, max_size=5))
    entries = draw(st.lists(st.tuples(st.integers(0, max(len(topics) - 1, 0)), st.integers(-2 ** 63, 2 ** 63 - 1),
                                      _MSG), max_size=0 if not topics else 20))
    return (draw(st.integers(0, 2 ** 31 - 1)) * 1_000_000_000 + draw(st.integers(0, 999_999_999)),
            draw(_NAME), draw(st.integers(0, 2 ** 64 - 1)), draw(st.integers(0, 2 ** 64 - 1)), topics, entries)


def _message(stamp, source, stream, first, topics, entries) -> RecordBatch:
    m = RecordBatch(source=source, stream=stream, first=first, topics=topics, topic=[e[0] for e in entries],
                    publish_time=[e[1] for e in entries], size=[len(e[2]) for e in entries],
                    data=list(b"".join(e[2] for e in entries)))
    m.header.stamp = T.stamp(stamp)
    return m


def _ours(stamp, source, stream, first, topics, entries) -> bytes:
    return RB.encode(stamp, source, stream, first, topics, bytes(e[0] for e in entries), array("q", [e[1] for e in entries]),
                     array("I", [len(e[2]) for e in entries]), b"".join(e[2] for e in entries))


@settings(max_examples=80, deadline=None)
@given(batches())
def test_encode_is_the_canonical_cdr_of_rclpys_message(b):
    ours = _ours(*b)
    msg = _message(*b)
    assert plain(deserialize_message(ours, RecordBatch)) == plain(msg)
    assert ours == canonical(rclpy_cdr(msg), "backlash_msgs/msg/RecordBatch")


@settings(max_examples=80, deadline=None)
@given(batches())
def test_decode_reads_rclpys_bytes(b):
    stamp, source, stream, first, topics, entries = b
    d = RB.decode(serialize_message(_message(*b)))
    assert (d.stamp, d.source, d.stream, d.first, d.topics) == (stamp, source, stream, first, topics)
    assert list(d.entries()) == [(topics[i], t, m) for i, t, m in entries]


def test_decode_refuses_what_does_not_add_up():
    good = _ours(5, "/plant", 7, 0, ["/joint_states"], [(0, 1, b"abc"), (0, 2, b"de")])
    RB.decode(good)
    bad_index = _ours(5, "/plant", 7, 0, ["/joint_states"], [(1, 1, b"abc")])
    with pytest.raises(T.MessageError, match="topic index 1 with 1 topics"):
        RB.decode(bad_index)
    msg = _message(5, "/plant", 7, 0, ["/joint_states"], [(0, 1, b"abc")])
    msg.size = [4]
    with pytest.raises(T.MessageError, match="sizes add up to 4 bytes, data has 3"):
        RB.decode(serialize_message(msg))
    for cut in range(0, len(good) - 1, 3):
        with pytest.raises(T.MessageError):
            RB.decode(good[:cut])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_decode_of_arbitrary_bytes_is_a_batch_or_a_message_error(raw):
    try:
        b = RB.decode(raw)
    except T.MessageError:
        return
    assert sum(n for _, _, n in ((0, 0, len(m)) for _, _, m in b.entries())) == len(b.data)


class _Pub:
    """A publisher of serialized messages, as rclpy's (topic_name, publish, subscription count)."""

    def __init__(self, name, readers=1):
        self.topic_name, self.readers, self.sent = name, readers, []

    def publish(self, data):
        self.sent.append(data)

    def get_subscription_count(self):
        return self.readers


def test_the_tap_sends_a_batch_once_its_oldest_entry_is_a_period_old_and_mirrors_every_publish():
    clock = iter(range(0, 10 ** 9, 1_000_000))          # 1 ms per call
    out = _Pub("/record_batch")
    tap = RB.RecordTap(out, "/plant", period=0.010, now=lambda: next(clock))
    js, gear = tap.wrap(_Pub("/joint_states")), tap.wrap(_Pub("/gear_state", readers=0))
    sent = []
    for k in range(25):
        data = b"js%d" % k
        js.publish(data)
        sent.append(("/joint_states", data))
        if k % 10 == 0:
            gear.publish(b"g%d" % k)
            sent.append(("/gear_state", b"g%d" % k))
    assert tap.flush()
    got = [RB.decode(raw) for raw in out.sent]
    assert len(got) == tap.batches >= 3
    assert [b.first for b in got] == [0] + [sum(len(b) for b in got[:i]) for i in range(1, len(got))]
    assert [(t, m) for b in got for t, _, m in b.entries()] == sent
    times = [pt for b in got for _, pt, _ in b.entries()]
    assert times == sorted(times)
    for b in got[:-1]:                                   # each batch spans the period, no more
        ts = [pt for _, pt, _ in b.entries()]
        assert ts[-1] - ts[0] == 10_000_000
    # DDS: every message until the first batch, then only where the topic has readers
    assert js.publisher.sent == [m for t, m in sent if t == "/joint_states"]
    assert gear.publisher.sent == [b"g0"]           # no reader seen at the first batch (k = 9)
    assert not tap.flush() and tap.pending() == 0


def test_an_inactive_lifecycle_publisher_records_nothing():
    class _Lifecycle(_Pub):
        is_activated = False
    out = _Pub("/record_batch")
    tap = RB.RecordTap(out, "/mpc", period=1.0)
    cmd = tap.wrap(_Lifecycle("/motor_torque_command"))
    cmd.publish(b"x")
    assert tap.pending() == 0 and cmd.publisher.sent == []
    cmd.publisher.is_activated = True
    cmd.publish(b"y")
    assert tap.pending() == 1 and cmd.publisher.sent == [b"y"]


def test_a_batch_holds_at_most_max_entries():
    """Whatever the rate, a batch is full at MAX_ENTRIES: batches of one size, so the writer's
    history of RECORD_BATCH_DEPTH batches stops growing once full."""
    out = _Pub("/record_batch")
    tap = RB.RecordTap(out, "/plant", period=10.0, now=iter(range(10 ** 6)).__next__)
    js = tap.wrap(_Pub("/joint_states"))
    for k in range(2 * RB.MAX_ENTRIES + 7):
        js.publish(b"%d" % k)
    tap.flush()
    got = [RB.decode(raw) for raw in out.sent]
    assert [len(b) for b in got] == [RB.MAX_ENTRIES, RB.MAX_ENTRIES, 7]
    assert [m for b in got for _, _, m in b.entries()] == [b"%d" % k for k in range(2 * RB.MAX_ENTRIES + 7)]

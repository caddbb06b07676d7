"""Recording in batches: what a node publishes on its per-sample topics, handed to the recorder
as ``backlash_msgs/RecordBatch`` messages at a low rate (node parameter ``record_batch``).

A second reliable reader on a 4 kHz topic costs the writer a delivery and an acknowledgement per
message; on two vCPUs the recorder's readers took more than the real-time loop could spare
(docs/BENCHMARKS.md). With batches the recorder reads a few messages a second and writes the
same bag: every entry is the serialized message the node published, with its topic and its
publication time.

:class:`RecordTap` collects the entries and publishes a batch once its oldest entry is
``period`` old or it holds :data:`MAX_ENTRIES` (checked at every entry; :meth:`RecordTap.flush` at
deactivation and at the end);
:meth:`RecordTap.wrap` gives a publisher whose ``publish(bytes)`` also adds the entry, and that
publishes on DDS only while the topic has readers (checked at every batch): a topic that only the
recorder records costs no middleware publish at all. :func:`encode` / :func:`decode` are the CDR
of RecordBatch (tests/test_record_batch.py checks both against rclpy's serializer).
"""
from __future__ import annotations

import struct
import time
from array import array

from . import topics as T

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_STAMP = struct.Struct("<iI")
_LE = b"\x00\x01\x00\x00"
#: topics in one batch at most (topic indices are uint8)
MAX_TOPICS = 255
#: entries in one batch at most: batches of one size, whatever the rate, so that the writer's
#: history (topics.RECORD_BATCH_DEPTH batches, 20,000 entries) stops growing once it is full
MAX_ENTRIES = 100


def _pad(buf: bytearray, n: int) -> None:
    """Zero padding to a multiple of ``n`` (CDR alignment counts from after the encapsulation)."""
    buf.extend(b"\x00" * (-(len(buf) - 4) % n))


def _string(buf: bytearray, s: bytes) -> None:
    _pad(buf, 4)
    buf += _U32.pack(len(s) + 1)
    buf += s
    buf += b"\x00"


def encode(stamp_ns: int, source: str, stream: int, first: int, topics, topic: bytes, publish_time, size,
           data: bytes) -> bytes:
    """CDR (little-endian) of a RecordBatch; ``topic``: the entries' topic indices (bytes),
    ``publish_time``: array('q'), ``size``: array('I'), ``data``: the messages end to end."""
    buf = bytearray(_LE)
    buf += _STAMP.pack(*divmod(int(stamp_ns), 1_000_000_000))
    _string(buf, b"")
    _string(buf, source.encode())
    _pad(buf, 8)
    buf += _U64.pack(stream)
    buf += _U64.pack(first)
    _pad(buf, 4)
    buf += _U32.pack(len(topics))
    for name in topics:
        _string(buf, name.encode())
    for seq, width in ((topic, 1), (publish_time, 8), (size, 4), (data, 1)):
        _pad(buf, 4)
        n = len(seq)
        buf += _U32.pack(n)
        if n:
            _pad(buf, width)
            buf += seq if width == 1 else seq.tobytes()
    return bytes(buf)


class Batch:
    """A decoded RecordBatch: ``entries()`` yields (topic name, publish time, message bytes)."""

    __slots__ = ("stamp", "source", "stream", "first", "topics", "topic", "publish_time", "size", "data")

    def __len__(self) -> int:
        return len(self.topic)

    def entries(self):
        topics, data, o = self.topics, self.data, 0
        for i, t, n in zip(self.topic, self.publish_time, self.size):
            yield topics[i], t, bytes(data[o:o + n])
            o += n


def decode(raw: bytes, what: str = "record_batch") -> Batch:
    """The :class:`Batch` in serialized RecordBatch bytes; MessageError (MALFORMED) if the bytes are not
    a well-formed little-endian RecordBatch whose sizes add up and whose indices name its topics."""
    mv = memoryview(raw)
    b = Batch()
    try:
        if raw[:2] != b"\x00\x01":
            raise T.MessageError(f"{what}: not little-endian CDR")
        sec, nsec = _STAMP.unpack_from(mv, 4)
        b.stamp = sec * 1_000_000_000 + nsec
        s = 12

        def string():
            nonlocal s
            s += -(s - 4) % 4
            n = _U32.unpack_from(mv, s)[0]
            if n == 0 or s + 4 + n > len(mv):
                raise T.MessageError(f"{what}: bad string length {n}")
            out = bytes(mv[s + 4:s + 3 + n]).decode("utf-8", "replace")
            s += 4 + n
            return out

        def count():
            nonlocal s
            s += -(s - 4) % 4
            n = _U32.unpack_from(mv, s)[0]
            s += 4
            return n

        string()                              # frame_id
        b.source = string()
        s += -(s - 4) % 8
        b.stream, b.first = struct.unpack_from("<QQ", mv, s)
        s += 16
        n_topics = count()
        if n_topics > MAX_TOPICS or n_topics * 5 > len(mv):
            raise T.MessageError(f"{what}: {n_topics} topics in {len(mv)} bytes")
        b.topics = [string() for _ in range(n_topics)]
        seqs = []
        for code, width in (("B", 1), ("q", 8), ("I", 4), ("B", 1)):
            n = count()
            if n and width > 1:
                s += -(s - 4) % width
            if s + n * width > len(mv):
                raise T.MessageError(f"{what}: a sequence of {n} x {width} bytes past the end ({len(mv)} bytes)")
            if width == 1:
                seqs.append(mv[s:s + n])
            else:
                a = array(code)
                a.frombytes(mv[s:s + n * width])
                seqs.append(a)
            s += n * width
        b.topic, b.publish_time, b.size, b.data = seqs
    except struct.error as exc:
        raise T.MessageError(f"{what}: malformed CDR ({len(raw)} bytes): {exc}") from None
    if not len(b.topic) == len(b.publish_time) == len(b.size):
        raise T.MessageError(f"{what}: {len(b.topic)} topic indices, {len(b.publish_time)} publish times and "
                             f"{len(b.size)} sizes: must be as many")
    if sum(b.size) != len(b.data):
        raise T.MessageError(f"{what}: sizes add up to {sum(b.size)} bytes, data has {len(b.data)}")
    if len(b.topic) and max(b.topic) >= len(b.topics):
        raise T.MessageError(f"{what}: topic index {max(b.topic)} with {len(b.topics)} topics")
    return b


class RecordTap:
    """The entries of one node's batches and their publisher (see the module doc).

    ``publisher``: a publisher of backlash_msgs/RecordBatch (the node's, lifecycle or not);
    ``source``: the node's fully qualified name; ``period``: [s] age of the oldest entry that
    sends the batch; ``now``: ns of wall time (entries' publication times, the stream id);
    ``clock``: ns of the batch's stamp (default ``now``); ``readers``: the matched readers
    :meth:`matched` asks for (parameter ``wait_for_recorder``)."""

    def __init__(self, publisher, source: str, period: float, clock=None, now=time.time_ns, readers: int = 0):
        self.publisher = publisher
        self.source = source
        self.readers = int(readers)
        self.period_ns = int(round(period * 1e9))
        self.topics = []
        self.batches = 0                # batches published
        self.entries = 0                # entries published (the next batch's ``first``)
        self.stream = now()             # this tap's stream (a new tap, a new stream at entry 0)
        #: True: the wrapped publishers record only, nothing goes out on DDS (a plant catching up
        #: publishes only its newest sample, the bag still gets every one)
        self.muted = False
        self._clock = clock or now
        self._now = now
        self._wrapped = []
        self._reset()

    def _reset(self) -> None:
        self._topic = bytearray()
        self._time = array("q")
        self._size = array("I")
        self._data = []
        self._t0 = 0

    def matched(self) -> bool:
        """Has the batches' publisher ``readers`` matched readers? Batches are transient-local, but
        a reader the graph shows may not have matched this writer yet, and a history that never
        matched leaves with the process: a node starts only once this holds."""
        return self.publisher.get_subscription_count() >= self.readers

    def wrap(self, publisher) -> "TappedPublisher":
        """``publisher`` (of serialized messages) with its publishes added to the batches."""
        name = publisher.topic_name
        if name not in self.topics:
            if len(self.topics) >= MAX_TOPICS:
                raise ValueError(f"record_batch: more than {MAX_TOPICS} topics")
            self.topics.append(name)
        tp = TappedPublisher(publisher, self, self.topics.index(name))
        self._wrapped.append(tp)
        return tp

    def add(self, i: int, data: bytes) -> None:
        """Entry ``data`` on topic ``i``, published now; sends the batch once it is ``period`` old or
        full (:data:`MAX_ENTRIES`)."""
        now = self._now()
        if not self._size:
            self._t0 = now
        self._topic.append(i)
        self._time.append(now)
        self._size.append(len(data))
        self._data.append(data)
        if now - self._t0 >= self.period_ns or len(self._data) >= MAX_ENTRIES:
            self.flush()

    def poll(self) -> bool:
        """Send the batch if its oldest entry is ``period`` old (a node that stopped publishing
        calls it from a timer); True if a batch went out."""
        if self._size and self._now() - self._t0 >= self.period_ns:
            return self.flush()
        return False

    def pending(self) -> int:
        return len(self._size)

    def flush(self) -> bool:
        """Publish the entries collected (if any) as one batch; refresh which wrapped topics have
        readers. True if a batch went out."""
        n = len(self._size)
        for tp in self._wrapped:
            tp.refresh()
        if not n:
            return False
        raw = encode(self._clock(), self.source, self.stream, self.entries, self.topics, bytes(self._topic),
                     self._time, self._size, b"".join(self._data))
        self._reset()
        self.publisher.publish(raw)
        self.batches += 1
        self.entries += n
        return True


class TappedPublisher:
    """A publisher whose every ``publish(bytes)`` is also an entry of the tap's next batch; on DDS
    the message goes out only while the topic has matched readers (counted at every batch, so a
    reader that joins gets the messages from the next batch on; before the first batch every
    message goes out, as readers are still joining at the start). Other attributes are the
    publisher's. A lifecycle publisher that is not active publishes and records nothing."""

    __slots__ = ("_pub", "_tap", "_i", "_live", "_lifecycle")

    def __init__(self, publisher, tap: RecordTap, i: int):
        self._pub = publisher
        self._tap = tap
        self._i = i
        self._lifecycle = hasattr(publisher, "is_activated")
        self._live = True               # until the first batch: readers are still joining

    def refresh(self) -> None:
        try:
            self._live = self._pub.get_subscription_count() > 0
        except Exception:   # noqa: BLE001 - a destroyed publisher: nothing more to send
            self._live = False

    def publish(self, data) -> None:
        pub = self._pub
        if self._lifecycle and not pub.is_activated:
            return
        if not isinstance(data, (bytes, bytearray)):
            from rclpy.serialization import serialize_message
            data = serialize_message(data)
        if self._live and not self._tap.muted:
            pub.publish(data)
        self._tap.add(self._i, data)

    @property
    def publisher(self):
        return self._pub

    def __getattr__(self, name):
        return getattr(self._pub, name)

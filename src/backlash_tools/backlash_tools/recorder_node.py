"""Recorder node: the stack's topics (or any) into a rosbag2-compatible MCAP bag (``bag/``).

Run::

    recorder_node [-o BAG] [--namespace NS] [TOPIC ...]
                  [--ros-args -p output:=BAG -p topics:="['joint_states']" -p namespace:=/drive2
                              -p use_sim_time:=true -p log_time:=stamp -r __ns:=/drive2]

Parameters
    ``output`` (string)      bag folder to create; it must not exist or be empty (checked before
                             anything is subscribed). Default ``rosbag2_YYYY_MM_DD-HH_MM_SS``.
    ``topics`` (string[])    topics to record; default all of the stack's (backlash_common.topics).
                             Relative names are resolved in ``namespace``; absolute ones are kept.
                             Topics of other types are subscribed once a publisher shows their type.
    ``namespace`` (string)   namespace for relative names; empty (default): the node's own, so
                             ``-r __ns:=/drive2`` records /drive2's stack (and /clock, /diagnostics).
                             The bag holds the resolved (absolute) names.
    ``log_time`` (string)    ``stamp`` (default) or ``receive``, see below.
    ``use_sim_time`` (bool)  follow /clock for receive times.
    ``from_batches`` (bool)  take the per-sample topics (topics.BATCHED) from the nodes' batches on
                             ``record_batch`` (their parameter ``record_batch``) instead of
                             subscribing them; default false. See below.

Log time. With ``log_time:=stamp`` the MCAP log time of a message whose first field is a
``std_msgs/Header`` or a ``builtin_interfaces/Time`` (every topic of the stack, /clock included)
is that stamp: the sample time. It is deterministic, identical to what ``backlash sim`` writes for
the same run, and independent of delivery delays and of the order in which messages arrive. Other
messages, and all messages with ``log_time:=receive``, get the node clock at reception, which is the
simulated time in ``use_sim_time`` runs. The MCAP publish time is the wall-clock time of reception.

QoS. Reliable, keep-last topics.SAMPLE_DEPTH (20000: 5 s at 4 kHz), transient-local for /speed_reference and
/load_torque (topics.qos), so latched profiles published before the recorder started are recorded.
If a publisher turns out to offer an incompatible QoS (best effort, or volatile on a latched topic)
the subscription is recreated to match all publishers, as rosbag2 does. The offered QoS profiles
stored per topic are the publishers' (read from the graph at the first message).

Batches. With ``from_batches:=true`` the recorder has no reader on the per-sample topics: plant and
controller hand it what they published there in backlash_msgs/RecordBatch messages at a low rate
(backlash_common.record_batch), and it writes every entry as the message it is, on its own topic,
with its log time as above and the node's publication time. A gap in a node's stream of entries
(a lost batch) is counted (``lost_entries``) and said; a batch delivered again adds nothing; a
node restarted (or configured again) starts a new stream. The bag is the one the direct readers would
have written; on a small machine they cost the real-time loop more than it can spare.

Subscriptions are raw (serialized): messages are written as received, never deserialized. The node
spins on an EventsExecutor with a timeout in a loop (its spin without a timeout is broken in the
rclpy wheels). SIGINT and SIGTERM stop the loop (rclpy's own SIGINT handler is not installed), the
messages still arriving are written until none came for DRAIN_QUIET (at most DRAIN_MAX), and a
complete bag is closed; the counts per topic are printed at the end. After SIGKILL the bag is truncated: see
backlash_tools.bag on recovering it (everything older than about a second before the kill is
readable).
Exit codes: 0 ok, 1 recording failed (e.g. disk full), 2 bad arguments / output not writable.
"""
from __future__ import annotations

import argparse
import os
import signal
import struct
import sys
import threading
import time
from datetime import datetime
from typing import Dict, List, Optional

import rclpy
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from backlash_common import topics as T
from backlash_common.parameters import NodeConfigError, P, declare_parameters
from backlash_tools.bag import BagError, BagWriter, normalize_type, qos_to_dict, stamp_offset

#: the stack's topics, recorded by default: relative names (resolved in ``namespace``) and the
#: global /diagnostics and /clock
DEFAULT_TOPICS = T.REL.recorded()
GRAPH_POLL_PERIOD = 0.5  # s of wall time between graph checks (new types, QoS compatibility)
DRAIN_QUIET = 0.1        # s without a new message that ends the drain after a stop signal
DRAIN_MAX = 2.0          # s of draining at most: Ctrl-C beside live publishers stops within it

PARAMS = (
    P("output", "", "bag folder to create; it must not exist or be empty (checked before anything is "
      "subscribed); empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the working directory"),
    P("topics", tuple(DEFAULT_TOPICS), "topics to record: relative names are resolved in namespace, absolute "
      "ones kept; default: the stack's; topics of other types are subscribed once a publisher shows "
      "their type", kind="string[]"),
    P("log_time", "stamp", "MCAP log time: stamp = the message's header stamp, the sample time "
      "(deterministic, what backlash sim writes); receive = the node clock at reception",
      choices=("stamp", "receive")),
    P("namespace", "", "namespace the relative names in topics are resolved in (the stack's topics "
      "of that namespace by default); empty: the node's own (--ros-args -r __ns:=/drive2)"),
    P("from_batches", False, "take the per-sample topics (joint_states, gear_state, gear_events, "
      "motor_torque_command, controller_state, the sensor topics, /clock) from the nodes' batches on "
      "record_batch (node parameter record_batch) instead of subscribing them"),
)


def stamp_log_time(data: bytes, offset) -> int:
    """The stamp (ns) at byte ``offset`` of serialized ``data`` (``stamp_offset`` of its type; None:
    the type has none), or -1."""
    if offset is None or len(data) < 12:
        return -1
    sec, nsec = struct.unpack_from("<iI" if data[1] else ">iI", data, offset)
    return sec * 1_000_000_000 + nsec


def default_output() -> str:
    return datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


def _default_qos(topic: str) -> QoSProfile:
    if T.type_of(topic) is not None:
        return T.qos(topic)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Records ``topics`` into the bag ``output`` (parameters, see the module doc).

    In-process use: ``RecorderNode(context=ctx, parameter_overrides=[...])``, add it to an
    executor, spin, call :meth:`poll` from time to time (graph checks, periodic flush) and
    :meth:`close` at the end (returns the counts per topic). ``writer`` may be given instead of
    the ``output`` parameter.
    """

    def __init__(self, node_name: str = "backlash_recorder", *, writer: Optional[BagWriter] = None,
                 **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            p = declare_parameters(self, PARAMS)
        except NodeConfigError as exc:
            raise BagError(str(exc)) from None
        self._use_stamp = p["log_time"] == "stamp"
        wanted = list(p["topics"] or [])
        if not wanted:
            raise BagError("parameter topics is empty: nothing to record")
        try:
            self.namespace = T.validate_namespace(p["namespace"] or self.get_namespace())
        except T.NamespaceError as exc:
            raise BagError(f"parameter namespace: {exc}") from None
        try:
            resolved = [T.resolve(str(t), self.namespace) for t in wanted]
        except ValueError as exc:
            raise BagError(f"parameter topics: {exc}") from None
        self.topics: List[str] = list(dict.fromkeys(resolved))
        if writer is None:
            output = p["output"] or default_output()
            writer = BagWriter(output)  # refuses an unwritable / non-empty folder: before anything
        self.writer = writer
        self.error: Optional[str] = None
        self.stop_requested = False
        self.counts: Dict[str, int] = {t: 0 for t in self.topics}
        self._types: Dict[str, str] = {}
        self._subs: Dict[str, object] = {}
        self._sub_qos: Dict[str, QoSProfile] = {}
        self._registered: set = set()
        self._last_poll = 0.0
        #: record_batch: the topics taken from the batches, and per batch source the next entry
        self.batched = {t for t in self.topics if p["from_batches"] and T.batched(t)}
        self.lost_entries = 0           # entries of a source's stream that never came (a lost batch)
        self.skipped_entries = 0        # entries of topics this recorder does not record
        self.refused_batches = 0        # record_batch messages that do not decode
        self._next_entry: Dict[tuple, int] = {}     # (source, stream) -> its next entry
        self._batch_sub = None
        self._stamp_offsets: Dict[str, Optional[int]] = {}
        if self.batched:
            name = T.resolve(T.REL.RECORD_BATCH, self.namespace)
            from backlash_msgs.msg import RecordBatch
            self._batch_sub = self.create_subscription(RecordBatch, name, self._on_batch, T.qos(name), raw=True)
            for topic in self.batched:
                self._types[topic] = T.type_of(topic)
        for topic in self.topics:
            if T.type_of(topic) is not None and topic not in self.batched:
                self._subscribe(topic, T.type_of(topic), _default_qos(topic))
        self.poll(force=True)
        self.get_logger().info(f"recording {len(self.topics)} topics into {self.writer.path}")

    # ------------------------------------------------------------ subscribing
    def _subscribe(self, topic: str, type_name: str, qos: QoSProfile) -> None:
        from backlash_tools.bag import message_class
        type_name = normalize_type(type_name)
        cls = message_class(type_name)
        old = self._subs.pop(topic, None)
        if old is not None:
            self.destroy_subscription(old)
        self._types[topic] = type_name
        self._sub_qos[topic] = qos
        self._subs[topic] = self.create_subscription(
            cls, topic, self._callback(topic, stamp_offset(type_name)), qos, raw=True)

    def _callback(self, topic: str, offset: Optional[int]):
        write = self.writer.write
        counts = self.counts
        registered = self._registered
        now_wall = time.time_ns
        clock = self.get_clock()
        use_stamp = self._use_stamp and offset is not None

        def on_message(data: bytes) -> None:
            if self.error is not None:
                return
            log_time = stamp_log_time(data, offset) if use_stamp else -1
            if log_time < 0:
                log_time = clock.now().nanoseconds
            try:
                if topic not in registered:
                    self._register(topic)
                write(topic, data, log_time, now_wall())
            except BagError as exc:
                self.error = str(exc)
                self.stop_requested = True
                self.get_logger().error(self.error)
                return
            counts[topic] += 1

        return on_message

    def _on_batch(self, raw: bytes) -> None:
        """A RecordBatch: each entry of a recorded topic written as it was published."""
        from backlash_common.record_batch import decode
        if self.error is not None:
            return
        try:
            batch = decode(raw)
        except T.MessageError as exc:
            self.refused_batches += 1
            self.get_logger().error(f"record_batch: refused: {exc}")
            return
        key = (batch.source, batch.stream)
        expected = self._next_entry.get(key)
        if expected is None:            # a node's first batch, or a restarted node's
            expected = 0
            if any(src == batch.source for src, _ in self._next_entry):
                self.get_logger().info(f"record_batch: {batch.source} started a new stream of entries")
        seen = 0                        # entries of this batch already written (delivered again)
        if batch.first > expected:
            self.lost_entries += batch.first - expected
            self.get_logger().error(f"record_batch: {batch.source}: entries {expected} to {batch.first - 1} lost")
        elif batch.first < expected:
            seen = min(expected - batch.first, len(batch))
        self._next_entry[key] = max(expected, batch.first + len(batch))
        use_stamp = self._use_stamp
        offsets = self._stamp_offsets
        try:
            for i, (topic, t_pub, data) in enumerate(batch.entries()):
                if i < seen:
                    continue
                if topic not in self.batched:
                    self.skipped_entries += 1
                    continue
                if topic not in offsets:
                    offsets[topic] = stamp_offset(self._types[topic])
                log_time = stamp_log_time(data, offsets[topic]) if use_stamp else -1
                if log_time < 0:
                    log_time = t_pub
                if topic not in self._registered:
                    self._register(topic)
                self.writer.write(topic, data, log_time, t_pub)
                self.counts[topic] += 1
        except BagError as exc:
            self.error = str(exc)
            self.stop_requested = True
            self.get_logger().error(self.error)

    def _register(self, topic: str) -> None:
        """Add the bag channel, with the publishers' offered QoS profiles, at the first message."""
        profiles = []
        fallback = qos_to_dict(_default_qos(topic))
        try:
            infos = self.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - graph queries may fail during shutdown
            infos = []
        for info in infos:
            d = qos_to_dict(info.qos_profile)
            if d["history"] in ("unknown", "system_default") or d["depth"] == 0:
                d["history"], d["depth"] = fallback["history"], fallback["depth"]
            profiles.append(d)
        self.writer.add_topic(topic, self._types[topic], profiles or [fallback])
        self._registered.add(topic)

    # ----------------------------------------------------------------- graph
    def poll(self, force: bool = False) -> None:
        """Flush the bag if due; every 0.5 s (wall) subscribe newly typed topics and adapt QoS
        to incompatible publishers. Call it from the spin loop."""
        if self.error is None:
            try:
                self.writer.maybe_flush()
            except BagError as exc:
                self.error = str(exc)
                self.stop_requested = True
                self.get_logger().error(self.error)
                return
        now = time.monotonic()
        if not force and now - self._last_poll < GRAPH_POLL_PERIOD:
            return
        self._last_poll = now
        pending = [t for t in self.topics if t not in self._subs and t not in self.batched]
        if pending:
            types = dict(self.get_topic_names_and_types())
            for topic in pending:
                if topic in types and types[topic]:
                    if len(types[topic]) > 1:
                        self.get_logger().warning(
                            f"{topic} has several types {types[topic]}: recording {types[topic][0]}")
                    self._subscribe(topic, types[topic][0], _default_qos(topic))
        for topic, qos in list(self._sub_qos.items()):
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for i in infos)
            want_rel = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
            want_dur = qos.durability if latched else DurabilityPolicy.VOLATILE
            if want_rel != qos.reliability or want_dur != qos.durability:
                new = QoSProfile(history=qos.history, depth=qos.depth, reliability=want_rel,
                                 durability=want_dur)
                self.get_logger().warning(
                    f"{topic}: publishers offer {want_rel.name.lower()}/{want_dur.name.lower()}; "
                    f"resubscribing to match them")
                self._subscribe(topic, self._types[topic], new)

    # ----------------------------------------------------------------- close
    def close(self) -> Dict[str, int]:
        """Close the bag (complete MCAP and metadata.yaml); returns messages per topic."""
        for sub in list(self._subs.values()) + ([self._batch_sub] if self._batch_sub is not None else []):
            try:
                self.destroy_subscription(sub)
            except Exception:  # noqa: BLE001 - context may already be shut down
                pass
        self._subs.clear()
        self._batch_sub = None
        self.writer.close()
        return dict(self.counts)

    def report(self) -> str:
        width = max(len(t) for t in self.counts)
        lines = [f"recorded {sum(self.counts.values())} messages into {self.writer.path}:"]
        for topic, n in self.counts.items():
            lines.append(f"  {topic:<{width}}  {n:>9}")
        if self.batched:
            lines.append(f"  from batches: {', '.join(sorted(self.batched))}; lost entries {self.lost_entries}, "
                         f"refused batches {self.refused_batches}")
        return "\n".join(lines)


def _parse_args(argv: List[str]):
    p = argparse.ArgumentParser(
        prog="recorder_node", description="Record topics into a rosbag2-compatible MCAP bag. "
        "ROS parameters (after --ros-args): output, topics, log_time, namespace, from_batches, use_sim_time.")
    p.add_argument("-o", "--output", help="bag folder to create (overrides the output parameter)")
    p.add_argument("--namespace", metavar="NS", help="resolve relative topic names in NS (overrides the "
                   "namespace parameter; default: the node's namespace)")
    p.add_argument("topics", nargs="*", help="topics to record (overrides the topics parameter; relative "
                   "names are resolved in the namespace; default: the stack's topics)")
    return p.parse_args(argv)


def drain(executor, node: RecorderNode, quiet: float = DRAIN_QUIET, limit: float = DRAIN_MAX) -> None:
    """After a stop signal: spin ``executor`` until a slice of ``quiet`` s brings ``node`` no new
    message (at most ``limit`` s). A recorder that the real-time loop starved may be behind by more
    than the run's grace period; what still reaches it is written."""
    never = rclpy.Future()
    t_end = time.monotonic() + limit
    while True:
        before = sum(node.counts.values())
        executor.spin_until_future_complete(never, timeout_sec=quiet)
        if sum(node.counts.values()) == before or time.monotonic() > t_end:
            return


def main(args=None) -> int:
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    opts = _parse_args(remove_ros_args(argv)[1:])
    overrides = []
    if opts.output:
        overrides.append(Parameter("output", Parameter.Type.STRING, opts.output))
    if opts.topics:
        overrides.append(Parameter("topics", Parameter.Type.STRING_ARRAY, list(opts.topics)))
    if opts.namespace is not None:
        try:
            ns = T.validate_namespace(opts.namespace)
        except T.NamespaceError as exc:
            print(f"recorder_node: error: --namespace: {exc}", file=sys.stderr)
            return 2
        overrides.append(Parameter("namespace", Parameter.Type.STRING, ns))

    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    context = rclpy.Context()
    rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    rc = 0
    try:
        try:
            node = RecorderNode(context=context, parameter_overrides=overrides)
        except (BagError, ParameterException, NameValidationException) as exc:
            print(f"recorder_node: error: {exc}", file=sys.stderr)
            return 2
        print(f"recording {', '.join(node.topics)} into {node.writer.path}", flush=True)
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        never = rclpy.Future()
        while stop["signal"] is None and not node.stop_requested and context.ok():
            executor.spin_until_future_complete(never, timeout_sec=0.1)
            node.poll()
        if node.error is None and context.ok():
            drain(executor, node)
        if node.error is not None:
            rc = 1
    finally:
        if node is not None:
            try:
                node.close()
            except BagError as exc:
                print(f"recorder_node: error: {exc}", file=sys.stderr)
                rc = 1
            print(node.report(), flush=True)
            if node.error is not None:
                print(f"recorder_node: error: {node.error}", file=sys.stderr)
        # the bag is complete: the middleware's teardown may not hold the process (seen once in
        # ~50 runs: still there 20 s after its report, killed, and the run taken for failed)
        if not _bounded(lambda: _teardown(node, executor, context), TEARDOWN_MAX):
            print(f"recorder_node: warning: the middleware's teardown did not end within {TEARDOWN_MAX:g} s; "
                  "exiting without it (the bag is complete)", file=sys.stderr, flush=True)
            sys.stdout.flush()
            os._exit(rc if sys.exc_info()[0] is None else 1)     # (an exception on its way: a failure)
        for s, h in old.items():
            signal.signal(s, h)
    return rc


#: s the middleware's teardown (node, executor, context) may take once the bag is closed
TEARDOWN_MAX = 5.0


def _teardown(node, executor, context) -> None:
    if node is not None:
        node.destroy_node()
    if executor is not None:
        executor.shutdown()
    if context.ok():
        rclpy.shutdown(context=context)


def _bounded(fn, seconds: float) -> bool:
    """Run ``fn`` in a daemon thread; False if it has not returned within ``seconds`` (its
    exceptions are raised here)."""
    err = []

    def target():
        try:
            fn()
        except BaseException as exc:   # noqa: BLE001 - re-raised in the caller
            err.append(exc)
    t = threading.Thread(target=target, name="teardown", daemon=True)
    t.start()
    t.join(seconds)
    if t.is_alive():
        return False
    if err:
        raise err[0]
    return True


if __name__ == "__main__":
    sys.exit(main())

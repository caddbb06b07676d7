"""Subscriptions a node's own loop takes from, without an executor (node layer; imports rclpy).

An executor wake-up and dispatch costs a receiving node about 50 us per message on these
machines (docs/BENCHMARKS.md); taking a pending message from the subscription directly costs
1 us when there is none and 4-5 us for raw bytes. :class:`BareSubscription` is a subscription the
node's executor does not know about (created below rclpy's ``Node.create_subscription``, so no
executor ever takes from it): the loop calls :meth:`BareSubscription.take` (or waits for it with
:class:`Waiter`). :class:`BareInput` is :class:`backlash_common.input_subscription.InputSubscription` (a
transient-local and a volatile subscription, each message passed on once) taken the same way.
"""
from __future__ import annotations

from . import topics as T
from .input_subscription import InputSubscription


def _rclpy():
    from rclpy.impl.implementation_singleton import rclpy_implementation
    return rclpy_implementation


class BareSubscription:
    """A raw subscription of ``node`` on ``topic`` (relative names resolve in the node's
    namespace, remaps apply) that only :meth:`take` reads. ``destroy()`` it with the node."""

    __slots__ = ("handle", "msg_type", "topic")

    def __init__(self, node, msg_type, topic: str, qos):
        _r = _rclpy()
        msg_type.__class__.__import_type_support__()
        with node.handle:
            self.handle = _r.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.msg_type = msg_type
        self.topic = topic

    def take(self):
        """(CDR bytes, info dict with source_timestamp / received_timestamp [ns, system clock]) of
        the oldest pending message, or None."""
        return self.handle.take_message(self.msg_type, True)

    def get_publisher_count(self) -> int:
        return self.handle.get_publisher_count()

    def destroy(self) -> None:
        try:
            self.handle.destroy_when_not_in_use()
        except Exception:   # noqa: BLE001 - already gone with the node
            pass


class BareInput(InputSubscription):
    """An input topic (latched and volatile publishers, see InputSubscription) taken by
    :meth:`drain` from the node's loop instead of by an executor."""

    def __init__(self, node, msg_type, name: str, callback, window: int = 256, on_error=None):
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from rclpy.serialization import deserialize_message
        self._type = msg_type
        self._callback = callback
        self._name = name
        self.malformed = 0
        self._on_error = on_error
        self._deserialize = deserialize_message
        self._window = window
        from collections import OrderedDict
        self._pending = (OrderedDict(), OrderedDict())
        self.duplicates = 0
        latched = T.qos(name)
        volatile = QoSProfile(history=latched.history, depth=latched.depth,
                              reliability=latched.reliability, durability=DurabilityPolicy.VOLATILE)
        self.subscriptions = tuple(BareSubscription(node, msg_type, name, q) for q in (latched, volatile))

    def drain(self) -> int:
        """Pass every pending message on (each once); returns how many were taken."""
        n = 0
        for i, sub in enumerate(self.subscriptions):
            while True:
                r = sub.take()
                if r is None:
                    break
                n += 1
                self._on(i, r[0])
        return n

    def destroy(self) -> None:
        for s in self.subscriptions:
            s.destroy()


class Waiter:
    """Wait (bounded) until one of some bare subscriptions has a message: an rcl wait set."""

    def __init__(self, context, subscriptions):
        _r = _rclpy()
        self._handles = [s.handle for s in subscriptions]
        self._ws = _r.WaitSet(len(self._handles), 0, 0, 0, 0, 0, context.handle)

    def wait(self, timeout_ns: int) -> bool:
        """True if a subscription is ready (a message may be taken), False on timeout."""
        ws = self._ws
        ws.clear_entities()
        for h in self._handles:
            ws.add_subscription(h)
        ws.wait(int(timeout_ns))
        return bool(ws.get_ready_entities("subscription"))

"""An input topic that accepts transient-local *and* volatile publishers: the profile inputs of
plant and controllers (docs/INTERFACES.md, "Topics")."""
from __future__ import annotations

from collections import OrderedDict

from .topics import MessageError, qos


class InputSubscription:
    """An input topic that accepts transient-local *and* volatile publishers.

    The profile inputs (``speed_reference``, ``load_torque``, ``profile_horizon``) are published
    transient-local by the profile node, so that a late joiner gets the latched values. A
    transient-local subscription does not match a volatile publisher (``ros2 topic pub`` and any
    default-QoS publisher: its messages would never arrive), and a volatile one gets no history.
    So each input has two raw subscriptions on the same topic: transient-local (matches only
    transient-local publishers, with their history) and volatile (matches every reliable
    publisher, live messages only). A message of a transient-local publisher arrives on both:
    the second delivery of the same serialized sample is dropped, so ``callback`` and the
    counters behind it see each message once. (Dropping it is also harmless in itself: the
    receivers keep profile values keyed by stamp.)
    """

    __slots__ = ("subscriptions", "duplicates", "malformed", "_type", "_callback", "_pending", "_window",
                 "_deserialize", "_on_error", "_name")

    def __init__(self, node, msg_type, name: str, callback, window: int = 256, on_error=None):
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from rclpy.serialization import deserialize_message
        self._type = msg_type
        self._callback = callback
        self._deserialize = deserialize_message
        self._window = window
        self._name = name
        self.malformed = 0
        self._on_error = on_error       # on_error(MessageError) for bytes that do not deserialize
        # per subscription: serialized messages delivered by it and not (yet) by the other
        self._pending = (OrderedDict(), OrderedDict())
        self.duplicates = 0
        latched = qos(name)
        volatile = QoSProfile(history=latched.history, depth=latched.depth,
                              reliability=latched.reliability, durability=DurabilityPolicy.VOLATILE)
        self.subscriptions = tuple(
            node.create_subscription(msg_type, name, self._receiver(i), q, raw=True)
            for i, q in enumerate((latched, volatile)))

    def _receiver(self, i: int):
        def on_raw(raw: bytes) -> None:
            self._on(i, raw)
        return on_raw

    def _on(self, i: int, raw: bytes) -> None:
        other = self._pending[1 - i]
        n = other.get(raw)
        if n:
            if n == 1:
                del other[raw]
            else:
                other[raw] = n - 1
            self.duplicates += 1
            return
        mine = self._pending[i]
        mine[raw] = mine.get(raw, 0) + 1
        mine.move_to_end(raw)
        if len(mine) > self._window:
            mine.popitem(last=False)      # delivered once only (history, or a volatile publisher)
        try:
            msg = self._deserialize(raw, self._type)
        except Exception as exc:   # noqa: BLE001 - bytes that are no message must not stop the node
            self.malformed += 1
            if self._on_error is not None:
                self._on_error(MessageError(f"{self._name}: cannot deserialize {len(raw)} bytes: {exc}"))
            return
        self._callback(msg)

    def get_publisher_count(self) -> int:
        """Publishers matched by either subscription (a transient-local one matches both)."""
        return max(s.get_publisher_count() for s in self.subscriptions)

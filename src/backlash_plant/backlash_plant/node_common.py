"""What every node of the stack has in common (plant, controllers, profile).

- :class:`P` / :func:`declare_parameters`: parameters declared with a type, a range and a
  description (``--ros-args -p`` and ``--params-file`` both work); a bad value is refused at
  start with :class:`NodeConfigError` naming the parameter and its allowed values.
- :class:`Schedule`: a profile (``/speed_reference``, ``/load_torque``) received on change,
  keyed by stamp: the value at t is the latest one with stamp <= t.
- :class:`ProfileSync` and ``/profile_horizon``: how a receiver knows, on simulated time, that
  it has every profile message it needs for sample t (see :data:`PROFILE_HORIZON`).
- :class:`TickStats`, :class:`Samples`: late/missed wall-timer periods, latency percentiles.
- :func:`run_node`: the process entry point (EventsExecutor, spin_once loop, SIGINT/SIGTERM,
  clean exit, exit status 2 with one clear line for a bad parameter).

Only this module and the ``*_node.py`` files import rclpy.
"""
from __future__ import annotations

import bisect
import math
import signal
import struct
import sys
import time
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

from . import topics as T
from .validation import ConfigError

CLOCK_MODES = ("sim", "wall")

#: Topic of this module's design (not in docs/INTERFACES.md's table; added by the node layer).
#: sensor_msgs/JointState, transient-local, published by the profile node after each burst of
#: profile messages: header.stamp = H, name = ["speed_reference", "load_torque"], position =
#: [S_ref, S_tl] (integer nanoseconds as floats, -1 if none). It states: "every message on
#: /speed_reference and /load_torque with stamp <= H has been published; the last of them has
#: stamp S_ref (S_tl)". Messages of one reliable writer arrive in order, so a receiver that has
#: a message stamped >= S_ref on /speed_reference (and likewise for /load_torque) and a horizon
#: H >= t knows the profile values at t for certain. H = FOREVER_NS: the last values hold forever.
PROFILE_HORIZON = "/profile_horizon"
HORIZON_NAMES = ["speed_reference", "load_torque"]
FOREVER_NS = (2 ** 31 - 1) * 1_000_000_000


class NodeConfigError(ConfigError):
    """A node parameter has the wrong type or an out-of-range value."""


# ---------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class P:
    """One node parameter: name, default (its type is the parameter's type), description, range.

    ``default=None`` with ``kind="double[]"`` declares an array that is unset by default.
    Bounds: ``ge``/``le`` inclusive, ``gt``/``lt`` exclusive; ``choices`` for strings;
    ``allow_inf`` lets +-inf through a double's bounds check (PI clamps).
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    kind: str | None = None
    allow_inf: bool = False

    @property
    def type_name(self) -> str:
        if self.kind:
            return self.kind
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "integer"
        if isinstance(d, float):
            return "double"
        if isinstance(d, str):
            return "string"
        if isinstance(d, (list, tuple)):
            return "double[]"
        raise TypeError(f"parameter {self.name}: unsupported default {d!r}")

    def constraints(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        parts = []
        for op, v in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt)):
            if v is not None:
                parts.append(f"{op} {v:g}")
        text = " and ".join(parts)
        if self.allow_inf:
            text += " (or +-inf)" if text else "finite or +-inf"
        elif self.type_name == "double":
            text = ("finite, " + text) if text else "finite"
        return f"{text} {self.unit}".strip()

    def check(self, value) -> None:
        bad = None
        if self.type_name == "double":
            v = float(value)
            if math.isnan(v) or (math.isinf(v) and not self.allow_inf):
                bad = "must be finite"
            elif not math.isinf(v):
                if ((self.ge is not None and not v >= self.ge) or (self.gt is not None and not v > self.gt)
                        or (self.le is not None and not v <= self.le)
                        or (self.lt is not None and not v < self.lt)):
                    bad = "must be " + self.constraints()
        elif self.type_name == "integer":
            if ((self.ge is not None and value < self.ge) or (self.gt is not None and value <= self.gt)
                    or (self.le is not None and value > self.le)
                    or (self.lt is not None and value >= self.lt)):
                bad = "must be " + self.constraints()
        elif self.type_name == "string" and self.choices and value not in self.choices:
            bad = "must be " + self.constraints()
        if bad:
            raise NodeConfigError(f"parameter {self.name!r} = {value!r}: {bad}")


_HINT = {"double": " (a double: write 100.0, not 100)", "integer": " (an integer: write 3, not 3.0)",
         "bool": " (true or false)", "string": " (a string; quote it if it looks like a number)",
         "double[]": " (a list of doubles: [0.0, 1.0])"}


def declare_parameters(node, specs: Sequence[P]) -> dict:
    """Declare ``specs`` on ``node`` (read-only, typed, with range and description).

    Returns {name: value}; raises NodeConfigError naming the parameter for a wrong type or
    an out-of-range value. Unset arrays come back as None.
    """
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterUninitializedException)
    from rclpy.parameter import Parameter

    ptypes = {"bool": ParameterType.PARAMETER_BOOL, "integer": ParameterType.PARAMETER_INTEGER,
              "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
              "double[]": ParameterType.PARAMETER_DOUBLE_ARRAY}
    out = {}
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    for s in specs:
        tn = s.type_name
        text = s.description + (f" [{s.unit}]" if s.unit else "")
        desc = ParameterDescriptor(name=s.name, type=ptypes[tn], description=text,
                                   additional_constraints=s.constraints(), read_only=True)
        lo = s.ge
        hi = s.le
        if tn == "double" and lo is not None and hi is not None and not s.allow_inf:
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        if tn == "integer" and lo is not None and hi is not None:
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        given = overrides.get(s.name)
        given_text = f"{given.value!r} ({given.type_.name.lower()})" if given is not None else "?"
        try:
            if s.default is None:
                p = node.declare_parameter(s.name, Parameter.Type.DOUBLE_ARRAY, desc)
            else:
                default = list(s.default) if tn == "double[]" else s.default
                p = node.declare_parameter(s.name, default, desc)
            value = p.value
        except InvalidParameterTypeException:
            raise NodeConfigError(f"parameter {s.name!r} = {given_text}: must be of type {tn}"
                                  f"{_HINT.get(tn, '')}") from None
        except InvalidParameterValueException:
            raise NodeConfigError(f"parameter {s.name!r} = {given_text}: must be {s.constraints()}") from None
        except ParameterUninitializedException:
            value = None
        if tn == "double[]" and value is not None:
            value = [float(v) for v in value]
            for v in value:
                if not math.isfinite(v):
                    raise NodeConfigError(f"parameter {s.name!r} = {value!r}: every entry must be finite")
        elif value is not None:
            s.check(value)
        out[s.name] = value
    return out


def load_scenario_param(path: str):
    """The Scenario of parameter ``scenario`` (file or name in scenarios/), or None if empty."""
    if not path:
        return None
    from importlib import import_module
    try:
        mod = import_module("backlash_tools.scenario")
    except ImportError as exc:   # pragma: no cover - the four packages are installed together
        raise NodeConfigError(f"parameter 'scenario': backlash_tools is not installed ({exc})") from None
    try:
        return mod.load_scenario(path)
    except ConfigError as exc:
        raise NodeConfigError(f"parameter 'scenario' = {path!r}: {exc}") from None


# ------------------------------------------------------------------------------ profiles
class Schedule:
    """Values received on change, keyed by stamp; ``value_at(t)``: latest with stamp <= t."""

    __slots__ = ("_stamps", "_values", "default", "latest", "count")

    def __init__(self, default: float = 0.0):
        self._stamps: list[int] = []
        self._values: list[float] = []
        self.default = float(default)
        self.latest = -1          # highest stamp received (-1: none)
        self.count = 0            # messages accepted

    def add(self, stamp: int, value: float) -> None:
        st = self._stamps
        i = bisect.bisect_left(st, stamp)
        if i < len(st) and st[i] == stamp:
            self._values[i] = value          # a re-delivered (transient-local) or corrected value
        else:
            st.insert(i, stamp)
            self._values.insert(i, value)
        if stamp > self.latest:
            self.latest = stamp
        self.count += 1

    def value_at(self, stamp: int) -> float:
        i = bisect.bisect_right(self._stamps, stamp) - 1
        return self.default if i < 0 else self._values[i]

    def prune(self, stamp: int) -> None:
        """Forget entries superseded at ``stamp`` (keep the one in force and later ones)."""
        i = bisect.bisect_right(self._stamps, stamp) - 1
        if i > 0:
            del self._stamps[:i]
            del self._values[:i]

    def __len__(self) -> int:
        return len(self._stamps)


def checked_profile_value(msg, parse, limit: float, symbol: str, unit: str, limit_name: str):
    """(stamp_ns, value) of a /speed_reference or /load_torque message; MessageError if it is
    malformed, not finite, or beyond ``limit`` (named ``limit_name``)."""
    s, v = parse(msg)
    if abs(v) > limit:
        raise T.MessageError(f"{symbol} = {v!r} {unit} beyond {limit_name} = {limit:g} {unit}")
    return s, v


class ProfileSync:
    """Readiness of the profile values at a sample, from ``/profile_horizon`` (sim clock)."""

    __slots__ = ("horizon", "need_ref", "need_tl", "messages")

    def __init__(self):
        self.horizon = -1
        self.need_ref = -1
        self.need_tl = -1
        self.messages = 0

    def on_horizon(self, msg: JointState) -> None:
        h = T.stamp_ns(msg.header.stamp)
        names = list(msg.name)
        pos = list(msg.position)
        if names != HORIZON_NAMES or len(pos) != 2 or not all(math.isfinite(v) for v in pos):
            raise T.MessageError(f"{PROFILE_HORIZON}: expected names {HORIZON_NAMES} with 2 finite "
                                 f"positions, got {names} {pos}")
        self.messages += 1
        if h >= self.horizon:
            self.horizon = h
            self.need_ref = int(pos[0])
            self.need_tl = int(pos[1])

    def ready(self, stamp: int, ref: Schedule | None, tl: Schedule | None) -> bool:
        if self.horizon < stamp:
            return False
        if ref is not None and ref.latest < self.need_ref:
            return False
        if tl is not None and tl.latest < self.need_tl:
            return False
        return True


def horizon_message(h_ns: int, last_ref_ns: int, last_tl_ns: int) -> JointState:
    m = JointState()
    m.header.stamp = T.stamp(h_ns)
    m.name = list(HORIZON_NAMES)
    m.position = [float(last_ref_ns), float(last_tl_ns)]
    return m


def horizon_qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# ------------------------------------------------------------------------ raw CDR (hot path)
# Per-step messages go out as pre-serialized CDR bytes patched in place, and per-step inputs
# come in through raw subscriptions parsed with struct: on these machines that saves about
# 30 us of CPU per received and 20 us per published message against rclpy's conversions. The
# layouts are those of topics.py (the templates are serialized topics.py messages); anything
# that does not parse as little-endian CDR falls back to rclpy's deserializer.
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_F64 = struct.Struct("<d")


class CdrTemplate:
    """A serialized message whose stamp and chosen doubles are patched in place.

    ``fields``: (attribute, index) of the doubles to patch, e.g. [("position", 0)]. The byte
    offsets are found by serializing the message with sentinel values.
    """

    def __init__(self, msg, fields, stamp_field: str = "header"):
        from rclpy.serialization import serialize_message
        sentinels = []
        for j, (attr, idx) in enumerate(fields):
            v = _F64.unpack(bytes([0x11 + j, 0x5A, 0xC3, 0x3C, 0xA5, 0x96, 0x69, 0x7F]))[0]
            getattr(msg, attr)[idx] = v
            sentinels.append(_F64.pack(v))
        raw = serialize_message(msg)
        if raw[:2] != b"\x00\x01":
            raise RuntimeError("CdrTemplate: expected little-endian CDR")
        self.offsets = []
        for sent, (attr, idx) in zip(sentinels, fields):
            off = raw.find(sent)
            if off < 0 or raw.find(sent, off + 1) >= 0:
                raise RuntimeError(f"CdrTemplate: cannot locate {attr}[{idx}]")
            self.offsets.append(off)
        end = cdr_end(raw) if stamp_field == "header" else len(raw)
        self.buf = bytearray(raw[:end])
        self.stamp_offset = 4          # first field after the encapsulation header

    def pack(self, stamp_ns: int, *values) -> bytes:
        buf = self.buf
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        _STAMP.pack_into(buf, 4, sec, nsec)
        for off, v in zip(self.offsets, values):
            _F64.pack_into(buf, off, v)
        return bytes(buf)


def _align(s: int, n: int) -> int:
    return (s + n - 1) & ~(n - 1)


def parse_joint_state_cdr(raw: bytes):
    """(stamp_ns, names, position, velocity, effort) of a serialized sensor_msgs/JointState.

    Raises T.MessageError if it is not well-formed little-endian CDR (callers then try rclpy's
    deserializer, which also handles big-endian)."""
    try:
        if raw[0] != 0 or raw[1] != 1:
            raise T.MessageError("not little-endian CDR")
        b = memoryview(raw)[4:]
        sec, nsec = _STAMP.unpack_from(b, 0)
        s = 8
        n = _U32.unpack_from(b, s)[0]         # frame_id (with its NUL)
        s += 4 + n
        s = _align(s, 4)
        count = _U32.unpack_from(b, s)[0]
        s += 4
        if count > 64:
            raise T.MessageError(f"{count} joint names")
        names = []
        for _ in range(count):
            s = _align(s, 4)
            n = _U32.unpack_from(b, s)[0]
            if n == 0 or s + 4 + n > len(b):
                raise T.MessageError("bad string")
            names.append(bytes(b[s + 4:s + 3 + n]).decode("utf-8", "replace"))
            s += 4 + n
        arrays = []
        for _ in range(3):
            s = _align(s, 4)
            count = _U32.unpack_from(b, s)[0]
            s += 4
            if count:
                if count > 64:
                    raise T.MessageError(f"{count} values")
                s = _align(s, 8)
                arrays.append(struct.unpack_from(f"<{count}d", b, s))
                s += 8 * count
            else:
                arrays.append(())
        if s > len(b):
            raise T.MessageError("truncated")
    except (struct.error, IndexError, ValueError) as exc:
        raise T.MessageError(f"malformed CDR: {exc}") from None
    return sec * 1_000_000_000 + nsec, names, arrays[0], arrays[1], arrays[2]


def cdr_end(raw: bytes) -> int:
    """Length of a serialized JointState without trailing bytes."""
    b = raw[4:]
    s = 8
    s += 4 + _U32.unpack_from(b, s)[0]
    s = _align(s, 4)
    count = _U32.unpack_from(b, s)[0]
    s += 4
    for _ in range(count):
        s = _align(s, 4)
        s += 4 + _U32.unpack_from(b, s)[0]
    for _ in range(3):
        s = _align(s, 4)
        count = _U32.unpack_from(b, s)[0]
        s += 4
        if count:
            s = _align(s, 8) + 8 * count
    return 4 + s


def _named_raw(names, values, name: str, field: str, topic: str) -> float:
    if name not in names or len(values) != len(names):
        raise T.MessageError(f"{topic}: expected joint {name!r} with {field} "
                             f"(names {list(names)}, {len(values)} {field} values)")
    return float(values[names.index(name)])


def _decode_fallback(raw: bytes):
    from rclpy.serialization import deserialize_message
    try:
        m = deserialize_message(raw, JointState)
    except Exception as exc:   # noqa: BLE001
        raise T.MessageError(f"cannot deserialize: {exc}") from None
    return (T.stamp_ns(m.header.stamp), list(m.name), tuple(m.position), tuple(m.velocity),
            tuple(m.effort))


def decode_joint_state(raw: bytes):
    try:
        return parse_joint_state_cdr(raw)
    except T.MessageError:
        return _decode_fallback(raw)


def parse_joint_states_raw(raw: bytes):
    """topics.parse_joint_states for serialized bytes: (stamp_ns, w_m, w_l, th_m, th_l)."""
    s, names, pos, vel, _eff = decode_joint_state(raw)
    J = T.JOINT_STATES
    vals = (_named_raw(names, vel, "motor", "velocity", J), _named_raw(names, vel, "load", "velocity", J),
            _named_raw(names, pos, "motor", "position", J), _named_raw(names, pos, "load", "position", J))
    for v, what in zip(vals, ("w_m", "w_l", "th_m", "th_l")):
        T.finite(v, f"{J} {what}")
    return (s,) + vals


def parse_motor_torque_command_raw(raw: bytes):
    """topics.parse_motor_torque_command for serialized bytes: (stamp_ns, T_m)."""
    s, names, _pos, _vel, eff = decode_joint_state(raw)
    M = T.MOTOR_TORQUE_COMMAND
    return s, T.finite(_named_raw(names, eff, "motor", "effort", M), f"{M} T_m")


# ---------------------------------------------------------------------------- statistics
class Samples:
    """A bounded ring of float samples: count, mean, max always; median and p99 on request
    (``summary(full=True)``, which sorts the ring: for final reports, not for the hot path)."""

    __slots__ = ("_buf", "_n", "_cap", "max", "_sum")

    def __init__(self, capacity: int = 100_000):
        self._buf = [0.0] * capacity
        self._cap = capacity
        self._n = 0
        self._sum = 0.0
        self.max = 0.0

    def add(self, v: float) -> None:
        self._buf[self._n % self._cap] = v
        self._n += 1
        self._sum += v
        if v > self.max:
            self.max = v

    def __len__(self) -> int:
        return min(self._n, self._cap)

    def summary(self, scale: float = 1.0, full: bool = True) -> dict:
        n = len(self)
        if n == 0:
            return {"n": 0}
        out = {"n": self._n, "mean": self._sum / self._n * scale, "max": self.max * scale}
        if full:
            data = sorted(self._buf[:n])
            out["median"] = data[(n - 1) // 2] * scale
            out["p99"] = data[min(n - 1, int(round(0.99 * (n - 1))))] * scale
        return out


class Throttle:
    """At most one event per ``period`` seconds of wall time, per key (cheap, unlike rclpy's
    throttled logging, which inspects the caller's frame on every call)."""

    __slots__ = ("period", "_last")

    def __init__(self, period: float = 1.0):
        self.period = period
        self._last: dict = {}

    def __call__(self, key) -> bool:
        now = time.monotonic()
        if now - self._last.get(key, -1e18) >= self.period:
            self._last[key] = now
            return True
        return False


class TickStats:
    """Accounting of a periodic wall timer: ticks run, periods missed, ticks late.

    A period is *missed* when no tick ran in it (rcl skips late periods, it does not queue
    them); a tick is *late* when it starts more than ``late_fraction`` of a period after its
    nominal time.
    """

    __slots__ = ("period_ns", "t0", "last", "ticks", "missed", "late", "late_ns", "_late_thr")

    def __init__(self, period_ns: int, late_fraction: float = 0.5):
        self.period_ns = int(period_ns)
        self.t0 = None
        self.last = -1
        self.ticks = 0
        self.missed = 0
        self.late = 0
        self.late_ns = Samples(10_000)
        self._late_thr = late_fraction * period_ns

    def start(self, t0_ns: int) -> None:
        self.t0 = t0_ns
        self.last = 0

    def tick(self, now_ns: int) -> int:
        """Record a tick at ``now_ns``; returns the period index it belongs to."""
        if self.t0 is None:
            self.start(now_ns)
            self.ticks = 1
            return 0
        rel = now_ns - self.t0
        j = rel // self.period_ns
        if j > self.last + 1:
            self.missed += j - self.last - 1
        lateness = rel - j * self.period_ns
        self.late_ns.add(lateness)
        if lateness > self._late_thr:
            self.late += 1
        if j > self.last:
            self.last = j
        self.ticks += 1
        return j

    def summary(self, now_ns: int | None = None) -> dict:
        periods = max(self.last + 1, 1)
        out = {"ticks": self.ticks, "periods": periods, "missed": self.missed, "late": self.late,
               "missed_share": self.missed / periods, "late_share": self.late / periods}
        if self.t0 is not None:
            now_ns = time.monotonic_ns() if now_ns is None else now_ns
            out["rate"] = self.ticks / max((now_ns - self.t0) * 1e-9, 1e-9)
        return out


def wait_acked(publishers, timeout: float) -> bool:
    """Wait (bounded) until every reliable reader acknowledged what ``publishers`` sent: a node
    that exits with unacknowledged samples takes them with it (a recorder that missed one and
    waits for its repair would lose the rest of the run)."""
    from rclpy.duration import Duration
    t_end = time.monotonic() + timeout
    ok = True
    for pub in publishers:
        left = max(0.0, t_end - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        except Exception:   # noqa: BLE001 - a destroyed publisher, a shut-down context
            ok = False
    return ok


# ---------------------------------------------------------------------------- diagnostics
def diag_status(name: str, hardware_id: str, values: dict, level=DiagnosticStatus.OK,
                message: str = "") -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.level = level
    st.name = name
    st.hardware_id = hardware_id
    st.message = message
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    return st


def diag_array(stamp_ns: int, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    m = DiagnosticArray()
    m.header.stamp = T.stamp(max(0, int(stamp_ns)))
    m.status = list(statuses)
    return m


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def flatten(prefix: str, d: dict) -> dict:
    return {f"{prefix}{k}": v for k, v in d.items()}


# ---------------------------------------------------------------------------- entry point
class _Stop:
    requested = False
    signum = 0


def run_node(factory, args=None, prog: str = "node") -> int:
    """Create the node with ``factory(context)``, spin it until SIGINT/SIGTERM or ``node.finished``.

    Spins an EventsExecutor with ``spin_once(timeout)`` in a loop (its ``spin()`` is broken in
    this build). On a signal the node gets ``on_stop()`` (final diagnostics) while the context is
    still alive, then everything is destroyed. A NodeConfigError ends the process with one line
    ``<prog>: error: ...`` and exit status 2.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions
    args = list(sys.argv if args is None else args)
    stop = _Stop()

    def handler(signum, _frame):
        stop.requested = True
        stop.signum = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    try:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:   # bad --ros-args syntax, unreadable params file
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    node = None
    rc = 0
    try:
        try:
            node = factory(context)
        except ConfigError as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:   # rclpy refusing a parameter (e.g. a bad params file)
            name = type(exc).__name__
            if "Parameter" in name:
                print(f"{prog}: error: {exc}", file=sys.stderr)
                return 2
            raise
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        try:
            while not stop.requested and context.ok() and not node.finished:
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            stop.requested = True
        if context.ok():
            node.on_stop(reason="signal" if stop.requested else "finished")
            if not stop.requested:
                # let reliable writers deliver the last samples before the participant goes
                t_end = time.monotonic() + node.linger
                while time.monotonic() < t_end and not stop.requested and context.ok():
                    executor.spin_once(timeout_sec=0.02)
        rc = node.exit_code
        executor.remove_node(node)
        executor.shutdown()
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:   # noqa: BLE001 - best effort at teardown
                pass
        try:
            rclpy.try_shutdown(context=context)
        except Exception:   # noqa: BLE001
            pass
        for s, h in old.items():
            signal.signal(s, h)
    return rc

"""Raw CDR on the hot path: per-step messages as serialized bytes patched in place, per-step
inputs parsed with struct (the layouts of :mod:`backlash_common.topics`).

On these machines that saves about 30 us of CPU per received and 20 us per published message
against rclpy's conversions. Anything that does not parse as little-endian CDR falls back to
rclpy's deserializer.
"""
from __future__ import annotations

import struct

from sensor_msgs.msg import JointState

from . import topics as T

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
        if stamp_field == "header":
            # rclpy's serializer leaves the alignment padding uninitialised: zeroed, the bytes of
            # one layout are the same in every process (RawLayout, reproducible bags)
            for a, b in cdr_padding(self.buf):
                self.buf[a:b] = bytes(b - a)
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

    Raises T.MessageError if it is not well-formed little-endian CDR (reason MALFORMED: callers
    then try rclpy's deserializer, which also handles big-endian), or (BAD_STAMP) if its stamp is
    not normalised or before 0."""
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
    return T.checked_stamp(sec, nsec, "JointState"), names, arrays[0], arrays[1], arrays[2]


def _layout(raw):
    """(end, padding) of a serialized JointState: its length without trailing bytes, and the
    (start, end) byte ranges of its alignment padding (offsets in ``raw``, encapsulation header
    included)."""
    pad = []
    b = memoryview(raw)[4:]

    def align(s: int, n: int) -> int:
        e = _align(s, n)
        if e > s:
            pad.append((4 + s, 4 + e))
        return e
    s = 8
    s += 4 + _U32.unpack_from(b, s)[0]          # frame_id
    s = align(s, 4)
    count = _U32.unpack_from(b, s)[0]
    s += 4
    for _ in range(count):
        s = align(s, 4)
        s += 4 + _U32.unpack_from(b, s)[0]
    for _ in range(3):
        s = align(s, 4)
        count = _U32.unpack_from(b, s)[0]
        s += 4
        if count:
            s = align(s, 8) + 8 * count
    return 4 + s, pad


def cdr_end(raw: bytes) -> int:
    """Length of a serialized JointState without trailing bytes."""
    return _layout(raw)[0]


def cdr_padding(raw) -> list:
    """(start, end) byte ranges of the alignment padding of a serialized JointState (offsets in
    ``raw``, encapsulation header included). CDR leaves their content unspecified."""
    return _layout(raw)[1]


def _named_raw(names, values, name: str, field: str, topic: str) -> float:
    T.check_names(names, topic)
    if name not in names or len(values) != len(names):
        raise T.MessageError(f"{topic}: expected joint {name!r} with {field} "
                             f"(names {list(names)}, {len(values)} {field} values)", T.LAYOUT)
    return float(values[names.index(name)])


def _decode_fallback(raw: bytes):
    from rclpy.serialization import deserialize_message
    try:
        m = deserialize_message(raw, JointState)
    except Exception as exc:   # noqa: BLE001
        raise T.MessageError(f"cannot deserialize: {exc}") from None
    return (T.msg_stamp(m, "JointState"), list(m.name), tuple(m.position), tuple(m.velocity),
            tuple(m.effort))


def decode_joint_state(raw: bytes):
    """(stamp_ns, names, position, velocity, effort) of serialized JointState bytes (any valid
    CDR); T.MessageError (with its reason) otherwise."""
    try:
        return parse_joint_state_cdr(raw)
    except T.MessageError as exc:
        if exc.reason != T.MALFORMED:
            raise
        return _decode_fallback(raw)


_FAST = {}


def _fast(name: str):
    """The RawLayout of the plant's joint_states / a controller's motor_torque_command (lazily:
    templates need rclpy's serializer)."""
    lay = _FAST.get(name)
    if lay is None:
        if name == "js":
            t = CdrTemplate(T.joint_states(0, [0.0] * 5, 0.0, 0.0),
                            [("position", 0), ("position", 1), ("velocity", 0), ("velocity", 1),
                             ("effort", 0), ("effort", 1)])
        elif name == "js_motor":       # a motor encoder alone (topics.measured_joint_states)
            t = CdrTemplate(T.measured_joint_states(0, 0.0, float("nan"), 0.0, float("nan"), 0.0, 0.0),
                            [("position", 0), ("velocity", 0), ("effort", 0)])
        else:
            t = CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)])
        lay = _FAST[name] = RawLayout(t)
    return lay


def parse_joint_states_raw(raw: bytes):
    """topics.parse_joint_states for serialized bytes: (stamp_ns, w_m, w_l, th_m, th_l)."""
    f = _fast("js").parse(raw)
    if f is not None:                  # the plant's own layout: one struct call
        s, th_m, th_l, w_m, w_l = f[:5]
        for v, what in ((w_m, "w_m"), (w_l, "w_l"), (th_m, "th_m"), (th_l, "th_l")):
            T.finite(v, f"{T.JOINT_STATES} {what}")
        return s, w_m, w_l, th_m, th_l
    s, names, pos, vel, _eff = decode_joint_state(raw)
    J = T.JOINT_STATES
    vals = (_named_raw(names, vel, "motor", "velocity", J), _named_raw(names, vel, "load", "velocity", J),
            _named_raw(names, pos, "motor", "position", J), _named_raw(names, pos, "load", "position", J))
    for v, what in zip(vals, ("w_m", "w_l", "th_m", "th_l")):
        T.finite(v, f"{J} {what}")
    return (s,) + vals


def parse_measured_joint_states_raw(raw: bytes):
    """joint_states of a drive with encoders (topics.measured_joint_states) for serialized bytes:
    (stamp_ns, th_m, th_l, w_m, w_l, T_m, T_l), th_l and w_l NaN without a load joint, T_l NaN
    without its effort. The motor joint needs position, velocity and effort (the torque that
    acted, the estimator's input); a load joint needs position and velocity. MessageError
    otherwise, or for a non-finite value."""
    J = T.JOINT_STATES
    load = load_effort = True
    f = _fast("js").parse(raw)
    if f is not None:                  # both encoders: the plant's own layout
        s, th_m, th_l, w_m, w_l, T_m, T_l = f
    else:
        f = _fast("js_motor").parse(raw)
        if f is not None:              # a motor encoder alone
            s, th_m, w_m, T_m = f
            th_l = w_l = T_l = _NAN
            load = load_effort = False
        else:
            s, names, pos, vel, eff = decode_joint_state(raw)
            th_m = _named_raw(names, pos, "motor", "position", J)
            w_m = _named_raw(names, vel, "motor", "velocity", J)
            T_m = _named_raw(names, eff, "motor", "effort", J)
            load = "load" in names
            if load:
                th_l = _named_raw(names, pos, "load", "position", J)
                w_l = _named_raw(names, vel, "load", "velocity", J)
            else:
                th_l = w_l = _NAN
            load_effort = load and len(eff) == len(names)
            T_l = float(eff[names.index("load")]) if load_effort else _NAN
    for v, what in ((th_m, "th_m"), (w_m, "w_m"), (T_m, "T_m")) + (
            ((th_l, "th_l"), (w_l, "w_l")) if load else ()) + (((T_l, "T_l"),) if load_effort else ()):
        T.finite(v, f"{J} {what}")
    return s, th_m, th_l, w_m, w_l, T_m, T_l


_NAN = float("nan")


def parse_motor_torque_command_raw(raw: bytes):
    """topics.parse_motor_torque_command for serialized bytes: (stamp_ns, T_m)."""
    f = _fast("cmd").parse(raw)
    if f is not None:                  # a controller node's own layout
        return f[0], T.finite(f[1], f"{T.MOTOR_TORQUE_COMMAND} T_m")
    s, names, _pos, _vel, eff = decode_joint_state(raw)
    M = T.MOTOR_TORQUE_COMMAND
    return s, T.finite(_named_raw(names, eff, "motor", "effort", M), f"{M} T_m")


class ClockTemplate:
    """rosgraph_msgs/Clock as CDR bytes: encapsulation header, sec, nanosec."""

    def __init__(self):
        from rclpy.serialization import serialize_message
        self.buf = bytearray(serialize_message(T.clock(0))[:12])

    def pack(self, ns: int) -> bytes:
        _STAMP.pack_into(self.buf, 4, *divmod(ns, 1_000_000_000))
        return bytes(self.buf)


class RawLayout:
    """Fast reading of messages serialized exactly as ``template`` (a :class:`CdrTemplate`) lays
    them out: the same bytes everywhere except the stamp, the patched doubles
    and the alignment padding (names, array lengths). :meth:`parse` then reads the stamp and the
    doubles with one ``struct`` call (about 1 us, against 5-10 us for the generic parser);
    anything else gives None and the caller uses the generic parser, which accepts every valid
    layout. Padding is not compared: rclpy's serializer leaves it uninitialised, so it differs
    from process to process (compared, it sent every message of another node to the generic
    parser). Trailing bytes are not compared either: the compared ones fix every array length,
    so the message ends at ``length``, and rclpy's serializer returns a few bytes more for some
    layouts (a command: 68 bytes, 60 of them the message; the rest as uninitialised as the
    padding)."""

    def __init__(self, template: CdrTemplate):
        buf = bytes(template.buf)
        offs = list(template.offsets)
        self.length = len(buf)
        order = sorted(range(len(offs)), key=lambda i: offs[i])
        fmt, pos = "<4xiI", 12
        care = bytearray(b"\x01") * len(buf)          # the bytes that must equal the template's
        care[:12] = bytes(12)                          # encapsulation (checked apart) and stamp
        for a, b in cdr_padding(buf):
            care[a:b] = bytes(b - a)
        for i in order:
            o = offs[i]
            if o > pos:
                fmt += f"{o - pos}x"
            fmt += "d"
            pos = o + 8
            care[o:o + 8] = bytes(8)
        segs, a = [], None
        for j in range(len(buf) + 1):
            if j < len(buf) and care[j]:
                if a is None:
                    a = j
            elif a is not None:
                segs.append((a, j, buf[a:j]))
                a = None
        self._head = buf[:4]
        self._segs = segs
        self._struct = struct.Struct(fmt)
        self._order = order           # values come out in offset order; put them back in field order

    def parse(self, raw: bytes):
        """(stamp_ns, value_0, value_1, ...) in the template's field order, or None."""
        if len(raw) < self.length or raw[:4] != self._head:
            return None                # bytes past the length are not the message's (see below)
        for a, b, want in self._segs:
            if raw[a:b] != want:
                return None
        v = self._struct.unpack_from(raw)
        if v[0] < 0 or v[1] >= 1_000_000_000:
            return None                # not a normalised sample stamp: the generic parser says why
        vals = v[2:]
        order = self._order
        if order != sorted(order):
            out = [0.0] * len(order)
            for j, i in enumerate(order):
                out[i] = vals[j]
            vals = tuple(out)
        return (v[0] * 1_000_000_000 + v[1],) + vals


# ------------------------------------------------- backlash_msgs: fixed layouts
class FixedCdr:
    """A backlash_msgs type with a ``std_msgs/Header`` and then fixed-size fields only
    (``fields``: (name, struct code) in declaration order), as little-endian CDR in one
    ``struct`` call: encapsulation, stamp, frame_id, the fields at their CDR alignment (relative
    to the byte after the encapsulation header), padding zeroed, no trailing bytes. ``decode``
    reads any frame_id; tests/test_msgs_codec.py checks both against rclpy's serializer."""

    __slots__ = ("fields", "_struct", "_layouts", "length")

    def __init__(self, fields):
        self.fields = tuple(fields)
        self._layouts = {}
        self._struct = self._layout(1)
        self.length = self._struct.size

    def _positions(self, n: int):
        """(padding before, byte offset) of each field for a frame_id of ``n`` bytes with its NUL
        (CDR aligns a field of size s to a multiple of s from the byte after the encapsulation)."""
        out, pos = [], 12 + n
        for _name, code in self.fields:
            size = struct.calcsize("<" + code)
            pad = -pos % size
            out.append((pad, 4 + pos + pad))
            pos += pad + size
        return out

    def _layout(self, n: int) -> struct.Struct:
        lay = self._layouts.get(n)
        if lay is None:
            fmt = f"<4siII{n}s" + "".join(f"{pad}x{code}" if pad else code
                                          for (pad, _), (_n, code) in zip(self._positions(n), self.fields))
            lay = self._layouts[n] = struct.Struct(fmt)
        return lay

    def offsets(self) -> dict:
        """{field: byte offset in the bytes of :meth:`pack`} (the bulk writers patch them)."""
        return {name: off for (name, _), (_, off) in zip(self.fields, self._positions(1))}

    def pack(self, stamp_ns: int, *values) -> bytes:
        """CDR bytes of the message stamped ``stamp_ns`` (frame_id empty) with ``values``."""
        return self._struct.pack(_LE, *divmod(stamp_ns, 1_000_000_000), 1, b"", *values)

    def decode(self, raw: bytes, topic: str, nonnegative: bool = True):
        """(stamp_ns, values...) of serialized bytes; MessageError (MALFORMED, BAD_STAMP)."""
        try:
            if raw[:2] != b"\x00\x01":
                raise T.MessageError(f"{topic}: not little-endian CDR")
            n = _U32.unpack_from(raw, 12)[0]
            if n == 0 or n > len(raw):
                raise T.MessageError(f"{topic}: bad frame_id length {n}")
            lay = self._layout(n)
            v = lay.unpack_from(raw)
        except (struct.error, IndexError) as exc:
            raise T.MessageError(f"{topic}: malformed CDR ({len(raw)} bytes): {exc}") from None
        return (T.checked_stamp(v[1], v[2], topic, nonnegative),) + v[5:]


_LE = b"\x00\x01\x00\x00"
#: the fields after the header of each backlash_msgs type, in declaration order (the .msg files)
GEAR_STATE_FIELDS = (("mode", "B"), ("flank", "b"), ("dtheta", "d"), ("th_b", "d"), ("gear_torque", "d"))
CONTROLLER_STATE_FIELDS = (("sample", "Q"), ("mode", "b"), ("fallback", "?"), ("u", "d"), ("delta_u", "d"),
                           ("compute_time", "d"))
PROFILE_HORIZON_FIELDS = (("last_speed_reference", "q"), ("last_load_torque", "q"))
GEAR_EVENT_FIELDS = (("time", "d"), ("kind", "B"), ("flank", "b"), ("relative_speed", "d"))
GEAR_STATE = FixedCdr(GEAR_STATE_FIELDS)
CONTROLLER_STATE = FixedCdr(CONTROLLER_STATE_FIELDS)
PROFILE_HORIZON = FixedCdr(PROFILE_HORIZON_FIELDS)
#: one GearEvent inside GearEvents.events (aligned to 8: each starts with a float64)
_EVENT = struct.Struct("<dBb6xd")
KIND_CODES = {"impact": 1, "release": 2}
KIND_NAMES = {1: "impact", 2: "release"}


class GearStateCdr:
    """``gear_state`` bytes from the plant's values: ``pack(stamp_ns, dtheta, th_b, mode_code,
    gear_torque)`` with the plant's mode code (0 backlash, +-1 contact on the +-alpha flank)."""

    __slots__ = ("_pack",)

    def __init__(self):
        self._pack = GEAR_STATE.pack

    def pack(self, stamp_ns: int, dtheta: float, th_b: float, mode_code, gear_torque: float) -> bytes:
        flank = int(mode_code)
        return self._pack(stamp_ns, 1 if flank else 0, flank, dtheta, th_b, gear_torque)


class ControllerStateCdr:
    """``controller_state`` bytes: ``pack(stamp_ns, mode_code, fallback, compute_time, u,
    delta_u)``; the sample index is ``stamp_ns // period_ns``."""

    __slots__ = ("_pack", "period_ns")

    def __init__(self, period_ns: int):
        self._pack = CONTROLLER_STATE.pack
        self.period_ns = int(period_ns)

    def pack(self, stamp_ns: int, mode_code, fallback, compute_time: float, u: float, delta_u: float) -> bytes:
        return self._pack(stamp_ns, stamp_ns // self.period_ns, int(mode_code), bool(fallback), u, delta_u,
                          compute_time)


def gear_events_cdr(stamp_ns: int, events) -> bytes:
    """``gear_events`` bytes (backlash_msgs/GearEvents) of plant GearEvents (``.time``, ``.kind``,
    ``.flank``, ``.relative_speed``)."""
    head = _STAMP.pack(*divmod(stamp_ns, 1_000_000_000)) + b"\x01\x00\x00\x00\x00\x00\x00\x00" + \
        _U32.pack(len(events))            # stamp, frame_id "" (+3 padding), count: 20 bytes, 4 to align
    body = b"".join(_EVENT.pack(float(e.time), KIND_CODES[e.kind], 1 if e.flank > 0 else -1,
                                float(e.relative_speed)) for e in events)
    return _LE + head + (b"\x00\x00\x00\x00" + body if events else b"")


def decode_gear_events(raw: bytes, topic: str, codes: bool = False):
    """(stamp_ns, [(time, kind name, flank, relative_speed), ...]) of backlash_msgs/GearEvents
    bytes; MessageError if malformed, of an unknown kind or a flank other than +-1. ``codes``: the
    events as they are, with the kind's code, unchecked (MessageError only for malformed bytes)."""
    try:
        if raw[:2] != b"\x00\x01":
            raise T.MessageError(f"{topic}: not little-endian CDR")
        sec, nsec = _STAMP.unpack_from(raw, 4)
        n = _U32.unpack_from(raw, 12)[0]
        if n == 0 or n > len(raw):
            raise T.MessageError(f"{topic}: bad frame_id length {n}")
        s = _align(12 + n, 4)
        count = _U32.unpack_from(raw, 4 + s)[0]
        s += 4
        if count * _EVENT.size > len(raw):
            raise T.MessageError(f"{topic}: {count} events in {len(raw)} bytes")
        out = []
        for _ in range(count):
            s = _align(s, 8)
            time_, kind, flank, rel = _EVENT.unpack_from(raw, 4 + s)
            s += _EVENT.size
            out.append((time_, kind, flank, rel) if codes else _event(time_, kind, flank, rel, topic))
    except (struct.error, IndexError) as exc:
        raise T.MessageError(f"{topic}: malformed CDR ({len(raw)} bytes): {exc}") from None
    return (sec * 1_000_000_000 + nsec if codes else T.checked_stamp(sec, nsec, topic)), out


def _event(time_, kind, flank, rel, topic):
    if kind not in KIND_NAMES:
        raise T.MessageError(f"{topic}: event kind = {kind}: must be 1 (impact) or 2 (release)", T.OUT_OF_RANGE)
    if flank not in (1, -1):
        raise T.MessageError(f"{topic}: event flank = {flank}: must be +1 or -1", T.OUT_OF_RANGE)
    return (T.finite(float(time_), f"{topic} time"), KIND_NAMES[kind], int(flank),
            T.finite(float(rel), f"{topic} relative_speed"))

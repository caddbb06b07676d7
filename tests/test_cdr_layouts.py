"""The hot path's fixed JointState layouts (backlash_common.cdr): alignment padding located as
rclpy's deserializer sees it, zeroed in our templates, and ignored by the fast parser (rclpy's
serializer leaves it uninitialised, so it differs from process to process)."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from backlash_common import topics as T
from backlash_common.cdr import (CdrTemplate, RawLayout, cdr_end, cdr_padding, parse_joint_states_raw,
                                 parse_measured_joint_states_raw, parse_motor_torque_command_raw)

JS_FIELDS = [("position", 0), ("position", 1), ("velocity", 0), ("velocity", 1), ("effort", 0), ("effort", 1)]


def _messages():
    return [T.joint_states(250_000, np.arange(5.0), 1.5, -2.0), T.motor_torque_command(500_000, 3.25),
            T.measured_joint_states(0, 0.1, float("nan"), 2.0, float("nan"), 1.0, 0.0),
            T.estimated_joint_states(750_000, (1.0, 2.0, 3.0, 4.0))]


def _fields(m: JointState):
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, list(m.name),
            list(m.position), list(m.velocity), list(m.effort))


@pytest.mark.parametrize("msg", _messages(), ids=["joint_states", "command", "measured", "estimated"])
def test_padding_is_exactly_the_bytes_the_deserializer_ignores(msg):
    """Every byte outside cdr_padding changes what rclpy decodes when flipped (or makes it
    fail); every byte inside changes nothing."""
    raw = serialize_message(msg)[:cdr_end(serialize_message(msg))]
    ref = _fields(deserialize_message(raw, JointState))
    pad = {i for a, b in cdr_padding(raw) for i in range(a, b)}
    assert pad, "these layouts all have padding"
    for i in range(4, len(raw)):             # after the encapsulation header
        bad = bytearray(raw)
        bad[i] ^= 0x5A
        try:
            got = _fields(deserialize_message(bytes(bad), JointState))
        except Exception:   # noqa: BLE001 - a broken length or terminator
            got = None
        if i in pad:
            assert got == ref, i
        else:
            assert got != ref, i


def test_templates_zero_their_padding():
    for t in (CdrTemplate(T.joint_states(0, np.zeros(5), 0.0, 0.0), JS_FIELDS),
              CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)])):
        raw = t.pack(250_000, *range(len(t.offsets)))
        assert all(raw[a:b] == bytes(b - a) for a, b in cdr_padding(raw))


def _garbled(raw: bytes) -> bytes:
    """``raw`` with other padding bytes, as another process's serializer may leave them."""
    out = bytearray(raw)
    for a, b in cdr_padding(raw):
        out[a:b] = bytes([0xA7]) * (b - a)
    return bytes(out)


def test_fast_path_takes_another_processes_bytes():
    """A sample and a command whose padding differs from this process's templates parse on the
    fast path (before: the generic parser, 2-5x the time, for every message between nodes)."""
    js = _garbled(CdrTemplate(T.joint_states(0, np.zeros(5), 0.0, 0.0), JS_FIELDS).pack(
        250_000, 0.1, 0.2, 3.0, 4.0, 0.5, -0.5))
    cmd = _garbled(CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)]).pack(500_000, 1.25))
    js_layout = RawLayout(CdrTemplate(T.joint_states(0, np.zeros(5), 0.0, 0.0), JS_FIELDS))
    cmd_layout = RawLayout(CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)]))
    assert js_layout.parse(js) == (250_000, 0.1, 0.2, 3.0, 4.0, 0.5, -0.5)
    assert cmd_layout.parse(cmd) == (500_000, 1.25)
    # and the public parsers agree with rclpy's decoding of the same bytes
    assert parse_joint_states_raw(js) == (250_000, 3.0, 4.0, 0.1, 0.2)
    assert parse_motor_torque_command_raw(cmd) == (500_000, 1.25)
    assert parse_measured_joint_states_raw(js) == (250_000, 0.1, 0.2, 3.0, 4.0, 0.5, -0.5)
    m = deserialize_message(js, JointState)
    assert (list(m.position[:2]), list(m.velocity[:2]), list(m.effort)) == ([0.1, 0.2], [3.0, 4.0], [0.5, -0.5])


@pytest.mark.parametrize("msg", _messages()[:3], ids=["joint_states", "command", "measured"])
def test_fast_path_takes_what_rclpys_serializer_writes(msg):
    """A message object serialized by rclpy, as another node's publisher sends it: uninitialised
    padding and, for some layouts, bytes past the message's end (a command: 68 bytes for 60)
    still take the fast path, and read as rclpy decodes them."""
    raw = serialize_message(msg)
    m = deserialize_message(raw, JointState)
    stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
    if msg.name == ["motor"] and not msg.position:
        layout = RawLayout(CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)]))
        want = (stamp, m.effort[0])
    elif msg.name == ["motor"]:
        layout = RawLayout(CdrTemplate(T.measured_joint_states(0, 0.0, float("nan"), 0.0, float("nan"), 0.0, 0.0),
                                       [("position", 0), ("velocity", 0), ("effort", 0)]))
        want = (stamp, m.position[0], m.velocity[0], m.effort[0])
    else:
        layout = RawLayout(CdrTemplate(T.joint_states(0, np.zeros(5), 0.0, 0.0), JS_FIELDS))
        want = (stamp, *m.position[:2], *m.velocity[:2], *m.effort)
    assert layout.parse(raw) == want


def test_fast_path_refuses_other_layouts():
    """Padding aside, every byte still counts: another joint name, array length or
    encapsulation goes to the generic parser (which reads or refuses it)."""
    t = CdrTemplate(T.joint_states(0, np.zeros(5), 0.0, 0.0), JS_FIELDS)
    layout = RawLayout(t)
    raw = t.pack(250_000, 0.1, 0.2, 3.0, 4.0, 0.5, -0.5)
    renamed = raw.replace(b"load\x00", b"lOad\x00")
    assert layout.parse(renamed) is None
    big_endian = b"\x00\x00" + raw[2:]
    assert layout.parse(big_endian) is None
    short = raw[:-8]
    assert layout.parse(short) is None
    with pytest.raises(T.MessageError, match="load"):
        parse_joint_states_raw(renamed)

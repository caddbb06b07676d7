"""Property-based tests (hypothesis) of the parsers on the nodes' hot path: arbitrary bytes,
mutated messages and arbitrary JointState messages either parse into finite values that are
exactly the message's, with a normalised stamp >= 0 and unique joint names, or raise
MessageError with one of topics.REASONS; nothing else ever escapes. No ROS graph (rclpy's
serializer only); bounded: a few hundred examples, a few seconds."""
from __future__ import annotations

import math
import struct

from hypothesis import HealthCheck, given, settings, strategies as st
from rclpy.serialization import serialize_message

from backlash_common import topics as T
from backlash_common.cdr import (decode_joint_state, parse_joint_states_raw, parse_measured_joint_states_raw,
                                 parse_motor_torque_command_raw)
from backlash_common.command_plan import parse_motor_torque_command_plan_raw
from backlash_common.profile_sync import FOREVER_NS, ProfileSync, checked_profile_value, horizon_message

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
names = st.lists(st.sampled_from(["motor", "load", "x", "", "motor ", "ℳ", "motor/plan/1", "motor/plan/2",
                                  "motor/plan/01", "motor/plan/0", "motor/plan/"]), max_size=4)
arrays = st.lists(floats, max_size=4)


@st.composite
def joint_states(draw):
    m = T.joint_states(0, [0.0] * 5, 0.0, 0.0)
    m.header.stamp.sec = draw(st.integers(-2 ** 31, 2 ** 31 - 1))
    m.header.stamp.nanosec = draw(st.one_of(st.integers(0, 999_999_999), st.integers(0, 2 ** 32 - 1)))
    m.header.frame_id = draw(st.text(max_size=5))
    m.name = draw(names)
    m.position, m.velocity, m.effort = draw(arrays), draw(arrays), draw(arrays)
    return m


def _plant_bytes(k=3, vals=(0.1, 0.2, 1.0, 2.0, 0.5, -0.5)):
    m = T.joint_states(k * 250_000, [vals[2], vals[3], vals[0], vals[1], 0.0], vals[4], vals[5])
    return serialize_message(m)


PARSERS = [parse_joint_states_raw, parse_measured_joint_states_raw, parse_motor_torque_command_raw,
           parse_motor_torque_command_plan_raw, decode_joint_state]


def _check_outcome(fn, raw):
    try:
        out = fn(raw)
    except T.MessageError as exc:
        assert exc.reason in T.REASONS
        return None
    s = out[0]
    assert isinstance(s, int) and s >= 0
    if fn is parse_measured_joint_states_raw:
        # the motor joint always finite; the load joint (and its effort) finite or NaN: not carried
        _, th_m, th_l, w_m, w_l, T_m, T_l = out
        assert all(math.isfinite(v) for v in (th_m, w_m, T_m))
        assert all(math.isfinite(v) or math.isnan(v) for v in (th_l, w_l, T_l))
    elif fn is parse_motor_torque_command_plan_raw:
        assert math.isfinite(out[1]) and isinstance(out[2], tuple) and all(math.isfinite(v) for v in out[2])
    elif fn is not decode_joint_state:
        assert all(math.isfinite(v) for v in out[1:])
    return out


@SETTINGS
@given(raw=st.binary(max_size=300))
def test_arbitrary_bytes_parse_or_are_refused(raw):
    for fn in PARSERS:
        _check_outcome(fn, raw)


@SETTINGS
@given(data=st.data())
def test_mutated_plant_messages_parse_or_are_refused(data):
    raw = bytearray(_plant_bytes())
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        raw = raw[:data.draw(st.integers(0, len(raw)))]
    for fn in PARSERS:
        _check_outcome(fn, bytes(raw))


@SETTINGS
@given(m=joint_states())
def test_arbitrary_joint_states_exact_or_refused(m):
    raw = serialize_message(m)
    nm = list(m.name)
    ok_stamp = 0 <= m.header.stamp.nanosec < 1_000_000_000 and m.header.stamp.sec >= 0
    unique = len(set(nm)) == len(nm)
    for fn in PARSERS:
        out = _check_outcome(fn, raw)
        if out is None:
            continue
        assert ok_stamp and out[0] == m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        if fn is decode_joint_state:
            continue
        assert unique, (fn.__name__, nm)
        if fn is parse_joint_states_raw:
            _, w_m, w_l, th_m, th_l = out
            assert (w_m, w_l) == (m.velocity[nm.index("motor")], m.velocity[nm.index("load")])
            assert (th_m, th_l) == (m.position[nm.index("motor")], m.position[nm.index("load")])
        elif fn is parse_motor_torque_command_raw:
            assert out[1] == m.effort[nm.index("motor")]
        elif fn is parse_motor_torque_command_plan_raw:
            assert out[1] == m.effort[nm.index("motor")]
            plan = [n for n in nm if n.startswith("motor/plan/")]
            assert out[2] == tuple(m.effort[nm.index(f"motor/plan/{j}")] for j in range(1, len(plan) + 1))


@SETTINGS
@given(u=floats, plan=st.lists(floats, min_size=1, max_size=4), data=st.data())
def test_a_controllers_plan_command_parses_exactly_or_is_refused_also_mutated(u, plan, data):
    """The controller node's own layout with a plan (the fast path once seen): the command and
    every entry exactly, or MessageError if one is not finite; mutated bytes parse or are refused."""
    raw = serialize_message(T.motor_torque_command(250_000, u, plan))
    for _ in range(2):                   # the second time through the layout the first one built
        out = _check_outcome(parse_motor_torque_command_plan_raw, raw)
        ok = math.isfinite(u) and all(math.isfinite(v) for v in plan)
        assert (out is not None) == ok
        if ok:
            assert out == (250_000, u, tuple(plan))
    raw = bytearray(raw)
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    _check_outcome(parse_motor_torque_command_plan_raw, bytes(raw))


def test_duplicate_names_and_unnormalised_stamps_are_refused_with_their_reason():
    m = T.joint_states(0, [0.0] * 5, 0.0, 0.0)
    m.name = ["motor", "motor"]
    for fn in (parse_joint_states_raw, parse_motor_torque_command_raw):
        try:
            fn(serialize_message(m))
        except T.MessageError as exc:
            assert exc.reason == T.DUPLICATE_NAMES
        else:
            raise AssertionError(fn.__name__)
    m = T.joint_states(0, [0.0] * 5, 0.0, 0.0)
    m.header.stamp.nanosec = 1_000_000_000
    raw = serialize_message(m)
    assert struct.unpack_from("<iI", raw, 4) == (0, 1_000_000_000)
    for fn in PARSERS:
        try:
            fn(raw)
        except T.MessageError as exc:
            assert exc.reason == T.BAD_STAMP
        else:
            raise AssertionError(fn.__name__)


@SETTINGS
@given(m=joint_states(), limit=st.floats(1e-3, 1e6))
def test_profile_values_and_horizon_parse_or_are_refused(m, limit):
    for parse, field in ((T.parse_speed_reference, "w_ref"), (T.parse_load_torque, "T_l")):
        try:
            s, v = checked_profile_value(m, parse, limit, field, "u", "limit")
        except T.MessageError as exc:
            assert exc.reason in T.REASONS
        else:
            assert math.isfinite(v) and abs(v) <= limit and isinstance(s, int)



@SETTINGS
@given(sec=st.integers(-2 ** 31, 2 ** 31 - 1), nanosec=st.integers(0, 2 ** 32 - 1),
       last=st.tuples(*[st.integers(-2 ** 63, 2 ** 63 - 1) | st.integers(-3, 10 ** 12)] * 2))
def test_horizon_parses_or_is_refused(sec, nanosec, last):
    m = horizon_message(0, *last)
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    sync = ProfileSync()
    try:
        sync.on_horizon(m)
    except T.MessageError as exc:
        assert exc.reason in (T.BAD_STAMP, T.OUT_OF_RANGE) and sync.messages == 0 and sync.horizon == -1
    else:
        assert sync.horizon == sec * 1_000_000_000 + nanosec >= 0 and (sync.need_ref, sync.need_tl) == last
        assert all(-1 <= v <= FOREVER_NS for v in last) and nanosec < 1_000_000_000 and sec >= 0

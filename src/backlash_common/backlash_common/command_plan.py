"""The closed-loop plan a command carries (the MPC's ``command_plan``, docs/INTERFACES.md): the
entries ``motor/plan/1`` .. ``motor/plan/M`` of ``motor_torque_command`` (``topics.PLAN_JOINT``),
read from a message's names and efforts or from serialized bytes (the plant's hot path: one
``struct`` call once the layout of a controller's plan length has been seen)."""
from __future__ import annotations

import math

from . import topics as T
from .cdr import CdrTemplate, RawLayout, _fast, _named_raw, decode_joint_state

_PLAN_PREFIX = T.PLAN_JOINT.format("")
#: the RawLayout of the last plan length seen ([layout, M]): a controller's commands keep theirs
_PLAN_LAYOUT = [None, 0]


def plan_entries(names, effort) -> tuple:
    """The closed-loop plan of a command (names, effort of its JointState): the efforts of
    ``motor/plan/1`` .. ``motor/plan/M`` in order, () without; MessageError if the entries are not 1..M,
    or one is not finite."""
    idx = {}
    for i, n in enumerate(names):
        if n.startswith(_PLAN_PREFIX):
            j = n[len(_PLAN_PREFIX):]
            if not j.isdigit() or j != str(int(j)) or int(j) < 1:
                raise T.MessageError(f"{T.MOTOR_TORQUE_COMMAND}: plan joint {n!r}: must be "
                                     f"{T.PLAN_JOINT.format('j')} with j = 1, 2, ...", T.LAYOUT)
            idx[int(j)] = i
    if not idx:
        return ()
    if sorted(idx) != list(range(1, len(idx) + 1)) or len(effort) != len(names):
        raise T.MessageError(f"{T.MOTOR_TORQUE_COMMAND}: plan joints {sorted(idx)}: must be "
                             f"{T.PLAN_JOINT.format(1)} .. {T.PLAN_JOINT.format(len(idx))}, each with an effort",
                             T.LAYOUT)
    return tuple(T.finite(float(effort[idx[j]]), f"{T.MOTOR_TORQUE_COMMAND} {T.PLAN_JOINT.format(j)}")
                 for j in range(1, len(idx) + 1))


def plan_layout(M: int) -> RawLayout:
    """The RawLayout of a controller node's command with a plan of ``M`` entries."""
    t = CdrTemplate(T.motor_torque_command(0, 0.0, (0.0,) * M), [("effort", j) for j in range(M + 1)])
    return RawLayout(t)


def parse_motor_torque_command_plan_raw(raw: bytes):
    """(stamp_ns, T_m, plan) of serialized command bytes: ``plan`` the entries of
    :func:`plan_entries`, () without; MessageError as ``cdr.parse_motor_torque_command_raw``, and
    for a plan that is not one."""
    f = _fast("cmd").parse(raw)
    if f is not None:                  # a controller node's own layout, no plan
        return f[0], T.finite(f[1], f"{T.MOTOR_TORQUE_COMMAND} T_m"), ()
    M = T.MOTOR_TORQUE_COMMAND
    lay = _PLAN_LAYOUT[0]
    if lay is not None:
        f = lay.parse(raw)
        if f is not None:              # the plan layout seen last: one struct call
            plan = f[2:]
            if not math.isfinite(sum(plan)):    # names the entry that is not finite
                plan_entries([T.PLAN_JOINT.format(j + 1) for j in range(len(plan))], plan)
            return f[0], T.finite(f[1], f"{M} T_m"), plan
    s, names, _pos, _vel, eff = decode_joint_state(raw)
    u = T.finite(_named_raw(names, eff, "motor", "effort", M), f"{M} T_m")
    plan = plan_entries(names, eff)
    if plan and _PLAN_LAYOUT[1] != len(plan):
        _PLAN_LAYOUT[:] = [plan_layout(len(plan)), len(plan)]
    return s, u, plan

"""Topic names, QoS and message conversions shared by every node, the offline
simulator and the bag tools (docs/INTERFACES.md), so a recorded ``backlash sim``
run and a run through the nodes carry byte-for-byte the same content.

Per-sample joint signals are stamped ``sensor_msgs/JointState``; the gear's state and events, the
controller's state and the profile horizon have types of their own (``backlash_msgs``); stamps
are the sample time in integer nanoseconds. ROS message packages are imported here; rclpy only
for QoS profiles and subscriptions, lazily.

Names. The nodes publish and subscribe the *relative* names of ``REL`` (``joint_states``, ...), so
``--ros-args -r __ns:=/drive2`` moves a whole stack to ``/drive2/joint_states`` and remaps apply;
``/clock`` and ``/diagnostics`` are global, as in ROS. Wherever names are compared (bags, the
graph) they are resolved names: ``resolve(name, namespace)``, ``names(namespace)``. The module
constants (``JOINT_STATES = "/joint_states"``, ``TYPES``, ...) are the names in the root
namespace, today's absolute names; ``type_of`` and ``qos`` accept a topic's name in any namespace.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from backlash_msgs.msg import ControllerState, GearEvent, GearEvents, GearState
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from .validation import ConfigError

#: Global topics: absolute names, as in ROS, the same for every namespace.
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
GLOBAL = (CLOCK, DIAGNOSTICS)


@dataclass(frozen=True)
class Names:
    """The stack's topic names in one namespace.

    ``REL`` holds the relative names the nodes create their publishers and subscriptions with
    (so that ``--ros-args -r __ns:=/drive2`` and remaps apply); ``names(ns)`` the names resolved in
    ``ns``. ``/clock`` and ``/diagnostics`` are global in every namespace."""

    namespace: str
    JOINT_STATES: str
    GEAR_STATE: str
    GEAR_EVENTS: str
    MOTOR_TORQUE_COMMAND: str
    SPEED_REFERENCE: str
    LOAD_TORQUE: str
    CONTROLLER_STATE: str
    PROFILE_HORIZON: str
    #: with a sensor model: the plant's true state (today's joint_states layout) and the
    #: controller's estimate; the nodes publish them only then (docs/INTERFACES.md)
    GROUND_TRUTH_JOINT_STATES: str
    ESTIMATED_JOINT_STATES: str
    #: the nodes' batches of what they published, for the recorder (record_batch; not recorded)
    RECORD_BATCH: str
    CLOCK: str = CLOCK
    DIAGNOSTICS: str = DIAGNOSTICS

    def recorded(self) -> list:
        """The topics a recorder of this namespace records by default (not /profile_horizon)."""
        return [self.JOINT_STATES, self.GEAR_STATE, self.GEAR_EVENTS, self.MOTOR_TORQUE_COMMAND,
                self.SPEED_REFERENCE, self.LOAD_TORQUE, self.CONTROLLER_STATE, self.DIAGNOSTICS, self.CLOCK,
                self.GROUND_TRUTH_JOINT_STATES, self.ESTIMATED_JOINT_STATES]


#: relative names (docs/INTERFACES.md): what every node publishes and subscribes
REL = Names(namespace="", JOINT_STATES="joint_states", GEAR_STATE="gear_state", GEAR_EVENTS="gear_events",
            MOTOR_TORQUE_COMMAND="motor_torque_command", SPEED_REFERENCE="speed_reference",
            LOAD_TORQUE="load_torque", CONTROLLER_STATE="controller_state", PROFILE_HORIZON="profile_horizon",
            GROUND_TRUTH_JOINT_STATES="ground_truth/joint_states", ESTIMATED_JOINT_STATES="estimated_joint_states",
            RECORD_BATCH="record_batch")

_REL_TYPES = {
    REL.JOINT_STATES: "sensor_msgs/msg/JointState",
    REL.GEAR_STATE: "backlash_msgs/msg/GearState",
    REL.GEAR_EVENTS: "backlash_msgs/msg/GearEvents",
    REL.MOTOR_TORQUE_COMMAND: "sensor_msgs/msg/JointState",
    REL.SPEED_REFERENCE: "sensor_msgs/msg/JointState",
    REL.LOAD_TORQUE: "sensor_msgs/msg/JointState",
    REL.CONTROLLER_STATE: "backlash_msgs/msg/ControllerState",
    REL.PROFILE_HORIZON: "backlash_msgs/msg/ProfileHorizon",
    REL.GROUND_TRUTH_JOINT_STATES: "sensor_msgs/msg/JointState",
    REL.ESTIMATED_JOINT_STATES: "sensor_msgs/msg/JointState",
    REL.RECORD_BATCH: "backlash_msgs/msg/RecordBatch",
    CLOCK: "rosgraph_msgs/msg/Clock",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}


_GROUND_TRUTH = REL.GROUND_TRUTH_JOINT_STATES
#: the per-sample topics: with ``record_batch`` plant and controller hand what they publish on them
#: to the recorder in batches, and the recorder takes them from there (relative names, /clock global)
BATCHED = (REL.JOINT_STATES, REL.GEAR_STATE, REL.GEAR_EVENTS, REL.MOTOR_TORQUE_COMMAND, REL.CONTROLLER_STATE,
           REL.GROUND_TRUTH_JOINT_STATES, REL.ESTIMATED_JOINT_STATES, CLOCK)


def batched(topic: str) -> bool:
    """Whether ``topic`` (any of its names) is one of the per-sample topics of :data:`BATCHED`."""
    return relative_name(topic) in BATCHED


class NamespaceError(ConfigError):
    """Not a valid ROS namespace (a ConfigError: the commands report it in one line, exit 2)."""


_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def validate_namespace(namespace: str, what: str = "namespace") -> str:
    """``namespace`` as an absolute ROS namespace ("" and "/" are the root; "drive2" is "/drive2"),
    or NamespaceError with one line saying what is wrong (``what``: how to name it there)."""
    ns = str(namespace)
    if ns in ("", "/"):
        return "/"
    ns = ns if ns.startswith("/") else "/" + ns
    if ns.endswith("/"):
        raise NamespaceError(f"{what} {namespace!r}: must not end with '/'")
    if "//" in ns:
        raise NamespaceError(f"{what} {namespace!r}: must not contain repeated '/'")
    for tok in ns[1:].split("/"):
        if not _TOKEN.match(tok):
            raise NamespaceError(f"{what} {namespace!r}: {tok!r} is not a valid name token (letters, "
                                 f"digits and '_', not starting with a digit)")
    if len(ns) > 200:
        raise NamespaceError(f"{what} {namespace!r}: longer than 200 characters")
    return ns


def resolve(name: str, namespace: str = "/") -> str:
    """The fully qualified name of topic ``name`` in ``namespace``: relative names are put under
    the namespace (``resolve("joint_states", "/drive2") == "/drive2/joint_states"``), absolute
    (global) names are unchanged (``/clock``). The root namespace gives today's ``/joint_states``."""
    if name.startswith("/"):
        return name
    if not name or name.startswith("~"):
        raise ValueError(f"topic {name!r}: expected a relative or absolute topic name")
    ns = validate_namespace(namespace)
    return (ns if ns == "/" else ns + "/") + name


def names(namespace: str = "/") -> Names:
    """The stack's topic names resolved in ``namespace``."""
    ns = validate_namespace(namespace)
    kw = {f: resolve(getattr(REL, f), ns) for f in Names.__dataclass_fields__ if f != "namespace"}
    return Names(namespace=ns, **kw)


def relative_name(topic: str):
    """The stack's name for ``topic`` (relative, or resolved in any namespace): ``joint_states``
    for ``/drive2/joint_states``, ``/clock`` for ``/clock``; None for a topic not of the stack."""
    if topic in GLOBAL:
        return topic
    base = topic.rsplit("/", 1)[-1]
    if base == "joint_states" and topic.endswith("/" + _GROUND_TRUTH) or topic == _GROUND_TRUTH:
        return _GROUND_TRUTH       # the one relative name of two tokens
    return base if base in _REL_TYPES and base not in GLOBAL else None


def namespace_of(topic: str):
    """The namespace of a resolved stack topic (``/drive2`` for ``/drive2/joint_states``, ``/`` for
    ``/joint_states``); None for global topics and topics not of the stack."""
    rel = relative_name(topic)
    if rel is None or rel in GLOBAL or not topic.startswith("/"):
        return None
    return topic[: -len(rel) - 1] or "/"


def type_of(topic: str):
    """ROS type name of a stack topic given by any of its names (relative, or resolved in any
    namespace); None for other topics."""
    rel = relative_name(topic)
    return None if rel is None else _REL_TYPES[rel]


#: the root namespace: today's absolute names, those of every bag recorded without a namespace
ROOT = names("/")
JOINT_STATES = ROOT.JOINT_STATES
GEAR_STATE = ROOT.GEAR_STATE
GEAR_EVENTS = ROOT.GEAR_EVENTS
MOTOR_TORQUE_COMMAND = ROOT.MOTOR_TORQUE_COMMAND
SPEED_REFERENCE = ROOT.SPEED_REFERENCE
LOAD_TORQUE = ROOT.LOAD_TORQUE
CONTROLLER_STATE = ROOT.CONTROLLER_STATE
PROFILE_HORIZON = ROOT.PROFILE_HORIZON
GROUND_TRUTH_JOINT_STATES = ROOT.GROUND_TRUTH_JOINT_STATES
ESTIMATED_JOINT_STATES = ROOT.ESTIMATED_JOINT_STATES
RECORD_BATCH = ROOT.RECORD_BATCH

#: topic (root namespace) -> ROS type name, for every recorded topic of the stack with ideal
#: sensors (the default); for other namespaces use type_of()
TYPES = {t: type_of(t) for t in (CLOCK, JOINT_STATES, GEAR_STATE, GEAR_EVENTS, MOTOR_TORQUE_COMMAND,
                                   SPEED_REFERENCE, LOAD_TORQUE, CONTROLLER_STATE, DIAGNOSTICS)}
#: the topics a run with a sensor model adds (scenario ``sensors``): the plant's true state and the
#: controller's estimate (joint_states then carries the measured joints only)
SENSED_TYPES = {t: type_of(t) for t in (GROUND_TRUTH_JOINT_STATES, ESTIMATED_JOINT_STATES)}
#: topics published on change with transient-local durability (profiles), root namespace
LATCHED = (SPEED_REFERENCE, LOAD_TORQUE)
_LATCHED_REL = (REL.SPEED_REFERENCE, REL.LOAD_TORQUE, REL.PROFILE_HORIZON)

JOINT_NAMES = ["motor", "load"]
#: the joint names of gear_state and controller_state in bags recorded before backlash_msgs
#: (sensor_msgs/JointState, values as positions; read by the bag tools only)
GEAR_NAMES = ["dtheta", "th_b", "mode", "gear_torque"]
CONTROLLER_STATE_NAMES = ["mode", "fallback", "compute_time"]
#: a gear event's kind as the plant names it -> GearEvent.kind, and back
EVENT_KINDS = {"impact": GearEvent.KIND_IMPACT, "release": GearEvent.KIND_RELEASE}
EVENT_KIND_NAMES = {v: k for k, v in EVENT_KINDS.items()}


#: keep-last depth of the per-sample topics: 5 s at 4 kHz, so that a reader starved of CPU for a
#: while (a recorder on a busy machine) catches up instead of losing samples (about 10 MB)
SAMPLE_DEPTH = 20000
#: keep-last depth of /profile_horizon (only the latest matters)
HORIZON_DEPTH = 10
#: keep-last depth of record_batch (transient-local: a recorder that matches late gets them): 200
#: batches of at most record_batch.MAX_ENTRIES (100) messages, 20,000 messages as SAMPLE_DEPTH; 5 s
#: of a plant's samples at 4 kHz, 10 s at the default 50 ms per batch and a lower rate
RECORD_BATCH_DEPTH = 200


def qos(topic: str):
    """QoS profile for ``topic`` (any of its names): reliable, keep-last SAMPLE_DEPTH (/diagnostics
    1000, profile_horizon HORIZON_DEPTH, record_batch RECORD_BATCH_DEPTH); transient-local for the
    profiles, profile_horizon and record_batch."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    rel = relative_name(topic)
    depth = {DIAGNOSTICS: 1000, REL.PROFILE_HORIZON: HORIZON_DEPTH, REL.RECORD_BATCH: RECORD_BATCH_DEPTH}.get(
        rel, SAMPLE_DEPTH)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if rel in _LATCHED_REL or rel == REL.RECORD_BATCH
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


# ----------------------------------------------------------------- stamps
def stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(t: Time) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


# ------------------------------------------------------------- builders
def joint_states(ns: int, x, T_m: float, T_l: float) -> JointState:
    """``/joint_states`` for plant state ``x = [w_m, w_l, th_m, th_l, th_b]``."""
    m = JointState()
    m.header.stamp = stamp(ns)
    m.name = JOINT_NAMES
    m.position = [float(x[2]), float(x[3])]
    m.velocity = [float(x[0]), float(x[1])]
    m.effort = [float(T_m), float(T_l)]
    return m


def measured_joint_states(ns: int, th_m: float, th_l: float, w_m: float, w_l: float, T_m: float,
                          T_l: float) -> JointState:
    """``joint_states`` with a sensor model: the measured joints only, as a drive's driver publishes
    them. Both encoders: today's layout with the measured values (name ``[motor, load]``, effort
    ``[T_m, T_l]``); a motor encoder alone (``th_l`` NaN): name ``[motor]``, position ``[th_m]``,
    velocity ``[w_m]``, effort ``[T_m]``."""
    m = JointState()
    m.header.stamp = stamp(ns)
    if math.isnan(th_l):
        m.name = JOINT_NAMES[:1]
        m.position, m.velocity, m.effort = [float(th_m)], [float(w_m)], [float(T_m)]
    else:
        m.name = JOINT_NAMES
        m.position = [float(th_m), float(th_l)]
        m.velocity = [float(w_m), float(w_l)]
        m.effort = [float(T_m), float(T_l)]
    return m


def estimated_joint_states(ns: int, joints) -> JointState:
    """``estimated_joint_states``: the controller's estimate at sample ``ns``, ``joints`` = (th_m,
    th_l, w_m, w_l) (``EstimatedController.joints``); name ``[motor, load]``, no effort."""
    m = JointState()
    m.header.stamp = stamp(ns)
    m.name = JOINT_NAMES
    m.position = [float(joints[0]), float(joints[1])]
    m.velocity = [float(joints[2]), float(joints[3])]
    return m


def gear_state(ns: int, dtheta: float, th_b: float, mode_code: int, gear_torque: float) -> GearState:
    """``gear_state``; ``mode_code`` the plant's (0 backlash, +-1 contact on the +-alpha flank)."""
    flank = int(mode_code)
    return GearState(header=Header(stamp=stamp(ns)), mode=1 if flank else 0, flank=flank, dtheta=float(dtheta),
                     th_b=float(th_b), gear_torque=float(gear_torque))


def gear_events(ns: int, events) -> GearEvents:
    """``gear_events``: one GearEvent per backlash_plant.GearEvent of the interval ending at ``ns``."""
    return GearEvents(header=Header(stamp=stamp(ns)), events=[
        GearEvent(time=float(e.time), kind=EVENT_KINDS[e.kind], flank=1 if e.flank > 0 else -1,
                  relative_speed=float(e.relative_speed)) for e in events])


#: the name of entry j (1, 2, ...) of a command's closed-loop plan: the command the controller
#: predicts for the sample j periods after the command's own (docs/INTERFACES.md)
PLAN_JOINT = "motor/plan/{}"


def motor_torque_command(ns: int, T_m: float, plan=()) -> JointState:
    """The command of sample ``ns``: joint ``motor``, effort T_m; with a closed-loop ``plan``
    (u_{k+1}, ...) one more joint per entry, ``motor/plan/1``, ...."""
    m = JointState()
    m.header.stamp = stamp(ns)
    m.name = ["motor"] + [PLAN_JOINT.format(j + 1) for j in range(len(plan))]
    m.effort = [float(T_m)] + [float(u) for u in plan]
    return m


def speed_reference(ns: int, w_ref: float) -> JointState:
    m = JointState()
    m.header.stamp = stamp(ns)
    m.name = ["load"]
    m.velocity = [float(w_ref)]
    return m


def load_torque(ns: int, T_l: float) -> JointState:
    m = JointState()
    m.header.stamp = stamp(ns)
    m.name = ["load"]
    m.effort = [float(T_l)]
    return m


def controller_state(ns: int, mode_code: int, fallback: bool, compute_time: float, u: float = 0.0,
                     delta_u: float = 0.0, period_ns: int = 250_000) -> ControllerState:
    """``controller_state`` of sample ``ns`` (index ``ns // period_ns``): mode code (Fig. 2), fallback,
    compute time [s], the command u_k and du_k = u_k - u_{k-1} [N m]."""
    return ControllerState(header=Header(stamp=stamp(ns)), sample=int(ns) // int(period_ns), mode=int(mode_code),
                           fallback=bool(fallback), u=float(u), delta_u=float(delta_u),
                           compute_time=float(compute_time))


def clock(ns: int) -> Clock:
    return Clock(clock=stamp(ns))


# --------------------------------------------------------------- parsers
#: why a message was refused (MessageError.reason; the nodes count refusals per reason, on /diagnostics)
MALFORMED, LAYOUT, DUPLICATE_NAMES, BAD_STAMP, NON_FINITE, OUT_OF_RANGE = (
    "malformed", "layout", "duplicate_names", "bad_stamp", "non_finite", "out_of_range")
REASONS = (MALFORMED, LAYOUT, DUPLICATE_NAMES, BAD_STAMP, NON_FINITE, OUT_OF_RANGE)


class MessageError(ValueError):
    """A message does not have the layout of its topic (docs/INTERFACES.md). ``reason``: one of
    :data:`REASONS` (malformed bytes, a wrong layout, duplicate joint names, a stamp that is not
    normalised or before 0, a non-finite value, a value out of range)."""

    def __init__(self, text: str = "", reason: str = MALFORMED):
        super().__init__(text)
        self.reason = reason


def check_names(names, topic: str) -> None:
    """MessageError (DUPLICATE_NAMES) if a joint name appears twice: which one counts is undefined."""
    if len(set(names)) != len(names):
        dup = next(n for i, n in enumerate(names) if n in names[:i])
        raise MessageError(f"{topic}: joint name {dup!r} appears more than once (names {list(names)})",
                           DUPLICATE_NAMES)


def checked_stamp(sec: int, nanosec: int, topic: str, nonnegative: bool = True) -> int:
    """``sec * 1e9 + nanosec`` of a normalised stamp (0 <= nanosec < 1e9; with ``nonnegative``
    sec >= 0: sample stamps start at 0), else MessageError (BAD_STAMP)."""
    if not 0 <= nanosec < 1_000_000_000:
        raise MessageError(f"{topic}: stamp nanosec = {nanosec}: must be in [0, 1e9) (not normalised)", BAD_STAMP)
    if nonnegative and sec < 0:
        raise MessageError(f"{topic}: stamp sec = {sec}: must be >= 0 (samples start at t = 0)", BAD_STAMP)
    return sec * 1_000_000_000 + nanosec


def msg_stamp(msg, topic: str, nonnegative: bool = True) -> int:
    """The header stamp of ``msg`` in ns, checked (:func:`checked_stamp`)."""
    st = msg.header.stamp
    return checked_stamp(int(st.sec), int(st.nanosec), topic, nonnegative)


def _named(msg: JointState, name: str, field: str, topic: str) -> float:
    names = list(msg.name)
    values = list(getattr(msg, field))
    check_names(names, topic)
    if name not in names or len(values) != len(names):
        raise MessageError(f"{topic}: expected joint {name!r} with {field} "
                           f"(names {names}, {len(values)} {field} values)", LAYOUT)
    return float(values[names.index(name)])


def finite(value: float, what: str) -> float:
    """``value`` if finite, else MessageError naming ``what``."""
    if not math.isfinite(value):
        raise MessageError(f"{what} = {value!r}: must be finite", NON_FINITE)
    return value


def parse_joint_states(msg: JointState):
    """-> (stamp_ns, w_m, w_l, th_m, th_l); MessageError if malformed or non-finite."""
    vals = (_named(msg, "motor", "velocity", JOINT_STATES), _named(msg, "load", "velocity", JOINT_STATES),
            _named(msg, "motor", "position", JOINT_STATES), _named(msg, "load", "position", JOINT_STATES))
    for v, what in zip(vals, ("w_m", "w_l", "th_m", "th_l")):
        finite(v, f"{JOINT_STATES} {what}")
    return (msg_stamp(msg, JOINT_STATES),) + vals


def parse_motor_torque_command(msg: JointState):
    """-> (stamp_ns, T_m); MessageError if malformed or non-finite."""
    T = finite(_named(msg, "motor", "effort", MOTOR_TORQUE_COMMAND), f"{MOTOR_TORQUE_COMMAND} T_m")
    return msg_stamp(msg, MOTOR_TORQUE_COMMAND), T


def parse_speed_reference(msg: JointState):
    """-> (stamp_ns, w_ref)."""
    w = finite(_named(msg, "load", "velocity", SPEED_REFERENCE), f"{SPEED_REFERENCE} w_ref")
    return msg_stamp(msg, SPEED_REFERENCE, nonnegative=False), w


def parse_load_torque(msg: JointState):
    """-> (stamp_ns, T_l)."""
    T = finite(_named(msg, "load", "effort", LOAD_TORQUE), f"{LOAD_TORQUE} T_l")
    return msg_stamp(msg, LOAD_TORQUE, nonnegative=False), T


def parse_gear_events(msg):
    """-> list of dicts (time, kind, flank, relative_speed) from ``/gear_events`` (a GearEvents, or
    the DiagnosticArray of a bag recorded before backlash_msgs)."""
    out = []
    for e in getattr(msg, "events", ()):
        kind = EVENT_KIND_NAMES.get(int(e.kind))
        if kind is None or int(e.flank) not in (1, -1):
            raise MessageError(f"{GEAR_EVENTS}: event kind = {e.kind}, flank = {e.flank}: kind must be 1 "
                               f"(impact) or 2 (release), flank +1 or -1", OUT_OF_RANGE)
        out.append({"time": finite(float(e.time), f"{GEAR_EVENTS} time"), "kind": kind, "flank": int(e.flank),
                    "relative_speed": finite(float(e.relative_speed), f"{GEAR_EVENTS} relative_speed")})
    for st in getattr(msg, "status", ()):   # old bags: a DiagnosticStatus per event
        kv = {v.key: v.value for v in st.values}
        try:
            out.append({"time": float(kv["time"]), "kind": kv["kind"],
                        "flank": int(kv["flank"]), "relative_speed": float(kv["relative_speed"])})
        except (KeyError, ValueError) as exc:
            raise MessageError(f"{GEAR_EVENTS}: malformed event status {kv}: {exc}") from None
    return out

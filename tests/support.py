"""The shared helpers of the test suite (pytest puts tests/ on sys.path: ``from support import ...``).

- Nodes and runs: one rclpy context per test on its own domain (``Harness``), bounded spinning,
  message collectors, scenario files, run bags against ``backlash sim``, process checks.
- Bags: synthetic stack bags, child processes of the recorder, plain values for comparisons.
- Columnar reading: sim bags of both paper scenarios, a namespaced stack bag and an odd bag
  (big-endian CDR, trailing bytes, other joint orders, resent samples, log times out of order).
- Generated C: the compiler and its strict flags, and an exact (rational) reference of the MPC's
  soft fallback, independent of DAQP and of the generated C.
"""
from __future__ import annotations

import array
import contextlib
import dataclasses
import itertools
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from fractions import Fraction as Fr
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter

from backlash_common import topics as T


# -------------------- nodes and runs

REPO = Path(__file__).resolve().parents[1]

SCENARIOS = REPO / "scenarios"

_counter = [0]


def domain_id() -> int:
    """The worker's domain (conftest: one per xdist worker and run); tests in a worker run one
    after the other and tear everything down, so each test has the domain to itself."""
    return int(os.environ.get("ROS_DOMAIN_ID", "0"))


def params(**kw) -> list:
    return [Parameter(k, value=v) for k, v in kw.items()]


class Harness:
    """A context, an EventsExecutor and the nodes of one test; ``close()`` tears all down."""

    def __init__(self, domain: int | None = None):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id() if domain is None else domain)
        self.executor = EventsExecutor(context=self.ctx)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def client(self, name: str = "test_client"):
        _counter[0] += 1
        return self.add(rclpy.create_node(f"{name}_{_counter[0]}", context=self.ctx))

    def spin_until(self, pred, timeout: float = 10.0) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if pred():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return bool(pred())

    def spin_for(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.executor.spin_once(timeout_sec=0.005)

    def close(self) -> None:
        for n in self.nodes:
            try:
                self.executor.remove_node(n)
            except Exception:   # noqa: BLE001
                pass
            n.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=self.ctx)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Collector:
    """Subscribes a client node to topics; keeps (stamp_ns, msg) lists per topic."""

    def __init__(self, node, topics):
        self.msgs = {t: [] for t in topics}
        self.subs = {}
        for t in topics:
            known = T.type_of(t) is not None or t in T.SENSED_TYPES     # in any namespace
            mtype = _msg_type(T.type_of(t) or "sensor_msgs/msg/JointState")
            qos = T.qos(t) if known else _horizon_qos()
            self.subs[t] = node.create_subscription(mtype, t, self._cb(t), qos)

    def matched(self) -> bool:
        """Every subscription has at least one matched publisher."""
        return all(s.get_publisher_count() >= 1 for s in self.subs.values())

    def _cb(self, topic):
        def cb(msg):
            st = msg.clock if topic == T.CLOCK else msg.header.stamp
            self.msgs[topic].append((T.stamp_ns(st), msg))
        return cb

    def by_stamp(self, topic) -> dict:
        return {s: m for s, m in self.msgs[topic]}

    def count(self, topic) -> int:
        return len(self.msgs[topic])

    def distinct(self, topic) -> int:
        """Number of distinct stamps (the plant resends sample 0 until the first command)."""
        return len({s for s, _ in self.msgs[topic]})


def _horizon_qos():
    from backlash_common.profile_sync import horizon_qos
    return horizon_qos()


def _msg_type(name: str):
    pkg, _, cls = name.split("/")
    mod = __import__(f"{pkg}.msg", fromlist=[cls])
    return getattr(mod, cls)


def write_scenario(path: Path, name="short", duration=0.05, reference=None, load=None, initial=None) -> Path:
    """A small scenario YAML: by default a reference step and a load step within 50 ms."""
    import yaml
    data = {"name": name, "duration": duration,
            "initial": initial or {"type": "rest"},
            "reference": reference or [{"t": 0.0, "value": 20.0}, {"t": 0.02, "value": -20.0}],
            "load_torque": load or [{"t": 0.0, "value": 0.0}, {"t": 0.035, "value": -2.0}]}
    path.write_text(yaml.safe_dump(data))
    return path

# ----------------------------------------------------------------------------- bags of runs
def read_bag(path, namespace: str = "/"):
    """(states, gear, commands, controller states) by stamp, of the stack recorded under
    ``namespace``, read with rosbags, an independent reader."""
    from rosbags.rosbag2 import Reader
    ts = typestore()
    js, gs, cmd, cs = {}, {}, {}, {}
    N = T.names(namespace)
    by_topic = {N.JOINT_STATES: js, N.GEAR_STATE: gs, N.MOTOR_TORQUE_COMMAND: cmd, N.CONTROLLER_STATE: cs}
    with Reader(path) as r:
        for conn, _t, raw in r.messages():
            if conn.topic not in by_topic:
                continue
            m = ts.deserialize_cdr(raw, conn.msgtype)
            s = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            by_topic[conn.topic].setdefault(s, []).append(m)
    return js, gs, cmd, cs


def read_sensed(path, namespace: str = "/"):
    """(measured joint_states, ground_truth/joint_states, estimated_joint_states) by stamp, read
    with rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    N = T.names(namespace)
    out = {N.JOINT_STATES: {}, N.GROUND_TRUTH_JOINT_STATES: {}, N.ESTIMATED_JOINT_STATES: {}}
    with Reader(path) as r:
        for conn, _t, raw in r.messages():
            if conn.topic in out:
                m = ts.deserialize_cdr(raw, conn.msgtype)
                out[conn.topic].setdefault(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, []).append(m)
    return out[N.JOINT_STATES], out[N.GROUND_TRUTH_JOINT_STATES], out[N.ESTIMATED_JOINT_STATES]


def assert_bag_equals_sim(bag, res, atol=1e-9, namespace: str = "/"):
    """The bag of a lockstep run (its stack under ``namespace``) holds, at every sample, the
    states, gear states, torques and controller modes of the offline run ``res``: the computed
    commands (``res.T_cmd``) on motor_torque_command, the applied torques (``res.T_m``, the command
    of N samples before with a control delay N) in the joint_states effort. With a sensor model
    the states are ground_truth/joint_states', and joint_states holds ``res.measured``,
    estimated_joint_states ``res.estimated_joints``."""
    import numpy as np
    js, gs, cmd, cs = read_bag(bag, namespace)
    if res.measured is not None:
        meas, js, est = read_sensed(bag, namespace)
        n = len(res.T_m)
        pns = res.scenario.period_ns
        assert sorted(meas) == sorted(js) and sorted(est) == [k * pns for k in range(n)]
        load = res.scenario.sensors.measures_load
        Y = np.array([list(meas[s][0].position) + list(meas[s][0].velocity) for s in sorted(meas)])
        np.testing.assert_allclose(Y, res.measured if load else res.measured[:, [0, 2]], rtol=0, atol=atol)
        Em = np.array([list(meas[s][0].effort) for s in sorted(meas)])
        np.testing.assert_allclose(Em[1:, 0], res.T_m, rtol=0, atol=atol)
        assert Em.shape[1] == (2 if load else 1)
        EJ = np.array([list(est[s][0].position) + list(est[s][0].velocity) for s in sorted(est)])
        np.testing.assert_allclose(EJ, res.estimated_joints, rtol=0, atol=atol)
    n = len(res.T_m)
    pns = res.scenario.period_ns
    assert sorted(js) == [k * pns for k in range(n + 1)], "missing or extra samples"
    assert sorted(cmd) == [k * pns for k in range(n)]
    X = np.array([[js[s][0].velocity[0], js[s][0].velocity[1], js[s][0].position[0], js[s][0].position[1],
                   gs[s][0].th_b] for s in sorted(js)])
    U = np.array([cmd[s][0].effort[0] for s in sorted(cmd)])
    E = np.array([js[s][0].effort for s in sorted(js)])
    np.testing.assert_allclose(X, res.x, rtol=0, atol=atol)
    T_cmd = res.T_cmd if res.T_cmd is not None else res.T_m
    np.testing.assert_allclose(U, T_cmd, rtol=0, atol=atol)
    np.testing.assert_allclose(E[1:, 0], res.T_m, rtol=0, atol=atol)
    np.testing.assert_allclose(E[1:, 1], res.T_l[:-1], rtol=0, atol=atol)
    np.testing.assert_array_equal([cs[s][0].mode for s in sorted(cs)], res.ctrl_mode)
    np.testing.assert_array_equal([cs[s][0].sample for s in sorted(cs)], np.arange(n))
    np.testing.assert_allclose([cs[s][0].u for s in sorted(cs)], T_cmd, rtol=0, atol=atol)
    np.testing.assert_allclose([cs[s][0].delta_u for s in sorted(cs)], np.diff(T_cmd, prepend=res.u_init),
                               rtol=0, atol=atol)
    # duplicates (resent samples) would have to be identical
    for d in (js, cmd):
        for s, ms in d.items():
            assert all(list(m.effort) == list(ms[0].effort) for m in ms), s

# ----------------------------------------------------------------------------- processes
def stack_processes(marker: str | None = None) -> list[tuple[int, str]]:
    """(pid, cmdline) of running processes that are nodes of this stack (optionally whose
    environment or command line holds ``marker``)."""
    out = []
    mods = ("backlash_plant.plant_node", "backlash_pi.pi_node", "backlash_mpc.mpc_node",
            "backlash_tools.profile_node", "backlash_tools.recorder_node")
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if not any(m in cmd for m in mods):
            continue
        if marker is not None:
            try:
                env = (d / "environ").read_bytes()
            except OSError:
                continue
            if marker.encode() not in env and marker not in cmd:
                continue
        out.append((int(d.name), cmd))
    return out


def run_cli(args, env=None, timeout=180.0, **kw) -> subprocess.CompletedProcess:
    """``backlash ...`` as a subprocess in its own session; killed (group) if it overruns."""
    p = subprocess.Popen([sys.executable, "-m", "backlash_tools.cli"] + list(args), env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, **kw)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        raise AssertionError(f"backlash {' '.join(map(str, args))} overran {timeout} s:\n{err.decode()[-3000:]}")
    return subprocess.CompletedProcess(p.args, p.returncode, out.decode(), err.decode())


def marked_env(marker: str) -> dict:
    env = dict(os.environ)
    env["BACKLASH_TEST_MARKER"] = marker
    return env


# -------------------- bags

PY = sys.executable


@contextlib.contextmanager
def ros_context():
    """A fresh rclpy Context on this test run's domain, shut down at exit."""
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)


def events_executor(ctx):
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=ctx)


def spin_until(executor, cond, timeout: float, step: float = 0.02) -> bool:
    """Spin ``executor`` (bounded) until ``cond()``; returns cond()."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return bool(cond())
        executor.spin_once(timeout_sec=step)
    return True


def spin_for(executor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=min(0.02, max(0.0, deadline - time.monotonic())))


def plain(v):
    """rclpy or rosbags message -> nested dicts/lists of Python values, for equality checks."""
    if hasattr(v, "get_fields_and_field_types"):
        return {f: plain(getattr(v, f)) for f in v.get_fields_and_field_types()}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)
                if f.name != "__msgtype__" and not f.name.isupper()}  # rosbags: constants
    if isinstance(v, (bytes, bytearray)):
        return v[0] if len(v) == 1 else list(v)  # rclpy byte -> b'\x00', rosbags -> int
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple, array.array, np.ndarray)):
        return [plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


class _Event:
    def __init__(self, t, kind, flank, speed):
        self.time, self.kind, self.flank, self.relative_speed = t, kind, flank, speed


def diagnostics_msg(ns: int, node: str, extra: dict):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    m = DiagnosticArray()
    m.header.stamp = T.stamp(ns)
    st = DiagnosticStatus(level=DiagnosticStatus.WARN, name=node, message="summary",
                          hardware_id="backlash")
    st.values = [KeyValue(key=k, value=str(v)) for k, v in extra.items()]
    m.status = [st]
    return m


def stack_messages(n: int = 2000, period_ns: int = 250_000):
    """Messages of every stack topic for ``n`` samples: list of (topic, log_time_ns, msg)."""
    out = []
    for k in range(n):
        ns = k * period_ns
        x = [0.01 * k, -0.02 * k, 1e-3 * k, 2e-3 * k, ((k % 7) - 3) * 1e-3]
        out.append((T.CLOCK, ns, T.clock(ns)))
        if k == 0 or k == n // 3:
            out.append((T.SPEED_REFERENCE, ns, T.speed_reference(ns, -100.0 if k == 0 else 100.0)))
        if k == 0 or k == (2 * n) // 3:
            out.append((T.LOAD_TORQUE, ns, T.load_torque(ns, 0.0 if k == 0 else -9.0)))
        out.append((T.JOINT_STATES, ns, T.joint_states(ns, x, 0.1 * (k % 10), -9.0 * (k > n // 2))))
        out.append((T.GEAR_STATE, ns, T.gear_state(ns, x[2] - x[3], x[4], (k % 3) - 1, 0.5 * k)))
        out.append((T.MOTOR_TORQUE_COMMAND, ns, T.motor_torque_command(ns, 0.25 * (k % 40) - 5)))
        out.append((T.CONTROLLER_STATE, ns, T.controller_state(ns, (k % 5) - 2, k % 11 == 0, 1e-5 * (k % 13),
                                                               0.25 * (k % 40) - 5, 0.25 if k % 40 else -9.75,
                                                               period_ns)))
        if k % 100 == 50:
            out.append((T.GEAR_EVENTS, ns, T.gear_events(ns, [
                _Event(ns * 1e-9 - 1e-5, "impact", +1, 1.25 + k), _Event(ns * 1e-9, "release", -1, 0.0)])))
        if k % 500 == 499:  # two nodes with different keys, alternating
            plant = (k // 500) % 2 == 0
            out.append((T.DIAGNOSTICS, ns, diagnostics_msg(
                ns, "plant" if plant else "mpc",
                {"steps": k, "late": k // 100} if plant else {"fallbacks": 3})))
    return out


def write_stack_bag(path, n: int = 2000, **kw):
    """A bag of :func:`stack_messages` written with BagWriter; returns the messages."""
    from backlash_tools.bag import BagWriter
    msgs = stack_messages(n)
    with BagWriter(path, **kw) as w:
        for topic, typ in T.TYPES.items():
            w.add_topic(topic, typ, T.qos(topic))
        for topic, ns, msg in msgs:
            w.write_msg(topic, msg, ns)
    return msgs


def by_topic(items):
    """[(topic, t, msg)] -> {topic: [(t, plain(msg))]} (order within a topic kept)."""
    out = {}
    for topic, t, msg in items:
        out.setdefault(topic, []).append((t, plain(msg)))
    return out


def child_env(**extra):
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.update({k: str(v) for k, v in extra.items()})
    return env


def start(cmd, **kw):
    """Popen in its own process group (so the whole group can be killed)."""
    return subprocess.Popen(cmd, env=kw.pop("env", child_env()), start_new_session=True,
                            stdout=kw.pop("stdout", subprocess.PIPE),
                            stderr=kw.pop("stderr", subprocess.PIPE), text=True, **kw)


def stop(proc, timeout: float = 5.0):
    """Wait for ``proc``; kill its group if it is still running after ``timeout``."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate(timeout=5)
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


# -------------------- generated C

STRICT = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


def compiler() -> str:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler on PATH")
    return cc


def _solve(M, r):
    n = len(M)
    A = [row[:] + [rv] for row, rv in zip(M, r)]
    for i in range(n):
        piv = next((k for k in range(i, n) if A[k][i] != 0), None)
        if piv is None:
            return None
        A[i], A[piv] = A[piv], A[i]
        for k in range(i + 1, n):
            t = A[k][i] / A[i][i]
            if t:
                A[k] = [a - t * b for a, b in zip(A[k], A[i])]
    x = [Fr(0)] * n
    for i in range(n - 1, -1, -1):
        x[i] = (A[i][n] - sum(A[i][j] * x[j] for j in range(i + 1, n))) / A[i][i]
    return x


def _fr(a):
    return [[Fr(v) for v in row] for row in np.atleast_2d(np.asarray(a, dtype=float)).tolist()]


def kkt_point(P, f, A, b, rows):
    """Exact optimum of min 1/2 z'Pz + f'z s.t. A z <= b if a subset of ``rows`` is an optimal
    active set (exactly feasible, multipliers >= 0), else None."""
    P, A = _fr(P), _fr(A)
    f = [Fr(v) for v in np.asarray(f, dtype=float).tolist()]
    b = [Fr(v) for v in np.asarray(b, dtype=float).tolist()]
    n, m = len(f), len(b)
    for k in range(n + 1):
        for S in itertools.combinations(rows, k):
            d = n + k
            M = [[P[i][j] if j < n else A[S[j - n]][i] for j in range(d)] if i < n else
                 [A[S[i - n]][j] if j < n else Fr(0) for j in range(d)] for i in range(d)]
            sol = _solve(M, [-v for v in f] + [b[s] for s in S])
            if sol is None:
                continue
            z, lam = sol[:n], sol[n:]
            if all(v >= 0 for v in lam) and all(
                    sum(A[i][j] * z[j] for j in range(n)) <= b[i] for i in range(m)):
                return z
    return None


def relaxed_problem(qp, x, stage):
    """(P, f, A, b) of fallback stage 2 or 3 at x, as solvers.SoftFallback builds them."""
    q = qp.F @ x + qp.q0
    h = qp.W + qp.S @ x
    lam = np.linalg.eigvalsh(qp.H)
    P = np.zeros((3, 3))
    P[:2, :2] = qp.H
    P[2, 2] = max(float(lam.min()), 1e-9 * float(lam.max()))
    grad = float(lam.max()) * qp.du_max * 2.0 * math.sqrt(qp.n_z) + float(np.abs(q).sum())
    f = np.r_[q, 1e3 * grad + 1.0]
    mask = qp.soft if stage == 2 else np.array([not lab.startswith("du[") for lab in qp.labels])
    A = np.vstack([np.column_stack([qp.G, -mask.astype(float)]), [0.0, 0.0, -1.0]])
    return P, f, A, np.r_[h, 0.0]


def float_guesses(fallback, x) -> dict:
    """DAQP's solutions of stages 2 and 3 (SoftFallback's own models) at x."""
    out = {}
    for stage, model in zip((2, 3), fallback._relaxed):
        P, f, A, b = relaxed_problem(fallback.qp, x, stage)
        model.update(f=f, bupper=b)
        z, _, flag, _ = model.solve()
        if flag >= 1:
            out[stage] = np.asarray(z, dtype=float)
    return out


def exact_fallback(qp, x, guesses) -> tuple:
    """(stage, exact Delta u_k) of the soft fallback at x; (None, None) if not certified."""
    q = qp.F @ x + qp.q0
    h = qp.W + qp.S @ x
    z = kkt_point(qp.H, q, qp.G, h, range(len(h)))
    if z is not None:
        return 1, float(z[0])
    for stage in (2, 3):
        g = guesses.get(stage)
        if g is None:
            continue
        P, f, A, b = relaxed_problem(qp, x, stage)
        near = [i for i in range(len(b))
                if A[i] @ g - b[i] >= -1e-6 * (1.0 + abs(b[i]) + float(np.abs(A[i] * g).sum()))]
        z = kkt_point(P, f, A, b, near)
        return (stage, float(z[0])) if z is not None else (None, None)
    return None, None


# -------------------- bags for the columnar reading

REPO = Path(__file__).resolve().parents[1]

SIM_CASES = [(sc, ctrl, delay) for sc in ("paper_fig3", "paper_fig3_steady") for ctrl in ("mpc", "pi")
             for delay in (0, 2)]

_STORE = []


def typestore():
    """rosbags' Jazzy type store with backlash_msgs registered from its installed definitions."""
    if not _STORE:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        from backlash_tools.bag.schema import message_definition
        store = get_typestore(Stores.ROS2_JAZZY)
        for name in ("GearState", "GearEvent", "GearEvents", "ControllerState", "ProfileHorizon", "RecordBatch"):
            store.register(get_types_from_msg(message_definition(f"backlash_msgs/msg/{name}"),
                                              f"backlash_msgs/msg/{name}"))
        _STORE.append(store)
    return _STORE[0]


def rclpy_cdr(msg) -> bytes:
    """rclpy's CDR of ``msg`` cut to its exact length (as BagWriter.write_msg writes it)."""
    from rclpy.serialization import serialize_message
    from backlash_tools.bag import cdr_length
    data = serialize_message(msg)
    n = cdr_length(msg)
    return data[:n] if n is not None else data


def canonical(data: bytes, type_name: str, little_endian: bool = True) -> bytes:
    """``data`` decoded and serialized again by rosbags (an independent serializer; zero padding)."""
    ts = typestore()
    return bytes(ts.serialize_cdr(ts.deserialize_cdr(bytes(data), type_name), type_name,
                                  little_endian=little_endian))


def measured_sample(res, k: int) -> tuple:
    """Sample k of an offline run with a sensor model as a controller node takes it: the measured
    (th_m, th_l, w_m, w_l) and joint_states' effort, the torques that acted over [t_{k-1}, t_k]
    (sample 0: u_init and T_l(0))."""
    y = res.measured[k]
    T_m = res.u_init if k == 0 else res.T_m[k - 1]
    T_l = res.T_l[0] if k == 0 else res.T_l[k - 1]
    return y[0], y[1], y[2], y[3], T_m, T_l


def sim_result(scenario: str, controller: str, delay: int):
    from backlash_common.scenario import load_scenario
    from backlash_tools.sim import simulate
    sc = load_scenario(REPO / "scenarios" / f"{scenario}.yaml")
    return simulate(sc, controller, control_delay=delay)


def write_sim_bags(base: Path) -> dict:
    """{(scenario, controller, delay): bag} written by backlash sim's writer."""
    from backlash_tools.recording import write_sim_bag
    out = {}
    for case in SIM_CASES:
        bag = base / "-".join(map(str, case))
        write_sim_bag(sim_result(*case), bag)
        out[case] = bag
    return out


def write_namespaced_bag(path: Path, namespace: str = "/drive2", n: int = 900):
    """The stack messages of support.stack_messages under ``namespace`` (/clock, /diagnostics global)."""
    from backlash_tools.bag import BagWriter
    msgs = [(T.resolve(t.lstrip("/"), namespace) if t not in T.GLOBAL else t, ns, m)
            for t, ns, m in stack_messages(n)]
    with BagWriter(path) as w:
        for topic, typ in T.TYPES.items():
            name = topic if topic in T.GLOBAL else T.resolve(topic.lstrip("/"), namespace)
            w.add_topic(name, typ, T.qos(topic))
        for topic, ns, msg in msgs:
            w.write_msg(topic, msg, ns)
    return msgs


def odd_messages(n: int = 900, seed: int = 3):
    """(topic, log_time, CDR bytes) of an irregular stack recording (see the module doc)."""
    rnd = random.Random(seed)
    out = []
    for topic, ns, msg in stack_messages(n):
        k = ns // 250_000
        typ = T.TYPES[topic]
        if 300 <= k < 306 and topic in (T.JOINT_STATES, T.GEAR_STATE, T.CONTROLLER_STATE):
            continue                                         # samples missing (wall clock)
        data = rclpy_cdr(msg)
        if topic == T.JOINT_STATES:
            if k % 97 == 5:
                data = canonical(data, typ, little_endian=False)
            elif k % 89 == 7:                                # the joints in the other order
                msg.name = ["load", "motor"]
                msg.position, msg.velocity, msg.effort = (list(reversed(a)) for a in
                                                          (msg.position, msg.velocity, msg.effort))
                data = rclpy_cdr(msg)
            elif 100 <= k < 110:                             # a third joint
                msg.name = ["motor", "load", "extra"]
                msg.position = list(msg.position) + [1.0]
                msg.velocity = list(msg.velocity) + [2.0]
                msg.effort = list(msg.effort) + [3.0]
                data = rclpy_cdr(msg)
            elif k % 53 == 11:
                msg.header.frame_id = "base,\"link\""       # quoted in CSV
                data = rclpy_cdr(msg)
        elif topic in (T.GEAR_STATE, T.MOTOR_TORQUE_COMMAND) and k % 13 == 0:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg)                    # with rclpy's trailing bytes
        elif topic == T.GEAR_EVENTS and k % 200 == 50:
            data = canonical(data, typ, little_endian=False)
        log = ns + rnd.choice([0, 0, 0, 130_000, -90_000]) if ns > 1_000_000 else ns
        out.append((topic, log, data))
    js0 = next(m for t, ns, m in stack_messages(1) if t == T.JOINT_STATES)
    out.append((T.JOINT_STATES, 50_000_000, rclpy_cdr(js0)))          # sample 0 resent
    js0.effort = [7.0, -1.0]
    out.append((T.JOINT_STATES, 60_000_000, rclpy_cdr(js0)))          # ... and changed
    return out


def write_odd_bag(path: Path, n: int = 900, **kw):
    from backlash_tools.bag import BagWriter
    msgs = odd_messages(n)
    with BagWriter(path, **kw) as w:
        for topic, typ in T.TYPES.items():
            w.add_topic(topic, typ, T.qos(topic))
        for topic, log, data in msgs:
            w.write(topic, data, log)
    return msgs


def popen_run(args, marker):
    """``backlash run ARGS`` as a child in its own session (marked: ``stack_processes(marker)``
    finds its nodes), stdout and stderr piped."""
    import subprocess
    import sys
    return subprocess.Popen([sys.executable, "-m", "backlash_tools.cli", "run"] + list(args), env=marked_env(marker),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def reap(p, timeout=60):
    """(exit status, stdout, stderr) of a :func:`popen_run` child; its session is killed and the
    test fails if it has not ended within ``timeout`` s."""
    import os
    import signal
    import subprocess
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        raise AssertionError("backlash run did not end: " + err.decode()[-3000:])
    return p.returncode, out.decode(), err.decode()

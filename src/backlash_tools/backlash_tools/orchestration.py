"""Process orchestration for ``backlash run``: node processes and their process groups, clean-up,
waits on the ROS graph, and the Fast DDS profile of a run. Nothing here knows the stack's nodes
(that is ``launch.py``).

Every child runs in its own session (process group) and gets SIGTERM if this process dies
(PR_SET_PDEATHSIG); :meth:`Orchestra.close` stops every group (SIGINT, then SIGKILL after a grace
period) and reaps it: no child outlives the run.

Managed nodes are driven through the standard lifecycle services (:meth:`Graph.get_states`,
:meth:`Graph.transition`: lifecycle_msgs/srv/GetState and ChangeState), every call bounded by the
run's deadline and abandoned when a child exits.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from backlash_common.validation import ConfigError

STOP_WAIT = 5.0           # s a child gets to exit after SIGINT before SIGKILL
LAST_STOP_WAIT = 20.0     # s for the children stopped last (the recorder closing its bag)


class RunError(RuntimeError):
    """The run failed (exit status 1)."""


# ------------------------------------------------------------------------- Fast DDS profile
#: Fast DDS profile for the run's processes (unless FASTRTPS_DEFAULT_PROFILES_FILE is set):
#: reliable writers heartbeat every 50 ms instead of 3 s, so that a sample a busy reader lost
#: (a full shared-memory port queue when the two cores are oversubscribed) is repaired at once,
#: and a late-joining transient-local reader gets its history quickly. NACKs are ignored for 5 ms
#: after a sample was sent (``nackSupressionDuration``): with Fast DDS's default 0 every sample
#: re-arms that timer and so wakes the participant's event thread, measured 1.2-1.7 wakes and
#: 7-19 us of CPU per 4 kHz period per process (0.10-0.15 wakes and 1.2-1.9 us with 5 ms). A lost
#: sample is still repaired, at the next heartbeat.
FASTDDS_PROFILES = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="backlash_writer" is_default_profile="true">
    <times>
      <initialHeartbeatDelay><sec>0</sec><nanosec>1000000</nanosec></initialHeartbeatDelay>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      <nackResponseDelay><sec>0</sec><nanosec>1000000</nanosec></nackResponseDelay>
      <nackSupressionDuration><sec>0</sec><nanosec>5000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
  <data_reader profile_name="backlash_reader" is_default_profile="true">
    <times>
      <heartbeatResponseDelay><sec>0</sec><nanosec>1000000</nanosec></heartbeatResponseDelay>
    </times>
  </data_reader>
</profiles>
"""


def use_fastdds_profile(env: dict, folder: Path) -> None:
    """Point ``env`` at :data:`FASTDDS_PROFILES` (written into ``folder``) unless it names one."""
    if not env.get("FASTRTPS_DEFAULT_PROFILES_FILE"):
        xml = Path(folder) / "fastdds_profiles.xml"
        xml.write_text(FASTDDS_PROFILES)
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(xml)


def node_env(domain_id=None) -> tuple[dict, int]:
    """The environment of the children: this one, with ``ROS_DOMAIN_ID`` (``domain_id``, else the
    environment's, else 0), localhost discovery and single-threaded BLAS unless set."""
    env = dict(os.environ)
    if domain_id is None:
        domain_id = int(env.get("ROS_DOMAIN_ID", "0") or 0)
    if not 0 <= domain_id <= 232:
        raise ConfigError(f"--domain-id {domain_id}: must be in 0..232")
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(v, "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env, domain_id


# ------------------------------------------------------------------------- processes
#: Child launcher: ask for SIGTERM when the parent dies (PR_SET_PDEATHSIG survives exec), give up
#: if the parent is already gone, then exec the node. (Not a preexec_fn: this process has DDS
#: threads once the graph watcher exists, and preexec_fn is unsafe with threads.)
_LAUNCH = ("import ctypes, os, signal, sys\n"
           "try:\n    ctypes.CDLL('libc.so.6').prctl(1, signal.SIGTERM)\nexcept OSError:\n    pass\n"
           "if os.getppid() != int(sys.argv[1]):\n    sys.exit(143)\n"
           "if int(sys.argv[2]):\n    os.nice(int(sys.argv[2]))\n"
           "os.execv(sys.executable, [sys.executable] + sys.argv[3:])\n")


class Child:
    """One child process in its own session, its output in ``log_dir/<name>.log``."""

    def __init__(self, name: str, argv: list, env: dict, log_dir: Path, nice: int = 0):
        self.name = name
        self.argv = argv
        self.out_path = log_dir / f"{name}.log"
        self._out = open(self.out_path, "wb")
        launch = [sys.executable, "-c", _LAUNCH, str(os.getpid()), str(int(nice))] + argv[1:]
        self.proc = subprocess.Popen(launch, env=env, stdin=subprocess.DEVNULL, stdout=self._out,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self.pgid = self.proc.pid      # start_new_session: pgid == pid

    def poll(self):
        return self.proc.poll()

    def signal(self, sig) -> None:
        try:
            os.killpg(self.pgid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def wait(self, timeout: float):
        try:
            return self.proc.wait(timeout=max(0.0, timeout))
        except subprocess.TimeoutExpired:
            return None

    def stop(self, wait: float = STOP_WAIT):
        """SIGINT, wait, then SIGKILL the whole group; always reaps the process."""
        if self.proc.poll() is None:
            self.signal(signal.SIGINT)
            if self.wait(wait) is None:
                self.signal(signal.SIGKILL)
                self.proc.wait()
        # the group may hold strays even when the leader is gone
        self.signal(signal.SIGKILL)
        self._out.close()
        return self.proc.returncode

    def set_fifo(self, priority: int) -> bool:
        """SCHED_FIFO ``priority`` for the process (called right after the start, so that the
        threads it creates inherit it); False if the OS refuses."""
        try:
            os.sched_setscheduler(self.proc.pid, os.SCHED_FIFO, os.sched_param(priority))
            return True
        except (AttributeError, OSError):
            return False

    def pin(self, cpu: int):
        """Pin the process to ``cpu`` if this process may run there (else leave it); the CPUs it
        may run on afterwards, as the OS says (None: unknown, e.g. it has exited)."""
        try:
            if cpu in os.sched_getaffinity(0):
                os.sched_setaffinity(self.proc.pid, {cpu})
            return sorted(os.sched_getaffinity(self.proc.pid))
        except (AttributeError, OSError):
            return None

    def stats(self):
        """The node's final ``stats {json}`` log line (plant and controllers), or None."""
        try:
            text = self.out_path.read_text(errors="replace")
        except OSError:
            return None
        i = text.rfind("]: stats {")
        if i < 0:
            return None
        line = text[i + len("]: stats "):].split("\n", 1)[0]
        try:
            return json.loads(line)
        except ValueError:
            return None

    def log_line(self, marker: str):
        """The text after ``marker`` on the last line of the child's log holding it, or None."""
        try:
            text = self.out_path.read_text(errors="replace")
        except OSError:
            return None
        i = text.rfind(marker)
        return None if i < 0 else text[i + len(marker):].split("\n", 1)[0].strip()

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.out_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + ln for ln in lines[-n:])


def ros_args(params: dict, remaps: dict | None = None) -> list:
    """``--ros-args -p name:=value ... -r from:=to ...`` (bools and floats as ROS parses them)."""
    out = ["--ros-args"]
    for k, v in params.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, float):
            v = repr(v)
        out += ["-p", f"{k}:={v}"]
    for k, v in (remaps or {}).items():
        out += ["-r", f"{k}:={v}"]
    return out


class Orchestra:
    """The processes of one run; ``close()`` stops and reaps every one of them."""

    def __init__(self, env: dict, log_dir: Path):
        self.env = env
        self.log_dir = log_dir
        self.children: dict[str, Child] = {}

    def start(self, name: str, module: str, params: dict, extra: list | None = None, nice: int = 0,
              remaps: dict | None = None) -> Child:
        """``python -m module *extra --ros-args -p ... -r ...`` as the child ``name``."""
        argv = [sys.executable, "-m", module] + list(extra or []) + ros_args(params, remaps)
        c = Child(name, argv, self.env, self.log_dir, nice)
        self.children[name] = c
        return c

    def start_argv(self, name: str, argv: list, nice: int = 0) -> Child:
        """Any command (``argv[0]`` a Python interpreter: the launcher re-executes it) as the child
        ``name``, with the run's environment, process group and clean-up."""
        c = Child(name, list(argv), self.env, self.log_dir, nice)
        self.children[name] = c
        return c

    def check_alive(self, except_: tuple = ()) -> None:
        for name, c in self.children.items():
            if name in except_:
                continue
            rc = c.poll()
            if rc is not None:
                raise RunError(f"{name} exited with status {rc} before the end of the run:\n{c.tail()}")

    def close(self, first: tuple = (), last: tuple = (), grace: float = 0.0) -> dict:
        """Stop the children: ``first`` (in order), then the rest, then ``last`` after ``grace``."""
        rcs = {}
        order = [n for n in first if n in self.children]
        order += [n for n in self.children if n not in order and n not in last]
        for n in order:
            self.children[n].signal(signal.SIGINT)
        for n in order:
            rcs[n] = self.children[n].stop()
        tail = [n for n in last if n in self.children]
        if tail and grace > 0:
            time.sleep(grace)
        for n in tail:
            rcs[n] = self.children[n].stop(LAST_STOP_WAIT)
        return rcs


# ------------------------------------------------------------------------- graph
#: s to wait for a lifecycle service's answer before asking again (or asking the node's state)
RETRY = 2.0
#: s a lifecycle service may stay unmatched before its client is made anew (matching takes well
#: under a second here, also under load)
REMATCH = 10.0
#: transition -> (the state it starts from, the state it ends in)
TRANSITIONS = {"configure": ("unconfigured", "inactive"), "activate": ("inactive", "active"),
               "deactivate": ("active", "inactive"), "cleanup": ("inactive", "unconfigured")}


class Graph:
    """A short-lived rclpy node of this process (in ``namespace``), only to watch the ROS graph
    at start-up. Give it resolved topic names."""

    def __init__(self, domain_id: int, namespace: str = "/"):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self._rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("backlash_run", namespace=namespace, context=self.ctx,
                                      start_parameter_services=False, enable_rosout=False)
        # service responses only (a few calls per run): the plain executor is fine here
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._clients = {}
        self.rematches = 0              # clients made anew by _ready
        self._as_is = []                # clients used without the middleware's readiness (_ready)

    def _client(self, srv_type, name: str):
        key = (srv_type.__name__, name)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, name)
        return self._clients[key]

    def _ready(self, clients: dict, nodes: dict, service: str, orchestra, deadline: float) -> None:
        """Wait until every client of ``clients`` has matched its service; a client that has not
        within :data:`REMATCH` s is replaced in ``clients`` by a new one (new endpoints, announced
        afresh). A client is used without the middleware's readiness once the graph shows the
        node's own request reader and reply writer and either other endpoints on the same service
        (of a node of that name left in a process that lives on, seen in the test suite: request
        readers 3 against reply writers 2; the check wants as many of each in the whole graph, so
        it stays false for good) or REMATCH s gone by; the callers resend a request until it is
        answered. Such a client is not waited for again."""
        for k in list(clients):
            since = time.monotonic()
            while clients[k] not in self._as_is and not clients[k].service_is_ready():
                orchestra.check_alive()
                now = time.monotonic()
                if now > deadline:
                    # what the graph shows tells a server that never came from endpoints that never matched
                    raise RunError(f"timed out waiting for the lifecycle service {nodes[k]}/{service} "
                                   f"({self._seen(nodes[k], service)}; clients made anew: {self.rematches})")
                r, w, mr, mw = self._endpoints(nodes[k], service)
                if mr >= 1 and mw >= 1 and (r > mr or w > mw or now - since > REMATCH):
                    self._as_is.append(clients[k])
                    break
                if now - since > REMATCH:
                    old = clients[k]
                    key = next(key for key, c in self._clients.items() if c is old)
                    self.node.destroy_client(old)
                    clients[k] = self._clients[key] = self.node.create_client(old.srv_type, old.srv_name)
                    self.rematches += 1
                    since = now
                self.executor.spin_once(timeout_sec=0.02)

    @property
    def unready(self) -> list:
        """The services asked without the middleware's readiness (:meth:`_ready`), in that order."""
        return [c.srv_name for c in self._as_is]

    def _endpoints(self, fqn: str, service: str) -> tuple[int, int, int, int]:
        """(request readers, reply writers, of them node ``fqn``'s readers, its writers) that the
        graph shows of ``service`` of node ``fqn`` (its DDS topics rq<name>Request, rr<name>Reply)."""
        ns, _, name = fqn.rstrip("/").rpartition("/")
        srv = f"{fqn.rstrip('/')}/{service}"
        readers = self.node.get_subscriptions_info_by_topic(f"rq{srv}Request", no_mangle=True)
        writers = self.node.get_publishers_info_by_topic(f"rr{srv}Reply", no_mangle=True)

        def mine(infos):
            return sum(1 for i in infos if i.node_name == name and i.node_namespace == (ns or "/"))
        return len(readers), len(writers), mine(readers), mine(writers)

    def _seen(self, fqn: str, service: str) -> str:
        """What the graph shows of node ``fqn``'s ``service``: offered, not offered, or no such node,
        and the service's endpoints."""
        ns, _, name = fqn.rstrip("/").rpartition("/")
        try:
            offered = self.node.get_service_names_and_types_by_node(name, ns or "/")
        except Exception:   # noqa: BLE001 - rclpy's NodeNameNonExistentError: not in the graph
            return f"the graph has no node {fqn}"
        has = any(n == f"{fqn.rstrip('/')}/{service}" for n, _t in offered)
        r, w, mr, mw = self._endpoints(fqn, service)
        return (f"the graph shows node {fqn} {'offering' if has else 'without'} it: request readers "
                f"{r} ({mr} of the node), reply writers {w} ({mw})")

    def get_states(self, nodes: dict, orchestra, deadline: float) -> dict:
        """{key: lifecycle state label} of the managed nodes ``nodes`` ({key: fully qualified name}),
        through their ``get_state`` services (lifecycle_msgs/srv/GetState). A request whose answer
        has not come within :data:`RETRY` s is sent again (a request or response sent while the
        service's endpoints were still matching is lost: seen here under load); the first answer
        counts."""
        from lifecycle_msgs.srv import GetState
        clients = {k: self._client(GetState, f"{fqn.rstrip('/')}/get_state") for k, fqn in nodes.items()}
        self._ready(clients, nodes, "get_state", orchestra, deadline)
        sent = {k: [] for k in nodes}
        next_send = {k: 0.0 for k in nodes}
        out = {}
        while len(out) < len(nodes):
            now = time.monotonic()
            for k, c in clients.items():
                if k in out:
                    continue
                done = [f for f in sent[k] if f.done()]
                if done:
                    out[k] = done[0].result().current_state.label
                elif now >= next_send[k]:
                    sent[k].append(c.call_async(GetState.Request()))
                    next_send[k] = now + RETRY
            if len(out) == len(nodes):
                break
            orchestra.check_alive()
            if now > deadline:
                raise RunError("timed out waiting for the state of " + ", ".join(nodes[k] for k in nodes if k not in out))
            self.executor.spin_once(timeout_sec=0.02)
        return out

    def transition(self, nodes: dict, transition: str, orchestra, deadline: float) -> dict:
        """Trigger ``transition`` (configure, activate, deactivate, cleanup) on every node of
        ``nodes`` at once through their ``change_state`` services (lifecycle_msgs/srv/ChangeState);
        {key: success}. Without an answer within :data:`RETRY` s the node's state decides: the
        transition's target state is a success, its start state a lost request (sent again; a
        repeated request is refused by the node, harmlessly), another state a failure; an answer
        ``success = false`` is checked against the state the same way."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
        first, target = TRANSITIONS[transition]
        req = ChangeState.Request(transition=Transition(id=ids[transition]))
        clients = {k: self._client(ChangeState, f"{fqn.rstrip('/')}/change_state") for k, fqn in nodes.items()}
        self._ready(clients, nodes, "change_state", orchestra, deadline)
        sent = {k: [c.call_async(req)] for k, c in clients.items()}
        out = {}
        probe = time.monotonic() + RETRY
        while len(out) < len(nodes):
            answered = {}
            for k in nodes:
                if k not in out:
                    done = [f for f in sent[k] if f.done()]
                    if done:
                        answered[k] = any(f.result().success for f in done)
            for k, ok in answered.items():
                if ok:
                    out[k] = True
            now = time.monotonic()
            unsure = [k for k in nodes if k not in out and (k in answered or now >= probe)]
            if unsure:
                states = self.get_states({k: nodes[k] for k in unsure}, orchestra, deadline)
                for k, label in states.items():
                    if label == target:
                        out[k] = True
                    elif label == first and k not in answered and not any(f.done() for f in sent[k]):
                        sent[k].append(clients[k].call_async(req))      # lost: again
                    elif k in answered or any(f.done() for f in sent[k]):
                        out[k] = False              # refused (and not in the target state)
                probe = time.monotonic() + RETRY
            if len(out) == len(nodes):
                break
            orchestra.check_alive()
            if time.monotonic() > deadline:
                late = ", ".join(nodes[k] for k in nodes if k not in out)
                raise RunError(f"timed out waiting for the transition {transition} of {late}")
            self.executor.spin_once(timeout_sec=0.02)
        return out

    def subscribers(self, topic: str) -> int:
        return self.node.count_subscribers(topic)

    def publishers(self, topic: str) -> int:
        return self.node.count_publishers(topic)

    def close(self) -> None:
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.ctx)


def wait_for(cond, what: str, orchestra: Orchestra, deadline: float, poll: float = 0.02) -> None:
    """Wait until ``cond()``; RunError if a child exits or ``deadline`` (monotonic) passes."""
    while not cond():
        orchestra.check_alive()
        if time.monotonic() > deadline:
            raise RunError(f"timed out waiting for {what}")
        time.sleep(poll)

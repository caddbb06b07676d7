"""Managed nodes as processes: a node started with autostart false driven through its standard
lifecycle services by another process (as ``ros2 lifecycle set`` does), and ``backlash run``
driving the stack's transitions (every node configured, then activated before the plant's first
sample; a node that fails to configure ends the run with its one-line reason, no bag left behind,
no process left)."""
from __future__ import annotations

import contextlib
import os
import sys
import time
import uuid

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState

from backlash_common.scenario import load_scenario
from backlash_common.validation import ConfigError
from backlash_tools.launch import run
from backlash_tools.orchestration import TRANSITIONS, Graph

from support import child_env, domain_id, run_cli, stack_processes, start, stop, write_scenario

pytestmark = pytest.mark.ros


MODULES = ("backlash_plant.plant_node", "backlash_pi.pi_node", "backlash_mpc.mpc_node", "backlash_tools.profile_node")


@pytest.mark.parametrize("module", MODULES, ids=[m.split(".")[1] for m in MODULES])
def test_node_process_driven_through_its_lifecycle_services(module):
    marker = f"lc-{uuid.uuid4().hex[:8]}"
    node = f"n_{marker.replace('-', '_')}"
    proc = start([sys.executable, "-m", module, "--ros-args", "-p", "autostart:=false", "-r", f"__node:={node}"],
                 env=child_env(BACKLASH_TEST_MARKER=marker))
    name = f"/{node}"

    class Alive:                            # what Graph asks of an orchestra
        @staticmethod
        def check_alive():
            assert proc.poll() is None, "the node process exited"
    try:
        # the lifecycle services driven as backlash run drives them (orchestration.Graph: a request
        # or answer lost while the service's endpoints were still matching is asked again)
        g = Graph(domain_id())
        try:
            n, deadline = {"n": name}, time.monotonic() + 120
            assert g.get_states(n, Alive, deadline) == {"n": "unconfigured"}
            for transition in ("configure", "activate", "deactivate", "cleanup", "configure", "activate"):
                assert g.transition(n, transition, Alive, deadline) == {"n": True}, transition
                assert g.get_states(n, Alive, deadline) == {"n": TRANSITIONS[transition][1]}, transition
            # shutdown (not one of Graph's transitions); change_state has answered by now
            change = g._client(ChangeState, f"{name}/change_state")
            f = change.call_async(ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVE_SHUTDOWN)))
            t_end = time.monotonic() + 30
            while not f.done() and time.monotonic() < t_end:
                g.executor.spin_once(timeout_sec=0.02)
            assert f.done() and f.result().success
        finally:
            g.close()
        out, err = stop(proc, timeout=15)       # finalized: the process ends by itself
        assert proc.returncode == 0, err
        for word in ("autostart false", "configured", "active", "inactive", "cleaned up"):
            assert word in err, word
    finally:
        stop(proc, timeout=0.1)
    assert not stack_processes(marker)


def test_run_drives_the_transitions_and_activates_every_node_before_sample_0(tmp_path):
    sc = write_scenario(tmp_path / "short.yaml", duration=0.02)
    logs = tmp_path / "logs"
    p = run_cli(["run", str(sc), "--controller", "pi", "--out", str(tmp_path / "bag"), "--logs", str(logs)],
                timeout=180)
    assert p.returncode == 0, p.stderr
    text = {n: (logs / f"{n}.log").read_text() for n in ("pi", "plant", "profile")}
    for n, t in text.items():
        assert "autostart false: unconfigured" in t, n
        assert t.index("autostart false") < t.index("]: configured") < t.index("]: active"), n
    # the plant is activated last and publishes sample 0 only after that
    plant = text["plant"]
    assert plant.index("]: active") < plant.index("starting: publishing sample 0")


def test_run_ends_with_the_reason_of_a_node_that_fails_to_configure(tmp_path):
    marker = f"lc-{uuid.uuid4().hex[:8]}"
    sc = load_scenario(str(write_scenario(tmp_path / "short.yaml", duration=0.02)))
    out = tmp_path / "bag"
    old = os.environ.get("BACKLASH_TEST_MARKER")
    os.environ["BACKLASH_TEST_MARKER"] = marker      # the children inherit it (node_env)
    t0 = time.monotonic()
    try:
        with pytest.raises(ConfigError) as exc:
            run(sc, "pi", out, node_params={"plant": {"max_catchup": 0}}, timeout=120)
    finally:
        if old is None:
            os.environ.pop("BACKLASH_TEST_MARKER", None)
        else:
            os.environ["BACKLASH_TEST_MARKER"] = old
    assert str(exc.value) == "plant_node: parameter 'max_catchup' = 0: must be >= 1 and <= 100000"
    assert time.monotonic() - t0 < 120
    assert not out.exists()              # nothing ran: the recorder's empty bag is removed
    assert not stack_processes(marker)


class _Alive:                               # what Graph asks of an orchestra
    @staticmethod
    def check_alive():
        pass


@contextlib.contextmanager
def _graph_and_server(name: str, setup):
    """A Graph, and a node ``name`` in a context of its own, spun in a thread that first calls
    ``setup(server)`` (which creates its services); all torn down at exit."""
    import threading

    import rclpy
    g = Graph(domain_id())
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    server = rclpy.create_node(name[1:], context=ctx)
    stop_spin = threading.Event()

    def serve():
        setup(server)
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(server)
        while not stop_spin.is_set():
            ex.spin_once(timeout_sec=0.05)
    t = threading.Thread(target=serve, daemon=True)
    try:
        t.start()
        yield g, ctx, server
    finally:
        stop_spin.set()
        t.join(timeout=5)
        g.close()
        server.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _state_service(label: str):
    """A GetState handler answering ``label``."""
    from lifecycle_msgs.msg import State
    return lambda req, resp: setattr(resp, "current_state", State(label=label)) or resp


def test_a_lifecycle_service_that_stays_unmatched_gets_a_new_client(monkeypatch):
    """Graph makes a lifecycle service's client anew once it has stayed unmatched for REMATCH s
    (here shortened), and the new client is the one asked: the service, served only after the
    first client was made, answers through it."""
    from lifecycle_msgs.srv import GetState

    import backlash_tools.orchestration as O
    monkeypatch.setattr(O, "REMATCH", 0.3)
    name = f"/rematch_{uuid.uuid4().hex[:8]}"

    def late(server):
        time.sleep(1.0)                       # the service appears after the first client gave up
        server.create_service(GetState, f"{name}/get_state", _state_service("unconfigured"))
    with _graph_and_server(name, late) as (g, _ctx, _server):
        first = g._client(GetState, f"{name}/get_state")
        assert g.get_states({"n": name}, _Alive, time.monotonic() + 60) == {"n": "unconfigured"}
        assert g.rematches >= 1 and g._client(GetState, f"{name}/get_state") is not first
        # a service that never comes: the error says what the graph shows of its node
        with pytest.raises(O.RunError, match=r"/never_\w+/get_state \(the graph has no node /never_\w+; "
                                             r"clients made anew: \d+\)"):
            g.get_states({"m": f"/never_{uuid.uuid4().hex[:8]}"}, _Alive, time.monotonic() + 1.0)
        with pytest.raises(O.RunError, match=rf"{name}/change_state \(the graph shows node {name} without it: "
                                             r"request readers 0 \(0 of the node\), reply writers 0 \(0\); "):
            g.transition({"n": name}, "configure", _Alive, time.monotonic() + 1.0)


def test_a_service_whose_readiness_check_stays_false_is_asked_once_the_graph_shows_its_node_serving_it(monkeypatch):
    """Other endpoints on the same service (a node of that name left in a process that lives on:
    seen in this suite, request readers 2 against reply writers 1) keep the middleware's readiness
    check false for good. Once the graph shows the node's own request reader and reply writer,
    Graph asks anyway (callers resend until answered): after REMATCH s, or at once when other
    endpoints are there; and it does not wait for that client again."""
    import rclpy
    from lifecycle_msgs.srv import GetState
    from rclpy.client import Client

    import backlash_tools.orchestration as O
    monkeypatch.setattr(O, "REMATCH", 0.3)
    monkeypatch.setattr(Client, "service_is_ready", lambda self: False)   # the check, defeated
    name = f"/zombie_{uuid.uuid4().hex[:8]}"

    def serving(server):
        server.create_service(GetState, f"{name}/get_state", _state_service("inactive"))
    with _graph_and_server(name, serving) as (g, ctx, server):
        assert g.get_states({"n": name}, _Alive, time.monotonic() + 60) == {"n": "inactive"}
        assert g.unready == [f"{name}/get_state"]
        assert g.get_states({"n": name}, _Alive, time.monotonic() + 60) == {"n": "inactive"}
        assert g.unready == [f"{name}/get_state"]           # not waited for again
        # a server of another node on the same service: asked at once, before REMATCH
        monkeypatch.setattr(O, "REMATCH", 1e6)
        other = rclpy.create_node(f"other_{uuid.uuid4().hex[:8]}", context=ctx)
        try:
            other.create_service(GetState, f"{name}/change_state", _state_service("active"))
            server.create_service(GetState, f"{name}/change_state", _state_service("active"))
            clients = {"n": g._client(GetState, f"{name}/change_state")}
            g._ready(clients, {"n": name}, "change_state", _Alive, time.monotonic() + 60)
            assert g.unready[-1] == f"{name}/change_state" and g.rematches == 0
        finally:
            other.destroy_node()

"""Managed nodes as processes: a node started with autostart false driven through its standard
lifecycle services by another process (as ``ros2 lifecycle set`` does), and ``backlash run``
driving the stack's transitions (every node configured, then activated before the plant's first
sample; a node that fails to configure ends the run with its one-line reason, no bag left behind,
no process left)."""
from __future__ import annotations

import os
import sys
import time
import uuid

import pytest
import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState

from backlash_common.scenario import load_scenario
from backlash_common.validation import ConfigError
from backlash_tools.launch import run
from backlash_tools.orchestration import RETRY

from support import Harness, child_env, run_cli, stack_processes, start, stop, write_scenario

pytestmark = pytest.mark.ros


MODULES = ("backlash_plant.plant_node", "backlash_pi.pi_node", "backlash_mpc.mpc_node", "backlash_tools.profile_node")


@pytest.mark.parametrize("module", MODULES, ids=[m.split(".")[1] for m in MODULES])
def test_node_process_driven_through_its_lifecycle_services(module):
    marker = f"lc-{uuid.uuid4().hex[:8]}"
    node = f"n_{marker.replace('-', '_')}"
    proc = start([sys.executable, "-m", module, "--ros-args", "-p", "autostart:=false", "-r", f"__node:={node}"],
                 env=child_env(BACKLASH_TEST_MARKER=marker))
    name = f"/{node}"
    try:
        with Harness() as h:
            cli = h.client("lc_driver")
            change = cli.create_client(ChangeState, f"{name}/change_state")
            get = cli.create_client(GetState, f"{name}/get_state")
            assert h.spin_until(lambda: change.service_is_ready() and get.service_is_ready(), 30)

            def call(client, req):
                f = client.call_async(req)
                assert h.spin_until(f.done, 30)
                return f.result()

            def state():
                # GetState is idempotent: asked again every RETRY s until one answer comes, as
                # orchestration.Graph.get_states does (a response sent while the service's
                # writer had not yet matched this client's reader is dropped: seen under load)
                sent, t_end = [], time.monotonic() + 30
                while time.monotonic() < t_end:
                    sent.append(get.call_async(GetState.Request()))
                    if h.spin_until(lambda: any(f.done() for f in sent), RETRY):
                        return next(f for f in sent if f.done()).result().current_state.label
                raise AssertionError(f"{name}: no answer from get_state in 30 s")

            def go(tid, first, want):
                # without an answer within RETRY s the state decides, as orchestration.Graph.transition
                # does: the target state is a success, the start state a lost request (sent again)
                req = ChangeState.Request(transition=Transition(id=tid))
                t_end = time.monotonic() + 30
                while time.monotonic() < t_end:
                    f = change.call_async(req)
                    if h.spin_until(f.done, RETRY):
                        return f.result().success
                    label = state()
                    if label != first:
                        return label == want
                raise AssertionError(f"{name}: transition {tid} neither answered nor made in 30 s")

            assert state() == "unconfigured"
            for tid, first, want in ((Transition.TRANSITION_CONFIGURE, "unconfigured", "inactive"),
                                     (Transition.TRANSITION_ACTIVATE, "inactive", "active"),
                                     (Transition.TRANSITION_DEACTIVATE, "active", "inactive"),
                                     (Transition.TRANSITION_CLEANUP, "inactive", "unconfigured"),
                                     (Transition.TRANSITION_CONFIGURE, "unconfigured", "inactive"),
                                     (Transition.TRANSITION_ACTIVATE, "inactive", "active")):
                assert go(tid, first, want), want
                assert state() == want
            # the change_state service has answered by now (its endpoints are matched)
            assert call(change, ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVE_SHUTDOWN))).success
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

"""The nodes started one by one as separate processes (their console scripts, as `ros2 run`
would), observed by a test client: lockstep result identical to the offline simulator; SIGINT
ends every node cleanly with status 0."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from backlash_common import topics as T
from backlash_common.scenario import load_scenario
from backlash_tools.sim import simulate

from support import Collector, Harness, write_scenario

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent


def _start(exe, *ros_args, log):
    return subprocess.Popen([str(BIN / exe), "--ros-args", *ros_args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, env=dict(os.environ))


def _stop(procs, timeout=10.0):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    rcs = []
    for p in procs:
        try:
            rcs.append(p.wait(timeout=timeout))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            rcs.append(p.wait())
    return rcs


def test_nodes_as_processes_match_offline_sim(tmp_path):
    path = write_scenario(tmp_path / "short.yaml", duration=0.05)
    sc = str(path)
    log = open(tmp_path / "nodes.log", "wb")
    procs = []
    with Harness() as h:
        rec = Collector(h.client("observer"), [T.JOINT_STATES, T.MOTOR_TORQUE_COMMAND, T.GEAR_STATE])
        try:
            procs.append(_start("pi_node", "-p", f"scenario:={sc}", "-p", "wait_for_profile:=true", log=log))
            plant = _start("plant_node", "-p", f"scenario:={sc}", "-p", "wait_for_profile:=true",
                           "-p", "wait_for_subscribers:=2", "-p", "exit_when_done:=true", log=log)
            procs.append(plant)
            # the plant starts only once the profile is complete: start the profile node once the
            # observer is matched with every publisher, so that it misses nothing
            assert h.spin_until(rec.matched, 60), (tmp_path / "nodes.log").read_text()[-3000:]
            procs.append(_start("profile_node", "-p", f"scenario:={sc}", log=log))
            n = load_scenario(path).n_steps
            done = h.spin_until(lambda: len(rec.by_stamp(T.JOINT_STATES)) >= n + 1
                                and len(rec.by_stamp(T.GEAR_STATE)) >= n + 1
                                and len(rec.by_stamp(T.MOTOR_TORQUE_COMMAND)) >= n, 90)
            assert done, (tmp_path / "nodes.log").read_text()[-3000:]
            assert plant.wait(timeout=20) == 0          # exit_when_done
        finally:
            rcs = _stop(procs)
    assert rcs == [0, 0, 0], (tmp_path / "nodes.log").read_text()[-3000:]
    res = simulate(load_scenario(path), "pi")
    pns = res.scenario.period_ns
    js = rec.by_stamp(T.JOINT_STATES)
    gs = rec.by_stamp(T.GEAR_STATE)
    cmd = rec.by_stamp(T.MOTOR_TORQUE_COMMAND)
    X = np.array([[js[k * pns].velocity[0], js[k * pns].velocity[1], js[k * pns].position[0],
                   js[k * pns].position[1], gs[k * pns].th_b] for k in range(n + 1)])
    np.testing.assert_array_equal(X, res.x)
    np.testing.assert_array_equal([cmd[k * pns].effort[0] for k in range(n)], res.T_m)
    assert sorted(cmd) == [k * pns for k in range(n)]


def test_sigint_stops_a_waiting_node_promptly(tmp_path):
    """A plant that is up and waiting for its controller (its configuration logged) stops at once
    on SIGINT, with its summary (waited for by its log, not a fixed time: on a slow host the
    imports alone took more than 1.5 s)."""
    log = open(tmp_path / "node.log", "wb")
    p = _start("plant_node", log=log)
    t_end = time.monotonic() + 60
    while "clock=" not in (tmp_path / "node.log").read_text() and p.poll() is None and time.monotonic() < t_end:
        time.sleep(0.05)
    assert "clock=" in (tmp_path / "node.log").read_text(), (tmp_path / "node.log").read_text()[-2000:]
    t0 = time.monotonic()
    (rc,) = _stop([p])
    assert rc == 0 and time.monotonic() - t0 < 5.0
    assert "summary:" in (tmp_path / "node.log").read_text()

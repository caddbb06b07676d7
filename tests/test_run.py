"""``backlash run``: the nodes as processes plus the recorder; the bag equals ``backlash sim``;
metrics printed (one JSON object with --json); bounded in time; no orphan process ever (SIGINT
midway, a crashed child, a timeout); bad arguments refused."""
import json
import math
import os
import signal
import time

import pytest

from backlash_tools.metrics import compute_metrics
from backlash_tools.recording import read_trace
from backlash_common.scenario import load_scenario
from backlash_tools.sim import simulate

from support import (assert_bag_equals_sim, marked_env, popen_run, read_bag, reap, run_cli,  # noqa: F401 (re-exported)
                           stack_processes, write_scenario)

pytestmark = pytest.mark.ros

#: metrics that depend on wall time or on how the run was made, not on the trajectory
WALL_KEYS = {"real_time_factor", "wall_time", "bag", "total_wall_time", "steps_per_second", "clock",
             "samples", "steps", "plant", "controller", "label", "namespace", "control_delay", "real_time",
             "pinned_cpus", "solver", "command_plan"}


def same_metrics(a, b):
    keys = (set(a) | set(b)) - WALL_KEYS
    bad = {}
    for k in keys:
        va, vb = a.get(k), b.get(k)
        if isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb):
            continue
        if va != vb:
            bad[k] = (va, vb)
    return bad


@pytest.mark.parametrize("kind", ["pi", "mpc"])
def test_run_sim_clock_equals_backlash_sim(kind, tmp_path):
    path = write_scenario(tmp_path / "short.yaml", duration=0.06)
    out = tmp_path / "bag"
    marker = f"eq-{kind}-{os.getpid()}-{time.monotonic_ns()}"
    p = run_cli(["run", str(path), "--controller", kind, "--out", str(out), "--json"], env=marked_env(marker))
    assert p.returncode == 0, p.stderr[-3000:]
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stdout
    metrics = json.loads(lines[0])
    res = simulate(load_scenario(path), kind)
    assert_bag_equals_sim(out, res)
    sim_metrics = compute_metrics(res.trace())
    assert not same_metrics(metrics, sim_metrics), same_metrics(metrics, sim_metrics)
    assert metrics["samples"] == len(res.T_m) + 1 and metrics["clock"] == "sim"
    assert metrics["plant"]["watchdog_trips"] == 0 and metrics["plant"]["zero_torque_steps"] == 0
    assert metrics["controller"]["samples"] == len(res.T_m)
    assert not same_metrics(compute_metrics(read_trace(out)), metrics)     # backlash analyze agrees
    assert not stack_processes(marker)


def test_run_text_output(tmp_path):
    path = write_scenario(tmp_path / "short.yaml", duration=0.02)
    p = run_cli(["run", str(path), "--controller", "pi", "--out", str(tmp_path / "bag")])
    assert p.returncode == 0, p.stderr[-3000:]
    assert "impacts" in p.stdout and "pi" in p.stdout and "samples" in p.stdout


def test_run_wall_clock(tmp_path):
    path = write_scenario(tmp_path / "short.yaml", duration=0.2)
    out = tmp_path / "bag"
    p = run_cli(["run", str(path), "--controller", "pi", "--clock", "wall", "--out", str(out), "--json"])
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads(p.stdout)
    assert m["clock"] == "wall" and m["steps"] == 800
    for k in ("missed_periods", "late_commands", "latency_median", "latency_p99", "tick_missed_share"):
        assert k in m["plant"], k
    assert m["samples"] == 801 and m["control_delay"] == 2
    rt = m["real_time"]
    # the real-time settings were applied (root), or refused with a warning (0)
    assert rt["plant_realtime"]["thread_priority"] in (0, 60)
    assert rt["controller_realtime"]["thread_priority"] in (0, 55)
    if rt["controller_realtime"]["thread_priority"]:
        # its sample loop is woken by arrivals: Fast DDS's reception threads (by their names) above it
        assert rt["controller_realtime"]["reception_threads"] >= 1, rt["controller_realtime"]
        assert "reception_threads" not in rt["plant_realtime"]
    assert rt["deadlines"] == 798 and rt["steal"] is None or 0.0 <= rt["steal"] <= 1.0


def _wait_for(pred, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _plant_running(marker):
    return any("plant_node" in cmd for _, cmd in stack_processes(marker))


def test_sigint_midway_leaves_no_node(tmp_path):
    marker = f"sigint-{os.getpid()}-{time.monotonic_ns()}"
    out = tmp_path / "bag"
    p = popen_run(["paper_fig3", "--controller", "mpc", "--out", str(out)], marker)
    try:
        assert _wait_for(lambda: _plant_running(marker), 90), "the plant never started"
        # the recorder process starts first but may still be importing on a loaded machine:
        # interrupt only once it is recording (its bag exists), as a user would midway
        assert _wait_for(lambda: (out / "metadata.yaml").exists(), 90), "the recorder never started"
        time.sleep(1.0)                     # midway: nodes up, the plant stepping or about to
        assert p.poll() is None, "the run ended before the signal"
        os.kill(p.pid, signal.SIGINT)
        rc, _out, err = reap(p, 60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert rc == 130, err[-2000:]
    assert _wait_for(lambda: not stack_processes(marker), 10), stack_processes(marker)
    # the recorder was stopped with SIGINT: the bag is complete (readable without recovery)
    from backlash_tools.bag import BagReader
    BagReader(out)


def test_sigterm_midway_leaves_no_node(tmp_path):
    marker = f"sigterm-{os.getpid()}-{time.monotonic_ns()}"
    p = popen_run(["paper_fig3", "--controller", "pi", "--out", str(tmp_path / "bag")], marker)
    try:
        assert _wait_for(lambda: len(stack_processes(marker)) >= 3, 90)
        os.kill(p.pid, signal.SIGTERM)
        rc, _out, err = reap(p, 60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert rc == 130, err[-2000:]
    assert _wait_for(lambda: not stack_processes(marker), 10), stack_processes(marker)


def test_crashed_child_ends_the_run_cleanly(tmp_path):
    marker = f"crash-{os.getpid()}-{time.monotonic_ns()}"
    p = popen_run(["paper_fig3", "--controller", "mpc", "--out", str(tmp_path / "bag")], marker)
    try:
        assert _wait_for(lambda: any("mpc_node" in c for _, c in stack_processes(marker)), 90)
        (pid,) = [pid for pid, c in stack_processes(marker) if "mpc_node" in c]
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        rc, _out, err = reap(p, 60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert rc == 1, err[-2000:]
    assert "mpc exited with status -9" in err, err[-2000:]
    assert _wait_for(lambda: not stack_processes(marker), 10), stack_processes(marker)


def test_killed_orchestrator_leaves_no_node(tmp_path):
    """Even a SIGKILL of `backlash run` itself: the nodes get SIGTERM (PR_SET_PDEATHSIG)."""
    marker = f"kill9-{os.getpid()}-{time.monotonic_ns()}"
    p = popen_run(["paper_fig3", "--controller", "pi", "--out", str(tmp_path / "bag")], marker)
    try:
        assert _wait_for(lambda: len(stack_processes(marker)) >= 3, 90)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    ok = _wait_for(lambda: not stack_processes(marker), 15)
    for pid, _ in stack_processes(marker):      # clean up whatever is left before failing
        os.kill(pid, signal.SIGKILL)
    assert ok, "nodes outlived a killed orchestrator"


def test_timeout_bounds_the_run(tmp_path):
    marker = f"timeout-{os.getpid()}-{time.monotonic_ns()}"
    p = popen_run(["paper_fig3", "--controller", "mpc", "--out", str(tmp_path / "bag"), "--timeout", "1.5"], marker)
    t0 = time.monotonic()
    rc, _out, err = reap(p, 90)
    assert rc == 1 and "timed out" in err, err[-2000:]
    assert time.monotonic() - t0 < 40
    assert _wait_for(lambda: not stack_processes(marker), 10), stack_processes(marker)


@pytest.mark.parametrize("args,text", [
    (["no_such_scenario", "--controller", "pi"], "no such file"),
    (["paper_fig3", "--controller", "pi", "--solver", "osqp"], "--solver applies to the MPC only"),
    (["paper_fig3", "--controller", "pi", "--config", "fancy"], "fancy"),
    (["paper_fig3", "--controller", "pi", "--timeout", "-1"], "--timeout"),
    (["paper_fig3", "--controller", "pi", "--wake-margin", "40e-6"], "--wake-margin: wall clock only"),
    (["paper_fig3", "--controller", "pi", "--clock", "wall", "--wake-margin", "0.5"],
     "--wake-margin 0.5: must be finite, >= 0 and <= 0.01 s"),
])
def test_bad_arguments(args, text, tmp_path):
    p = run_cli(["run"] + args + ["--out", str(tmp_path / "bag")], timeout=60)
    assert p.returncode == 2, p.stderr
    assert text in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_existing_output_refused(tmp_path):
    out = tmp_path / "bag"
    out.mkdir()
    (out / "x").write_text("x")
    p = run_cli(["run", "paper_fig3", "--controller", "pi", "--out", str(out)], timeout=60)
    assert p.returncode == 2 and "--out" in p.stderr

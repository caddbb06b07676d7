"""recorder_node as a process: SIGINT / SIGTERM close a complete bag, SIGKILL leaves a bag whose
messages older than 1 s before the kill are recoverable; a bad output fails at once; a middleware
teardown that hangs once the bag is closed does not hold the process."""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

from backlash_common import topics as T
from backlash_tools.bag import BagError, BagReader
from support import PY, child_env, events_executor, ros_context, spin_until, start, stop

pytestmark = pytest.mark.ros

RATE_HZ = 1000
RECORD_S = 2.5


def _record_and_signal(tmp_path, sig):
    """Publish /joint_states (stamp = wall clock ns) at ~1 kHz into a recorder process, send
    ``sig`` after RECORD_S s. Returns (proc, out, err, stamps published after the match, t_sig)."""
    import rclpy
    from sensor_msgs.msg import JointState
    bag = tmp_path / "bag"
    proc = start([PY, "-m", "backlash_tools.recorder_node", "-o", str(bag),
                  T.JOINT_STATES, T.SPEED_REFERENCE])
    published = []
    t_sig = None
    try:
        with ros_context() as ctx:
            ex = events_executor(ctx)
            node = rclpy.create_node("test_signal_publisher", context=ctx)
            pub = node.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
            ref = node.create_publisher(JointState, T.SPEED_REFERENCE, T.qos(T.SPEED_REFERENCE))
            ref.publish(T.speed_reference(1, -100.0))
            ex.add_node(node)
            try:
                assert spin_until(ex, lambda: pub.get_subscription_count() > 0 or
                                  proc.poll() is not None, 20.0), "recorder never subscribed"
                assert proc.poll() is None, proc.communicate()
                t_end = time.monotonic() + RECORD_S
                while time.monotonic() < t_end:
                    now = time.time_ns()
                    pub.publish(T.joint_states(now, [len(published), 0, 0, 0, 0], 0.0, 0.0))
                    published.append(now)
                    ex.spin_once(timeout_sec=1.0 / RATE_HZ)
                t_sig = time.time_ns()
                proc.send_signal(sig)
                out, err = stop(proc, timeout=15)
            finally:
                node.destroy_node()
                ex.shutdown()
    finally:
        if proc.poll() is None:
            stop(proc, timeout=0.1)
    return proc, out, err, bag, published, t_sig


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupt_closes_complete_bag(tmp_path, sig):
    from rosbags.highlevel import AnyReader
    proc, out, err, bag, published, t_sig = _record_and_signal(tmp_path, sig)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "recorded" in out and T.JOINT_STATES in out  # the per-topic report
    with BagReader(bag) as r:
        assert not r.truncated
        stamps = [t for _, t, _ in r.messages(topics=[T.JOINT_STATES])]
        n_ref = r.topics[T.SPEED_REFERENCE].count
    assert n_ref == 1  # latched, published before the recorder subscribed
    assert f"{T.JOINT_STATES}" in out and str(len(stamps)) in out
    # reliable, depth 1000: nothing lost; only what was in flight at the signal may be missing
    assert stamps == published[:len(stamps)]
    assert len(stamps) >= len([t for t in published if t < t_sig - 500_000_000])
    with AnyReader([bag]) as ar:  # the bag is complete for an independent reader too
        assert sum(c.msgcount for c in ar.connections) == len(stamps) + 1


def test_sigkill_leaves_recoverable_bag(tmp_path):
    proc, out, err, bag, published, t_kill = _record_and_signal(tmp_path, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    assert (bag / "metadata.yaml").exists()
    with pytest.raises(BagError, match="truncated"):
        BagReader(bag)
    with BagReader(bag, recover=True) as r:
        assert r.truncated
        stamps = [t for _, t, _ in r.messages(topics=[T.JOINT_STATES])]
    old = [t for t in published if t < t_kill - 1_000_000_000]
    assert len(old) > 500
    assert stamps[:len(old)] == old  # every message older than 1 s before the kill is there
    assert stamps == published[:len(stamps)]


def test_unwritable_output_fails_at_start(tmp_path):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("x")
    for output, words in (("/proc/backlash_no_bag", "cannot create"),
                          (str(tmp_path / "used"), "not empty")):
        proc = subprocess.run([PY, "-m", "backlash_tools.recorder_node", "-o", output],
                              capture_output=True, text=True, timeout=60, env=child_env())
        assert proc.returncode == 2
        assert words in proc.stderr and "recorder_node: error:" in proc.stderr
        assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in (tmp_path / "used").iterdir()) == ["x"]


HANGING_TEARDOWN = """
import os, signal, sys, threading, time
import backlash_tools.recorder_node as R
R.TEARDOWN_MAX = 1.0
R._teardown = lambda *a: time.sleep(3600)          # a middleware teardown that never ends
threading.Timer(2.0, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
sys.exit(R.main(["recorder_node", "-o", sys.argv[1], "/joint_states"]))
"""


def test_a_teardown_that_hangs_after_the_bag_is_closed_does_not_hold_the_process(tmp_path):
    """Once its bag is complete the recorder exits even if the middleware's teardown does not end
    (seen once: killed 20 s after its report, and the run taken for failed): one warning line,
    status 0, within TEARDOWN_MAX."""
    bag = tmp_path / "bag"
    t0 = time.monotonic()
    p = subprocess.run([PY, "-c", HANGING_TEARDOWN, str(bag)], capture_output=True, text=True,
                       timeout=60, env=child_env())
    took = time.monotonic() - t0
    assert p.returncode == 0, p.stderr[-2000:]
    assert "recorded" in p.stdout                        # the report came before the teardown
    warn = [ln for ln in p.stderr.splitlines() if "middleware's teardown" in ln]
    assert len(warn) == 1 and "did not end within 1 s" in warn[0] and "Traceback" not in p.stderr
    assert took < 30, took                               # not the hour the teardown would take
    with BagReader(bag) as r:
        assert not r.truncated

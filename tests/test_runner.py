"""The node's own loop is told to stop (``runner._should_stop``): at once on a signal, when the
node is done or deactivated; on a context shut down by someone else within CONTEXT_CHECK_NS
(the context is asked at most that often: ``Context.ok()`` is a lock and a handle, per period)."""
import time

import pytest

from backlash_common import runner


class FakeContext:
    def __init__(self):
        self.up = True
        self.asked = 0

    def ok(self):
        self.asked += 1
        return self.up


class FakeNode:
    finished = False
    active = True


def test_flags_stop_the_loop_at_once_and_the_context_is_asked_at_most_every_interval(monkeypatch):
    now = [10**12]
    monkeypatch.setattr(runner.time, "monotonic_ns", lambda: now[0])
    stop, ctx, node = runner._Stop(), FakeContext(), FakeNode()
    should_stop = runner._should_stop(stop, ctx, node)
    assert not should_stop() and ctx.asked == 1          # the first call asks
    for _ in range(1000):
        now[0] += 250_000                                # a period
        if now[0] - 10**12 >= runner.CONTEXT_CHECK_NS:
            break
        assert not should_stop()
    assert ctx.asked == 1                                # not once per period
    ctx.up = False                                       # shut down by someone else
    assert should_stop() and ctx.asked == 2              # noticed at the next interval
    assert should_stop() and ctx.asked == 2              # and for good
    # the flags need no context
    for flag in ("requested", "finished", "active"):
        stop, ctx, node = runner._Stop(), FakeContext(), FakeNode()
        should_stop = runner._should_stop(stop, ctx, node)
        assert not should_stop()
        if flag == "requested":
            stop.requested = True
        elif flag == "finished":
            node.finished = True
        else:
            node.active = False
        assert should_stop() and ctx.asked == 1, flag


def test_a_real_context_shut_down_is_seen_within_the_interval():
    import rclpy
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    should_stop = runner._should_stop(runner._Stop(), ctx, FakeNode())
    assert not should_stop()
    rclpy.shutdown(context=ctx)
    t_end = time.monotonic() + 2 * runner.CONTEXT_CHECK_NS * 1e-9
    while time.monotonic() < t_end and not should_stop():
        time.sleep(0.005)
    assert should_stop()


pytestmark = pytest.mark.ros

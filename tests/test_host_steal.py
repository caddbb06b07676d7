"""The host's CPU steal over time (``StealTimeline``) and its place in the deadline accounting:
the most one CPU lost within a command timeout, and what each CPU lost around each watchdog
stretch, on hand-made timelines whose sums are known."""
import os

import pytest

from backlash_common.stats import StealTimeline, cpu_steal
from backlash_tools.deadlines import format_lines, host_steal, summary

MS = 1_000_000
TICK = 1.0 / os.sysconf("SC_CLK_TCK")


def timeline(rows):
    """A timeline of (ms, (steal ticks of CPU 0, CPU 1)) rows."""
    it = iter(rows)
    tl = StealTimeline(read=lambda: next(it)[1])
    for t, _ in rows:
        tl.sample(now_ns=t * MS)
    return tl


# CPU 1 loses 12 ticks between 300 and 380 ms; CPU 0 a tick every 100 ms
ROWS = [(0, (0, 0)), (100, (1, 0)), (200, (2, 0)), (300, (3, 0)), (340, (3, 6)), (380, (3, 12)),
        (480, (4, 12)), (600, (5, 13))]


def test_the_worst_window_of_one_cpu_and_what_each_lost_between_two_times():
    tl = timeline(ROWS)
    b = tl.burst(0.1)
    assert b["cpu"] == 1 and b["at"] == pytest.approx(0.3) and b["seconds"] == pytest.approx(12 * TICK)
    # a window too short to hold two samples of the burst sees less of it
    assert tl.burst(0.05)["seconds"] == pytest.approx(6 * TICK)
    # from the last sample at or before 250 ms (200) to the first at or after 390 ms (480)
    assert tl.within(250 * MS, 390 * MS) == pytest.approx([2 * TICK, 12 * TICK])
    # beyond its ends: its first and last samples
    assert tl.within(-MS, 10_000 * MS) == pytest.approx([5 * TICK, 13 * TICK])
    assert StealTimeline(read=lambda: None).burst(0.1) is None
    one = timeline(ROWS[:1])
    assert one.burst(0.1) is None and one.within(0, MS) is None


def test_this_machine_has_a_steal_counter_per_cpu():
    s = cpu_steal()
    assert s is None or (len(s) == os.cpu_count() and all(v >= 0 for v in s))


def test_each_watchdog_stretch_gets_the_steal_from_its_silence_to_its_end():
    # the trip at 450 ms: with command_timeout 0.1 s and delay 2 at 250 us the commands had
    # stopped 100.5 ms before, at 349.5 ms: from the sample at 340 ms to the first after the return
    # at 500 ms (600 ms)
    plant = {"command_timeout": 0.1, "control_delay": 2, "period": 250e-6,
             "watchdog_stretches": [{"t": 1.25, "steps": 200, "from": 0.45, "to": 0.5}]}
    got = host_steal(plant, timeline(ROWS))
    (s,) = got["watchdog_stretches"]
    assert (s["t"], s["steps"]) == (1.25, 200)
    assert s["host_steal"] == pytest.approx([2 * TICK, 7 * TICK])
    assert got["steal_burst"]["seconds"] == pytest.approx(12 * TICK)
    assert host_steal({}, timeline(ROWS)) == {}

    d = summary(plant, {}, 250e-6, steal=0.01, **got)
    assert d["watchdog_stretches"] == got["watchdog_stretches"] and d["steal_burst"] == got["steal_burst"]
    text = "\n".join(format_lines(d))
    assert f"at most {12 * TICK * 1e3:.0f} ms of CPU 1 within a command timeout" in text
    assert (f"zero torque from t = 1.250000 s for 200 steps; the host took {2 * TICK * 1e3:.0f} ms of CPU 0, "
            f"{7 * TICK * 1e3:.0f} ms of CPU 1") in text
    # a bag's accounting (backlash analyze): the plant's stretches, no steal
    d = summary(plant, {}, 250e-6)
    assert d["watchdog_stretches"] == plant["watchdog_stretches"] and d["steal_burst"] is None
    assert "zero torque from t = 1.250000 s for 200 steps\n" in "\n".join(format_lines(d)) + "\n"

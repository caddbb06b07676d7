"""Cheap statistics for the node loops: sample rings, throttles, wall-timer tick accounting."""
from __future__ import annotations

import bisect
import os
import time
from array import array

class Samples:
    """A bounded ring of float samples: count, mean, max always; median and p99 on request
    (``summary(full=True)``, which sorts the ring: for final reports, not for the hot path).

    The ring is an ``array('d')`` allocated at once: adding a sample stores 8 bytes in place (a
    list would keep a new float object per sample, 24 bytes more each, so a node's memory grew
    for its first ``capacity`` samples: 29 MB over the plant's three rings of 400,000)."""

    __slots__ = ("_buf", "_n", "_cap", "max", "_sum")

    def __init__(self, capacity: int = 100_000):
        self._buf = array("d", bytes(8 * capacity))
        self._cap = capacity
        self._n = 0
        self._sum = 0.0
        self.max = 0.0

    def add(self, v: float) -> None:
        self._buf[self._n % self._cap] = v
        self._n += 1
        self._sum += v
        if v > self.max:
            self.max = v

    def __len__(self) -> int:
        return min(self._n, self._cap)

    def summary(self, scale: float = 1.0, full: bool = True) -> dict:
        n = len(self)
        if n == 0:
            return {"n": 0}
        out = {"n": self._n, "mean": self._sum / self._n * scale, "max": self.max * scale}
        if full:
            import numpy as np   # sorts a copy of the doubles (8 B each), no float objects
            data = np.sort(np.frombuffer(self._buf, dtype=np.float64, count=n))
            out["median"] = float(data[(n - 1) // 2]) * scale
            out["p99"] = float(data[min(n - 1, int(round(0.99 * (n - 1))))]) * scale
        return out


class Throttle:
    """At most one event per ``period`` seconds of wall time, per key (cheap, unlike rclpy's
    throttled logging, which inspects the caller's frame on every call)."""

    __slots__ = ("period", "_last")

    def __init__(self, period: float = 1.0):
        self.period = period
        self._last: dict = {}

    def __call__(self, key) -> bool:
        now = time.monotonic()
        if now - self._last.get(key, -1e18) >= self.period:
            self._last[key] = now
            return True
        return False


class TickStats:
    """Accounting of a periodic wall timer: ticks run, periods missed, ticks late.

    A period is *missed* when no tick ran in it (rcl skips late periods, it does not queue
    them); a tick is *late* when it starts more than ``late_fraction`` of a period after its
    nominal time.
    """

    __slots__ = ("period_ns", "t0", "last", "ticks", "missed", "late", "late_ns", "_late_thr")

    def __init__(self, period_ns: int, late_fraction: float = 0.5):
        self.period_ns = int(period_ns)
        self.t0 = None
        self.last = -1
        self.ticks = 0
        self.missed = 0
        self.late = 0
        self.late_ns = Samples(10_000)
        self._late_thr = late_fraction * period_ns

    def start(self, t0_ns: int) -> None:
        self.t0 = t0_ns
        self.last = 0

    def tick(self, now_ns: int) -> int:
        """Record a tick at ``now_ns``; returns the period index it belongs to."""
        if self.t0 is None:
            self.start(now_ns)
            self.ticks = 1
            return 0
        rel = now_ns - self.t0
        j = rel // self.period_ns
        if j > self.last + 1:
            self.missed += j - self.last - 1
        lateness = rel - j * self.period_ns
        self.late_ns.add(lateness)
        if lateness > self._late_thr:
            self.late += 1
        if j > self.last:
            self.last = j
        self.ticks += 1
        return j

    def summary(self, now_ns: int | None = None) -> dict:
        periods = max(self.last + 1, 1)
        out = {"ticks": self.ticks, "periods": periods, "missed": self.missed, "late": self.late,
               "missed_share": self.missed / periods, "late_share": self.late / periods}
        if self.t0 is not None:
            now_ns = time.monotonic_ns() if now_ns is None else now_ns
            out["rate"] = self.ticks / max((now_ns - self.t0) * 1e-9, 1e-9)
        return out


def cpu_times():
    """The machine's aggregate CPU times from /proc/stat (the ``cpu`` line, in clock ticks):
    ``(steal, total)``, total without guest time (already counted in user); None where there is no
    /proc/stat. Steal is the time the hypervisor ran something else while this VM wanted a CPU."""
    try:
        with open("/proc/stat", "rb") as f:
            line = f.readline().split()
    except OSError:
        return None
    if not line or line[0] != b"cpu":
        return None
    v = [int(x) for x in line[1:]]
    v += [0] * (10 - len(v))
    total = sum(v[:8])            # user nice system idle iowait irq softirq steal
    return v[7], total


class StealMeter:
    """CPU steal of the host over an interval: ``start()``, ``stop()``, ``share`` (0..1, None if
    unknown). On a VM every wall-clock figure means little without it (docs/BENCHMARKS.md)."""

    __slots__ = ("_t0", "_t1")

    def __init__(self):
        self._t0 = self._t1 = None

    def start(self) -> None:
        self._t0 = cpu_times()
        self._t1 = None

    def stop(self) -> None:
        self._t1 = cpu_times()

    @property
    def share(self):
        a, b = self._t0, self._t1 if self._t1 is not None else cpu_times()
        if a is None or b is None or b[1] <= a[1]:
            return None
        return (b[0] - a[0]) / (b[1] - a[1])


def cpu_steal() -> tuple | None:
    """Each CPU's steal so far from /proc/stat (the ``cpuN`` lines), in clock ticks; None where
    there is no /proc/stat."""
    try:
        with open("/proc/stat", "rb") as f:
            lines = f.read().split(b"\n")
    except OSError:
        return None
    out = [int(ln.split()[8]) for ln in lines[1:]
           if ln[:3] == b"cpu" and ln[3:4].isdigit() and len(ln.split()) > 8]
    return tuple(out) or None


class StealTimeline:
    """Each CPU's steal over time, sampled by the caller (``sample()``, e.g. from a poll loop every
    few tens of ms): the run's share hides a host holding one vCPU for a tenth of a second, the
    time a command watchdog allows, which is what stops a loop whose thread sits on that vCPU.

    ``burst(window)``: the most one CPU lost within ``window`` s; ``within(t0, t1)``: what each CPU
    lost between the samples around ``[t0, t1]`` (CLOCK_MONOTONIC ns, the clock of
    ``time.monotonic_ns`` in every process). Resolution: the samples' spacing and /proc/stat's
    clock tick (10 ms)."""

    __slots__ = ("t", "steal", "_tick", "_read")

    def __init__(self, read=cpu_steal):
        self._read = read
        self._tick = 1.0 / os.sysconf("SC_CLK_TCK")
        self.t: list = []
        self.steal: list = []

    def sample(self, now_ns: int | None = None) -> None:
        v = self._read()
        if v is not None:
            self.t.append(time.monotonic_ns() if now_ns is None else now_ns)
            self.steal.append(v)

    def burst(self, window: float) -> dict | None:
        """``{"seconds", "cpu", "at"}``: the most steal of one CPU between two samples at most
        ``window`` s apart (``at``: monotonic s of the first), None with fewer than two samples."""
        t, s, w = self.t, self.steal, int(window * 1e9)
        best = None
        j = 0
        for i in range(len(t)):
            j = max(j, i)
            while j + 1 < len(t) and t[j + 1] - t[i] <= w:
                j += 1
            if j == i:
                continue
            for c, (a, b) in enumerate(zip(s[i], s[j])):
                if best is None or b - a > best[0]:
                    best = (b - a, c, t[i])
        if best is None:
            return None
        return {"seconds": best[0] * self._tick, "cpu": best[1], "at": best[2] * 1e-9}

    def within(self, t0_ns: int, t1_ns: int) -> list | None:
        """Seconds each CPU lost from the last sample at or before ``t0_ns`` to the first at or
        after ``t1_ns`` (the nearest ones where the timeline does not reach)."""
        t = self.t
        if len(t) < 2:
            return None
        i = max(bisect.bisect_right(t, t0_ns) - 1, 0)
        j = min(bisect.bisect_left(t, t1_ns), len(t) - 1)
        if j <= i:
            j = min(i + 1, len(t) - 1)
        return [(b - a) * self._tick for a, b in zip(self.steal[i], self.steal[j])]

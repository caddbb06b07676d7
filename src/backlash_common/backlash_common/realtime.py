"""Real-time scheduling of a node's process as ros2_control does it, and an absolute-deadline sleep.

:func:`apply_realtime` gives SCHED_FIFO (``thread_priority``) and the affinity
(``cpu_affinity``) to the calling thread, the node's loop, as ros2_control's controller_manager
does to its update thread (the middleware's threads: SCHED_RR below it, see there why), and
locks the process's memory (``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``), holds a
PM QoS CPU latency request (``cpu_dma_latency``: :class:`CpuLatencyRequest`) and gives the loop
thread a timer slack of :data:`TIMER_SLACK_NS` (:func:`set_timer_slack`). Where the OS refuses
(no privilege, a CPU this process may not use) it warns once and goes on, as ros2_control's
``controller_manager`` does. :func:`sleep_until` sleeps to an absolute CLOCK_MONOTONIC time
(``clock_nanosleep(TIMER_ABSTIME)``): a loop on absolute deadlines never accumulates drift;
:func:`wait_until` the same with an optional busy-waited margin before the deadline.

No ROS here; the nodes call it with their logger's ``warning``.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import re
import struct
import threading
import time

_libc = None
_TS = None


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _lib():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        _libc.clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                          ctypes.c_void_p]
        _libc.mlockall.argtypes = [ctypes.c_int]
        _libc.prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    return _libc


CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

#: timer slack of the loop thread (ns). Linux lets a normal thread's timed sleep end up to its
#: slack late (default 50 us, to batch wake-ups); a SCHED_FIFO thread has none. So where FIFO is
#: refused or off, a 4 kHz deadline sleep on this VM (no CPU latency request) ended 78-81 us late
#: in the median, p99 122-186 us, against 28-35 and 66-83 us at 1 ns (docs/BENCHMARKS.md).
#: Unprivileged: a thread may set its own.
TIMER_SLACK_NS = 1


def sleep_until(t_ns: int) -> None:
    """Sleep until CLOCK_MONOTONIC (``time.monotonic_ns()``) reaches ``t_ns`` (absolute; returns at
    once if it has passed; a signal ends the sleep early so that its handler runs)."""
    global _TS
    lib = _lib()
    if _TS is None:
        _TS = _Timespec()
    _TS.tv_sec, _TS.tv_nsec = divmod(int(t_ns), 1_000_000_000)
    lib.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(_TS), None)


def wait_until(t_ns: int, margin_ns: int = 0) -> int:
    """Wait until CLOCK_MONOTONIC reaches ``t_ns``; returns the time of return (``now < t_ns``:
    a signal ended the sleep). With ``margin_ns`` > 0 it sleeps to ``t_ns - margin_ns`` and
    busy-waits the rest ("sleep, then spin"), so it returns on time whenever the kernel's wake-up
    latency is below the margin, at the cost of the CPU spent spinning."""
    sleep_until(t_ns - margin_ns)
    now = time.monotonic_ns()
    if margin_ns and t_ns - margin_ns <= now < t_ns:
        while now < t_ns:
            now = time.monotonic_ns()
    return now


#: SCHED_RR priority of the middleware's threads when the loop runs at SCHED_FIFO (0: leave them)
MIDDLEWARE_PRIORITY = 1
#: the middleware's reception threads, by name: Fast DDS's one per transport port (``dds.shm.7411``,
#: ``dds.udp.7411``; not its SHM watchdog ``dds.shm.wdog``)
RECEPTION_THREAD = re.compile(r"dds\.(shm|udp)\.[0-9]+")


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def _thread_name(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return ""


#: the kernel's PM QoS CPU latency interface
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


class CpuLatencyRequest:
    """A PM QoS CPU latency request of ``us`` microseconds (``/dev/cpu_dma_latency``): while it is
    held no CPU of the machine enters an idle state whose wake-up takes longer (0: idle CPUs poll
    instead of halting, as cyclictest asks). Measured on this VM (cpuidle driver haltpoll): a
    4 kHz clock_nanosleep loop's lateness p99 55-73 -> 28-36 us; the whole wall loop's tick
    jitter p99 42-79 -> 24-37 us and its CPU per period 20-30 % lower (docs/BENCHMARKS.md). The
    kernel drops the request when the file is closed: :meth:`release`, or the process's exit
    (also a crash). Raises OSError where the OS refuses (the file is root's)."""

    def __init__(self, us: int, path: str = CPU_DMA_LATENCY):
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
        try:
            os.write(fd, struct.pack("=i", int(us)))      # the kernel reads one s32
        except OSError:
            os.close(fd)
            raise
        self.us = int(us)
        self._fd = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


#: this process's request (one suffices: it covers every CPU); replaced by a later apply_realtime
_latency_request: CpuLatencyRequest | None = None


def apply_realtime(priority: int, cpus, lock_memory: bool, warn=None, cpu_dma_latency: int = -1,
                   latency_path: str = CPU_DMA_LATENCY, reception_above: bool = False) -> dict:
    """Apply the real-time settings, as ros2_control's controller_manager does, to the calling
    thread (the node's loop); returns what was applied:
    ``{"thread_priority": p or 0, "cpu_affinity": [cpus] or None, "lock_memory": bool}``, and with
    ``cpu_dma_latency`` >= 0 ``"cpu_dma_latency"``: the request held (us) or None (refused).

    Only the loop thread gets SCHED_FIFO (with SCHED_RESET_ON_FORK, so that threads it creates
    later do not inherit it) and the affinity; the process's other threads (the middleware's)
    get SCHED_RR at :data:`MIDDLEWARE_PRIORITY`, above the machine's normal load and below every
    loop, time-sliced among themselves (``"middleware_threads"``: how many). Measured: with Fast
    DDS's threads at SCHED_FIFO at the loop's priority, pinned to the loop's CPU, its
    asynchronous writer thread once spun at 92 % of the CPU while every other thread of the
    process at its priority starved (FIFO does not time-slice), and the loop blocked on a mutex:
    a livelock. ``priority`` 0 leaves normal scheduling; ``cpus`` None or empty leaves the
    affinity; ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the process;
    ``cpu_dma_latency`` >= 0: the process holds a :class:`CpuLatencyRequest` (-1: none; a previous
    request of this process is released first); ``reception_above`` (a loop that the arrival of a
    message wakes: a controller's, trigger sample): the middleware's reception threads
    (:data:`RECEPTION_THREAD`) at SCHED_RR one above the loop (``"reception_threads"``: how many),
    so that the loop a delivery wakes does not preempt the delivery (measured, 6 of 6 alternations
    in a wall run: the controller 6-17 us of CPU per period cheaper; the plant, whose loop takes
    its commands at its tick, was dearer with it: docs/BENCHMARKS.md). The thread's timer slack becomes
    :data:`TIMER_SLACK_NS` (``"timer_slack_ns"``: what the kernel then reports, None where it
    refuses). Every refusal is reported once through ``warn(text)`` and the node goes on
    without it."""
    warn = warn or (lambda text: None)
    out = {"thread_priority": 0, "cpu_affinity": None, "lock_memory": False,
           "timer_slack_ns": set_timer_slack(TIMER_SLACK_NS, warn)}
    if cpus:
        cpus = sorted(set(int(c) for c in cpus))
        try:
            allowed = os.sched_getaffinity(0)
        except (AttributeError, OSError):
            allowed = set(cpus)
        usable = [c for c in cpus if c in allowed]
        if len(usable) < len(cpus):
            warn(f"cpu_affinity {cpus}: CPUs {sorted(set(cpus) - set(usable))} are not available to this "
                 f"process (allowed: {sorted(allowed)}); " + ("not pinned" if not usable else f"pinned to {usable}"))
        if usable:
            try:
                os.sched_setaffinity(threading.get_native_id(), usable)
                out["cpu_affinity"] = usable
            except (OSError, AttributeError) as exc:
                warn(f"cpu_affinity {cpus}: refused by the OS ({exc}); not pinned")
    if priority > 0:
        me = threading.get_native_id()
        try:
            policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(me, policy, os.sched_param(priority))
            out["thread_priority"] = priority
        except (OSError, AttributeError) as exc:
            warn(f"thread_priority {priority}: SCHED_FIFO refused by the OS ({exc}); normal scheduling")
        if out["thread_priority"] and MIDDLEWARE_PRIORITY:
            # the middleware's threads: round robin at the lowest real-time priority, above the
            # machine's normal load (a command waiting for its receive thread is a missed deadline)
            # but below every loop, and time-sliced among themselves (no livelock); with
            # reception_above its reception threads just above the loop they wake (they block on
            # their transport between messages: nothing there spins)
            n = n_rx = 0
            above = reception_above and priority < 99
            for t in _threads():
                if t == me:
                    continue
                rx = above and RECEPTION_THREAD.fullmatch(_thread_name(t)) is not None
                try:
                    os.sched_setscheduler(t, os.SCHED_RR, os.sched_param(priority + 1 if rx else MIDDLEWARE_PRIORITY))
                    n += 1
                    n_rx += rx
                except (OSError, AttributeError):
                    pass
            out["middleware_threads"] = n
            if reception_above:
                out["reception_threads"] = n_rx
    if lock_memory:
        lib = _lib()
        if lib.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            warn(f"lock_memory: mlockall refused by the OS ({os.strerror(err)}); memory not locked")
        else:
            out["lock_memory"] = True
    if cpu_dma_latency >= 0:
        global _latency_request
        if _latency_request is not None:
            _latency_request.release()
            _latency_request = None
        try:
            _latency_request = CpuLatencyRequest(cpu_dma_latency, latency_path)
            out["cpu_dma_latency"] = cpu_dma_latency
        except OSError as exc:
            warn(f"cpu_dma_latency {cpu_dma_latency}: {latency_path} refused by the OS ({exc.strerror}); "
                 "CPUs keep their idle states")
            out["cpu_dma_latency"] = None
    return out


def set_timer_slack(ns: int, warn=None):
    """Set the calling thread's timer slack to ``ns`` (> 0) nanoseconds; returns the slack the
    kernel then reports, or None where it refuses (one line through ``warn``)."""
    lib = _lib()
    if lib.prctl(PR_SET_TIMERSLACK, int(ns), 0, 0, 0) != 0:
        if warn is not None:
            warn(f"timer slack {ns} ns: refused by the OS ({os.strerror(ctypes.get_errno())}); "
                 "timed sleeps may end up to 50 us late")
        return None
    return int(lib.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))


def current_policy() -> dict:
    """This thread's scheduling policy and priority, and the process's affinity (for reports)."""
    try:
        pol = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
        aff = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return {}
    return {"policy": {os.SCHED_FIFO: "fifo", os.SCHED_OTHER: "other"}.get(pol, str(pol)),
            "priority": prio, "cpus": aff}

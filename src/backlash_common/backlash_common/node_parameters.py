"""The catalogue of the node parameters that several nodes declare: one :class:`P` each.

The plant, the controllers (``ControllerNode.COMMON_PARAMS``) and the profile node compose their
parameter tuples from these specifications plus their own. Where a node needs its own wording or
default it derives it with :meth:`P.variant` (e.g. ``max_torque``: the plant refuses, the
controllers clamp), so that name, type, unit and range are stated here only. ``SHARED`` maps
name -> specification; tests/test_nodes_doc.py checks that every parameter declared by more than
one node comes from here.

Bounds, chosen once for every node:

- guard magnitudes (``max_torque``, ``max_load_torque``, and the controllers' ``max_speed``):
  > 0 and <= 1e6 (N m, rad/s): refusing or clamping beyond a million is no guard any more;
- ``period``: > 0 and <= 1 s; ``steps``: -1 (the scenario's), 0 (unlimited) up to 2^31 - 1, so
  that with period <= 1 s every sample stamp fits a ``builtin_interfaces/Time`` (int32 seconds);
- ``diagnostics_period``: > 0 and <= 3600 s; ``ack_timeout``: 0 to 60 s (wall time at exit);
  ``ack_every``: 0 (never) to 100000 steps;
- subscriber counts to wait for (plant, profile, ``wait_for_recorder``): 0 to 1000;
- ``control_delay``: -1 (the scenario's; on the wall clock at least :data:`WALL_CONTROL_DELAY`) up
  to the scenario's ``MAX_CONTROL_DELAY`` samples;
- real-time scheduling (wall clock only), ros2_control's names: ``thread_priority`` 0 (normal
  scheduling) or 1 to 99 (SCHED_FIFO), default 50 as ros2_control's; ``cpu_affinity`` CPU
  numbers 0 to 1023, unset = no pinning; ``lock_memory`` (mlockall), default true;
- ``autostart`` (the managed nodes, :mod:`backlash_common.managed_node`): true = configure and
  activate at start-up (``ros2 run`` as before), false = wait in the unconfigured state for the
  lifecycle services (``backlash run`` drives the transitions).
"""
from __future__ import annotations

from .parameters import CLOCK_MODES, NodeConfigError, P
from .plant_params import MIN_PERIOD, SAMPLE_PERIOD
from .scenario import MAX_CONTROL_DELAY

#: upper bound of the guard magnitudes (N m, rad/s)
MAX_GUARD = 1e6
#: upper bound of ``steps``: the last stamp (<= steps * 1 s) fits int32 seconds
MAX_STEPS = 2 ** 31 - 1
#: upper bound of the "wait for this many subscribers" parameters
MAX_SUBSCRIBERS = 1000
#: the computational delay of the wall clock when neither the parameter nor the scenario sets
#: one >= 1: two periods. Measured on the 2-vCPU project machine (docs/BENCHMARKS.md, "Wall
#: clock"): the plant -> controller -> plant round trip has a median of about 0.13 ms and a p99
#: of 0.3-0.35 ms, so a one-period deadline (0.25 ms) is missed on several % of the samples and a
#: two-period one (0.5 ms) on well under 1 % while the host's CPU steal is low
WALL_CONTROL_DELAY = 2


def subscriber_count(name: str, description: str) -> P:
    """A "wait for this many matched subscriptions" parameter (0 = do not wait)."""
    return P(name, 0, description, ge=0, le=MAX_SUBSCRIBERS)


AUTOSTART = P("autostart", True, "managed node: true = configure and activate at start-up (a bad parameter "
              "ends the process: one line, exit 2); false = start unconfigured and wait for the lifecycle "
              "services (change_state: configure, activate, deactivate, cleanup, shutdown)")
CLOCK = P("clock", "sim", "sim: lockstep on simulated time; wall: free-running 4 kHz wall timer",
          choices=CLOCK_MODES)
SCENARIO = P("scenario", "", "scenario YAML (path, or name of a file in scenarios/)")
PERIOD = P("period", SAMPLE_PERIOD, "sampling period tau, a whole number of nanoseconds; must equal "
           "the scenario's", unit="s", ge=MIN_PERIOD, le=1.0)
STEPS = P("steps", -1, "samples to run: -1 = the scenario's duration (unlimited without a scenario), "
          "0 = unlimited", ge=-1, le=MAX_STEPS)
INITIAL_TORQUE = P("initial_torque", 0.0, "motor torque before the first sample when there is no "
                   "scenario (the scenario's initial torque otherwise)", unit="N m")
WAIT_FOR_PROFILE = P("wait_for_profile", False, "sim clock: use the profile values at t_k only once "
                     "/profile_horizon proves every profile message up to t_k has arrived "
                     "(deterministic; needs profile_node)")
MAX_TORQUE = P("max_torque", 20.0, "limit of the motor torque command magnitude", unit="N m",
               gt=0.0, le=MAX_GUARD)
MAX_LOAD_TORQUE = P("max_load_torque", 100.0, "/load_torque values whose magnitude exceeds this are "
                    "refused", unit="N m", gt=0.0, le=MAX_GUARD)
DIAGNOSTICS_PERIOD = P("diagnostics_period", 1.0, "period of the /diagnostics summary (on the node's "
                       "clock: simulated time with the sim clock)", unit="s", gt=0.0, le=3600.0)
ACK_TIMEOUT = P("ack_timeout", 2.0, "at exit, wait at most this long (wall time) for every reader to "
                "acknowledge what the node sent (a recorder must not lose the end of a run)", unit="s",
                ge=0.0, le=60.0)
ACK_EVERY = P("ack_every", 0, "sim clock: every this many steps, wait (at most ack_timeout) until every "
              "reader acknowledged what the node sent so far (back-pressure against transport losses; "
              "each wait costs up to a writer heartbeat period, so 50 steps cut 2500 steps/s to 1000); "
              "0 = never", ge=0, le=100000)

CONTROL_DELAY = P("control_delay", -1, "computational delay N in samples: the command computed from "
                  "sample k acts over [t_{k+N}, t_{k+N+1}); -1 = the scenario's control_delay (0 without "
                  f"one) on the sim clock, on the wall clock the scenario's if >= 1, else {WALL_CONTROL_DELAY}; "
                  "0 is refused on the wall clock (a real loop cannot apply u_k at t_k)",
                  ge=-1, le=MAX_CONTROL_DELAY)
THREAD_PRIORITY = P("thread_priority", 50, "wall clock: SCHED_FIFO priority of the node's threads "
                    "(ros2_control's name and default); 0 = normal scheduling. Refused by the OS (no "
                    "privilege): one warning, normal scheduling", ge=0, le=99)
CPU_AFFINITY = P("cpu_affinity", None, "wall clock: CPUs the node's threads may run on (ros2_control's "
                 "name); unset = any. CPUs this process may not use: one warning, not pinned",
                 kind="integer[]", ge=0, le=1023)
LOCK_MEMORY = P("lock_memory", True, "wall clock: lock the process's memory in RAM (mlockall, no page "
                "faults in the loop; ros2_control's name). Refused by the OS: one warning, unlocked")
CPU_DMA_LATENCY = P("cpu_dma_latency", -1, "wall clock: hold a PM QoS CPU latency request of this many "
                    "us (/dev/cpu_dma_latency, as cyclictest does) while the process runs: no CPU enters an "
                    "idle state that takes longer to wake from (0 = idle CPUs poll; the request covers every "
                    "CPU of the machine); -1 = none. Refused by the OS (no privilege): one warning, none",
                    unit="us", ge=-1, le=10_000_000)

RECORD_BATCH = P("record_batch", 0.0, "hand every message the node publishes on the per-sample topics "
                 "(topics.BATCHED) also to the recorder in backlash_msgs/RecordBatch messages on record_batch, "
                 "one batch once its oldest message is this old or it holds record_batch.MAX_ENTRIES messages (the recorder's from_batches parameter then "
                 "takes those topics from there, with no reader of its own on them); a topic with no "
                 "reader is then not published on DDS at all; 0 = off", unit="s", ge=0.0, le=10.0)

WAIT_FOR_RECORDER = subscriber_count(
    "wait_for_recorder", "with record_batch: start (the plant: publish sample 0; a controller: answer "
    "it) only once record_batch has this many matched readers (backlash run: the recorder); batches "
    "are transient-local, but a reader the graph shows may not be matched yet, and a history never "
    "matched leaves with the process")

RECEIVE = P("receive", "executor", "how the node, run as its own process, receives the messages it waits "
            "for: executor = callbacks on the EventsExecutor; waitset = the node's loop waits on an rcl "
            "wait set and takes each message itself (no consistent difference measured here: "
            "docs/BENCHMARKS.md; the plant on the wall clock always takes its commands at its ticks, "
            "without either)", choices=("executor", "waitset"))

#: name -> the one specification of each shared parameter
SHARED = {s.name: s for s in (AUTOSTART, CLOCK, SCENARIO, PERIOD, STEPS, INITIAL_TORQUE, WAIT_FOR_PROFILE, MAX_TORQUE,
                              MAX_LOAD_TORQUE, DIAGNOSTICS_PERIOD, ACK_TIMEOUT, ACK_EVERY, CONTROL_DELAY,
                              RECEIVE, RECORD_BATCH, WAIT_FOR_RECORDER, THREAD_PRIORITY, CPU_AFFINITY, LOCK_MEMORY, CPU_DMA_LATENCY)}
#: the real-time scheduling parameters, in the order the nodes declare them
REALTIME = (THREAD_PRIORITY, CPU_AFFINITY, LOCK_MEMORY, CPU_DMA_LATENCY)


def period_ns(period: float, scenario) -> int:
    """Parameter ``period`` [s] in nanoseconds (the stamps are k * period_ns); NodeConfigError
    where it differs from the scenario's or is not a whole number of nanoseconds."""
    if scenario is not None and abs(scenario.period - period) > 1e-15:
        raise NodeConfigError(f"parameter 'period' = {period!r}: differs from the scenario's period "
                              f"{scenario.period!r} s")
    ns = int(round(period * 1e9))
    if abs(ns - period * 1e9) > 1e-3:
        raise NodeConfigError(f"parameter 'period' = {period!r}: must be a whole number of nanoseconds")
    return ns


def effective_delay(value: int, scenario, clock: str) -> int:
    """The computational delay a node runs with: parameter ``control_delay`` = ``value`` (-1: the
    scenario's, see :data:`CONTROL_DELAY`) on ``clock``; NodeConfigError for 0 on the wall clock."""
    if value == -1:
        n = int(getattr(scenario, "control_delay", 0) or 0) if scenario is not None else 0
        if clock == "wall" and n < 1:
            n = WALL_CONTROL_DELAY
        return n
    if clock == "wall" and value == 0:
        raise NodeConfigError("parameter 'control_delay' = 0: must be >= 1 on the wall clock (a real loop "
                              "cannot apply the command of sample k at t_k)")
    return int(value)

"""``plant_node``: the simulated drive train (BacklashPlant) as a ROS 2 node.

Publishes ``joint_states``, ``gear_state``, ``gear_events`` (only when events happened),
``/clock`` (sim clock, ``publish_clock``) and ``/diagnostics``; subscribes ``motor_torque_command``,
``load_torque`` and (``wait_for_profile``) ``profile_horizon``. Names are relative (the node's
namespace applies; ``/clock`` and ``/diagnostics`` are global). Layouts: docs/INTERFACES.md.

Computational delay N (``control_delay``): the command computed from sample k (stamped t_k) acts
over [t_{k+N}, t_{k+N+1}); the initial torque before t_N (:mod:`backlash_plant.command_schedule`).

Sim clock (default), lockstep: the plant publishes sample k (state x_k stamped t_k, then
``/clock`` = t_k) and steps from k to k+1 as soon as the torque of that interval is known: the
command stamped t_{k-N} (for k < N the initial torque, but never before the first command
has arrived: the plant resends sample 0 every ``resend_period`` until then, the first message
can be lost while discovery settles) and T_l(t_k) (the latest ``/load_torque`` with stamp <= t_k).
With N >= 1 it runs up to N samples ahead of the controller. After the last step it waits for the
commands of the samples it will never apply (the bag gets every computed command). Watchdog on
simulated time: the plant waits for the command due at most ``sim_wait_timeout`` seconds of wall
time; then it steps anyway under the rule below. A restarted controller: while the command due is
late the plant resends its current sample every ``resend_period``; the new controller answers it,
and a command newer than the one due (commands of one controller arrive in order, so the due one
never will) makes the plant step on at once, holding, instead of waiting for the watchdog.

Wall clock: the plant's tick is the sampling clock. Tick k is at t0 + k * period on CLOCK_MONOTONIC
(``wall_loop`` deadline: the process's own loop sleeps to absolute deadlines and takes pending
commands without an executor; timer: a 4 kHz rclpy timer, also what an in-process node gets). At
tick k the plant publishes x_k, applies the command of sample k-N if it has arrived (the deadline
is met), otherwise (a deadline miss, counted) the entry for that sample of the newest closed-loop
plan that came with a command (the MPC's ``command_plan``), else the newest command that has
arrived or the one it holds, and steps to x_{k+1}. Zero torque only once the held command has
outlived its interval by more than ``command_timeout``: a stale-command watchdog (default 0.1 s, as drives' and ros2_control's
command timeouts: it detects a controller that stopped, not a late sample). Ticks that came late
are caught up (at most ``max_catchup`` per tick; every sample is published, of a catch-up longer
than ``catchup_publish`` only the newest max(1, N - 1)). gear_state goes out
every ``gear_state_every`` samples and on a mode change, so that one message is published per
period. Real-time scheduling: ``thread_priority``, ``cpu_affinity``, ``lock_memory``, ``cpu_dma_latency``.
Round-trip latency (sample published -> command for it received) is measured in both modes.
"""
from __future__ import annotations

import gc
import json
import time

import numpy as np
from backlash_msgs.msg import GearEvents, GearState, ProfileHorizon
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from backlash_common import topics as T
from backlash_common.cdr import (CdrTemplate, ClockTemplate, GearStateCdr, gear_events_cdr,
                                 parse_motor_torque_command_raw)
from backlash_common.command_gate import CommandGate
from backlash_common.command_plan import parse_motor_torque_command_plan_raw
from backlash_common.diagnostics import diag_array, diag_status, flatten
from backlash_common.input_subscription import InputSubscription
from backlash_common import node_parameters as N
from backlash_common.managed_node import ManagedNode, declare_once
from backlash_common.node_clock import SimTime
from backlash_common.refusals import Refusals
from backlash_common.parameters import NodeConfigError, P, load_scenario_param
from backlash_common.profile_sync import ProfileSync, Schedule, checked_profile_value
from backlash_common.realtime import apply_realtime, wait_until
from backlash_common.runner import run_node, wait_acked
from backlash_common.stats import Samples, StealMeter, Throttle, TickStats
from backlash_common.plant_params import SAMPLE_PERIOD, PlantParams
from .command_schedule import LATE, CommandSchedule
from .plant import BacklashPlant
from .sensors import Encoders
from backlash_common.validation import ConfigError

NODE_NAME = "plant"
#: command_timeout's default: a communication watchdog, as drives and ros2_control have (an EtherCAT
#: SyncManager watchdog defaults to 100 ms; ros2_control's diff_drive_controller cmd_vel_timeout is
#: 0.5 s), far above any deadline: 400 periods at 4 kHz, and 5x the 21 ms stalls this VM shows
COMMAND_TIMEOUT = 0.1
#: the watchdog stretches the stats list (each trip still counts in watchdog_trips)
MAX_STRETCHES = 16
WALL_LOOPS = ("deadline", "timer")
#: backlash run --wake-margin sets it
WAKE_MARGIN = P("wake_margin", 0.0, "wall clock, deadline loop: sleep to this much before each tick's "
                "deadline and busy-wait the rest, so that the tick starts on time whenever the kernel's "
                "wake-up latency is below it (measured: tick jitter p99 38-55 -> 1-37 us for about 20 us "
                "more CPU per period); 0 = sleep to the deadline", unit="s", ge=0.0, le=0.01)

PARAMS = (
    N.AUTOSTART,
    N.CLOCK.variant(description="sim: lockstep on simulated time, the plant publishes /clock and steps "
                    "when the torque of the current interval is known; wall: the plant's tick is the "
                    "sampling clock (4 kHz on absolute deadlines), late commands held"),
    N.SCENARIO.variant(description="scenario YAML (path, or name of a file in scenarios/) giving the plant "
                       "parameters, the initial state, the initial torque, the number of steps and the "
                       "control delay; empty: Table 1, at rest"),
    P("plant_params", "", "YAML file of PlantParams fields overriding the scenario's (or Table 1) for "
      "the simulated plant only (the controllers' design model keeps the scenario's: model error)"),
    P("x0", None, "initial state [w_m, w_l, th_m, th_l, th_b] (rad/s, rad); unset: the scenario's "
      "initial state, or at rest mid-gap", kind="double[]"),
    N.INITIAL_TORQUE.variant(description="torque reported in the effort of sample 0 when x0 is set or there "
                             "is no scenario (the scenario's initial torque otherwise); it acts until t_N"),
    N.PERIOD,
    N.STEPS.variant(description="steps to run, then stop: -1 = the scenario's duration (unlimited without "
                    "a scenario), 0 = unlimited"),
    N.CONTROL_DELAY,
    P("command_timeout", COMMAND_TIMEOUT, "watchdog: once the command being held has outlived its own "
      "interval by more than this (simulated time: the command of sample j acts over [t_{j+N}, "
      "t_{j+N+1}), and is held while no newer one is there), zero torque instead, reported; a "
      "stale-command watchdog as drives and ros2_control have, not a deadline detector",
      unit="s", ge=0.0, le=3600.0),
    P("sim_wait_timeout", 1.0, "sim clock: wall time the plant waits for the command due before "
      "stepping without it (watchdog); 0 = wait forever", unit="s", ge=0.0, le=3600.0),
    P("resend_period", 0.1, "sim clock: until the first valid command arrives, and while the command due "
      "is late by this much, republish the current sample this often (wall time; a controller that "
      "missed it, e.g. restarted, then answers it)", unit="s", gt=0.0, le=60.0),
    N.MAX_TORQUE.variant(description="commands whose magnitude exceeds this are refused (never applied)"),
    N.MAX_LOAD_TORQUE,
    N.WAIT_FOR_PROFILE.variant(description="sim clock: use T_l(t_k) only once /profile_horizon proves every "
                               "/load_torque message up to t_k has arrived (deterministic; needs "
                               "profile_node); wall clock: only the start waits for the profile"),
    N.subscriber_count("wait_for_subscribers", "publish sample 0 only once /joint_states has this many "
                       "matched subscriptions (and /motor_torque_command a publisher)"),
    P("start_delay", 0.0, "extra wall time to wait after the start conditions hold", unit="s",
      ge=0.0, le=60.0),
    P("exit_when_done", False, "exit the process once the last step is done"),
    N.ACK_TIMEOUT,
    N.ACK_EVERY,
    P("wall_loop", "deadline", "wall clock: deadline = the process's own loop on absolute deadlines "
      "(clock_nanosleep), commands taken without an executor; timer = a 4 kHz rclpy timer (what a "
      "plant spun by someone else's executor, e.g. in-process, always gets)", choices=WALL_LOOPS),
    WAKE_MARGIN,
    N.RECEIVE,
    N.RECORD_BATCH,
    N.WAIT_FOR_RECORDER,
    P("max_catchup", 400, "wall clock: at most this many steps in one late tick (each published); "
      "older missed periods are dropped from the timeline (counted)", ge=1, le=100000),
    P("catchup_publish", 8, "wall clock: a tick more than this many periods late steps the missed "
      "samples but publishes only the newest max(1, control_delay - 1), whose commands can still be on "
      "time (the others counted: unpublished_samples), so that the plant catches "
      "up (with record_batch the others still go to the recorder: the bag has every sample); 0 = "
      "publish every sample", ge=0, le=100000),
    P("gear_state_every", 40, "wall clock: publish gear_state every this many samples and on every "
      "mode change (1 = every sample; the sim clock publishes every sample)", ge=1, le=100000),
    N.DIAGNOSTICS_PERIOD,
    P("publish_clock", True, "sim clock: publish /clock (global) with every sample, for use_sim_time "
      "nodes; false when several plants share a DDS domain (one /clock only; backlash run --namespace). "
      "Lockstep never needs it: every node follows the sample stamps"),
    P("command_source", "", "one commander: commands are applied only while exactly one publisher is "
      "matched on motor_torque_command and, if this names a node (mpc, or fully qualified /drive1/mpc), "
      "only while it is that node; otherwise every command is refused (the last valid one is held "
      "for command_timeout, then zero torque) until the graph is back to one commander"),
) + N.REALTIME

class PlantNode(Refusals, ManagedNode):
    """The simulated plant; see the module docstring for the protocol.

    ``own_loop``: the node runs in its own process (``main``): :meth:`spin_loop` then runs the
    wall clock's deadline loop and applies the real-time settings. An in-process node (spun by
    someone else's executor) uses the 4 kHz timer and leaves the process's scheduling alone.

    A managed node (backlash_common.managed_node): configure validates the parameters and builds
    the plant, its topics and serialized templates; activate starts the loop (start conditions,
    sample 0, stepping). Inactive, the plant does not step and publishes nothing: simulated time
    stands still (wall clock: the sampling clock stops), no torque acts (zero torque, as a
    disabled drive), commands offered are refused and counted (``inactive_commands``); it says so
    at the deactivation (log, /diagnostics). Re-activated it goes on from the same sample (wall
    clock: the next tick one period after the activation)."""

    def __init__(self, context=None, node_name: str = NODE_NAME, own_loop: bool = False, **kwargs):
        super().__init__(node_name, context=context, **kwargs)
        self.own_loop = own_loop
        self._house_timer = self._wall_timer = None
        self._was_armed = False
        self.autostart_now()

    def configure(self) -> None:
        """on_configure: the parameters checked, the plant, its topics and templates built."""
        own_loop = self.own_loop
        p = declare_once(self, PARAMS)
        self.cfg = p
        self.sim = p["clock"] == "sim"
        self.finished = False           # run_node exits when True (exit_when_done)
        self.done = False               # the last step is done (and, sim, every command is in)
        self.exit_code = 0
        self.linger = 0.3 if p["exit_when_done"] else 0.0
        sc = load_scenario_param(p["scenario"])
        params = sc.plant if sc is not None else PlantParams()
        if p["plant_params"]:
            try:
                params = PlantParams.from_dict({**params.to_dict(), **_yaml_fields(p["plant_params"])})
            except ConfigError as exc:
                raise NodeConfigError(f"parameter 'plant_params' = {p['plant_params']!r}: {exc}") from None
        self.period = period = p["period"]
        self.period_ns = N.period_ns(period, sc)
        if p["x0"] is not None:
            x0 = p["x0"]
            if len(x0) != 5:
                raise NodeConfigError(f"parameter 'x0' = {x0!r}: must be 5 numbers [w_m, w_l, th_m, th_l, th_b]")
            if abs(x0[4]) > params.alpha:
                raise NodeConfigError(f"parameter 'x0' = {x0!r}: th_b must lie in [-alpha, alpha] = "
                                      f"[{-params.alpha:g}, {params.alpha:g}] rad")
            x0, u_init = np.asarray(x0, float), p["initial_torque"]
        elif sc is not None:
            x0, u_init = sc.initial_state()
        else:
            x0, u_init = np.zeros(5), p["initial_torque"]
        if abs(u_init) > p["max_torque"]:
            raise NodeConfigError(f"initial torque {u_init!r} N m exceeds max_torque = {p['max_torque']!r}")
        steps = p["steps"]
        if steps == -1:
            steps = sc.n_steps if sc is not None else 0
        self.steps = steps
        self.delay = N.effective_delay(p["control_delay"], sc, p["clock"])
        self.plant = BacklashPlant(params, x0)
        if not self.sim:
            # real time: the exact plant's first step (its per-period exponentials) and its first
            # gear events take milliseconds; do them now, on this instance, then start afresh
            for u in [10.0] * 60 + [-10.0] * 120 + [10.0] * 120:
                self.plant.step(u, 0.0, period)
            self.plant.reset(x0)
        self.u_init = float(u_init)
        # the scenario's sensor model: joint_states carries what the encoders measure, the truth goes
        # to ground_truth/joint_states (ideal sensors: joint_states is the truth, as it always was)
        self.enc = Encoders(sc.sensors, period) if sc is not None and not sc.sensors.ideal else None
        self._measured = None           # (stamp, th_m, th_l, w_m, w_l) of the sample measured last
        self.timeout_ns = int(round(p["command_timeout"] * 1e9))
        self.max_torque = p["max_torque"]
        self.max_load = p["max_load_torque"]
        self.wait_profile = p["wait_for_profile"]
        self.own_loop = own_loop
        self.deadline_loop = (not self.sim) and own_loop and p["wall_loop"] == "deadline"
        self.waitset_loop = self.sim and own_loop and p["receive"] == "waitset"
        self.bare_loop = self.deadline_loop or self.waitset_loop

        # ---------------------------------------------------------------- state
        self.k = 0
        self.t_ns = 0
        self.started = False
        self.armed = False              # wall clock: the sampling clock runs (after the first answer)
        self._eff_m = self.u_init       # effort of the sample being published
        self._eff_l = 0.0
        self.watchdog_active = False
        self._trip = None               # the open watchdog stretch: (t_ns, zero steps before, monotonic ns)
        self._stretches: list = []      # the first MAX_STRETCHES closed ones (stats)
        self.load = Schedule(0.0)
        self.sync = ProfileSync()
        self.events_pending: list = []
        self._closing = False           # sim: last step done, waiting for the remaining commands
        # counters (the command counters are the schedule's: CommandSchedule.n)
        self.n = dict(steps=0, rejected_commands=0, rejected_load=0, watchdog_trips=0, missed_periods=0,
                      dropped_periods=0, resends=0, profile_waits=0, events=0, ack_timeouts=0,
                      gear_state_published=0, unpublished_samples=0, commander_refusals=0, inactive_commands=0)
        self.sched = CommandSchedule(self.delay, self.period_ns, self.timeout_ns, self.u_init, counters=self.n)
        self.latency = Samples(400_000)
        self.step_time = Samples(400_000)
        self.jitter = Samples(400_000)  # wall clock: tick start - its deadline
        self.ticks = 0                  # wall clock: loop wake-ups that did work
        self.late_ticks = 0             # ... more than half a period after their deadline
        self.steal = StealMeter()
        self.rt = {}                    # the real-time settings applied (spin_loop)
        self._executor_cpu_ns = 0       # deadline loop: the loop thread's CPU in the executor
        self._pub_wall = {}             # stamp -> monotonic ns of publication (latency)
        self._rt_off = 0                # system clock - monotonic clock (received_timestamp)
        self._wait_since = 0
        self._last_resend = 0
        self._start_ok_since = None
        self._t0 = 0                    # wall clock: monotonic ns of tick 0
        self._t_start = self._t_done = 0.0
        self._cpu_start = self._cpu_done = 0.0
        self._thr_start = self._thr_done = 0.0
        self._throttle = Throttle(1.0)          # log lines
        self._throttle_diag = Throttle(0.1)     # /diagnostics on watchdog transitions
        self._dropped = 0               # wall clock: periods dropped from the plant's timeline
        self._diag_every = max(1, int(round(p["diagnostics_period"] / period)))
        self._gear_every = 1 if self.sim else p["gear_state_every"]
        self._catchup_publish = p["catchup_publish"]
        self._wake_margin_ns = int(round(p["wake_margin"] * 1e9))
        self._gear_mode = None          # mode code of the last published gear_state
        self._ack_every = p["ack_every"] if self.sim else 0
        self._ack_pubs = None

        # ---------------------------------------------------------------- topics
        # relative names: the node's namespace applies (/clock and /diagnostics are global); the
        # inputs accept latched (profile node) and volatile (default QoS) publishers
        R = T.REL
        # lifecycle publishers: nothing leaves an inactive plant
        pub = self.create_lifecycle_publisher
        self.pub_js = pub(JointState, R.JOINT_STATES, T.qos(R.JOINT_STATES))
        self.pub_gear = pub(GearState, R.GEAR_STATE, T.qos(R.GEAR_STATE))
        self.pub_events = pub(GearEvents, R.GEAR_EVENTS, T.qos(R.GEAR_EVENTS))
        self.pub_diag = pub(DiagnosticArray, R.DIAGNOSTICS, T.qos(R.DIAGNOSTICS))
        self.pub_clock = (pub(ClockMsg, R.CLOCK, T.qos(R.CLOCK)) if self.sim and p["publish_clock"] else None)
        # record_batch: the per-sample topics also go to the recorder in batches
        self.tap = self.record_tap(p["record_batch"], p["wait_for_recorder"])
        if self.tap is not None:
            w = self.tap.wrap
            self.pub_js, self.pub_gear, self.pub_events = w(self.pub_js), w(self.pub_gear), w(self.pub_events)
            if self.pub_clock is not None:
                self.pub_clock = w(self.pub_clock)
        self.sub_horizon = None
        self._bare = []
        if self.bare_loop:
            # taken by the process's loop (the deadline loop at each tick, the lockstep loop when a
            # wait set says so), no executor involved (backlash_common.take)
            from backlash_common.take import BareInput, BareSubscription
            self.sub_cmd = BareSubscription(self, JointState, R.MOTOR_TORQUE_COMMAND, T.qos(R.MOTOR_TORQUE_COMMAND))
            self.sub_load = BareInput(self, JointState, R.LOAD_TORQUE, self._on_load,
                                    on_error=self._refuser("rejected_load"))
            self._bare = [self.sub_cmd, self.sub_load]
            self._inputs = [self.sub_load]
            if self.wait_profile:
                self.sub_horizon = BareInput(self, ProfileHorizon, R.PROFILE_HORIZON, self._on_horizon,
                                       on_error=self._refuser("rejected_load"))
                self._bare.append(self.sub_horizon)
                self._inputs.append(self.sub_horizon)
        else:
            self.sub_cmd = self.create_subscription(JointState, R.MOTOR_TORQUE_COMMAND, self._on_command,
                                                    T.qos(R.MOTOR_TORQUE_COMMAND), raw=True)
            self.sub_load = InputSubscription(self, JointState, R.LOAD_TORQUE, self._on_load,
                                    on_error=self._refuser("rejected_load"))
            self._inputs = []
            if self.wait_profile:
                self.sub_horizon = InputSubscription(self, ProfileHorizon, R.PROFILE_HORIZON, self._on_horizon,
                                       on_error=self._refuser("rejected_load"))
        # one commander (backlash_common.command_gate): the graph is read per command (3 us)
        self.gate = CommandGate(self.sub_cmd.get_publisher_count, self._command_publishers,
                                p["command_source"])
        # per-step messages: serialized topics.py layouts patched in place (backlash_common.cdr.CdrTemplate)
        self._t_js = CdrTemplate(T.joint_states(0, np.zeros(5), 0.0, 0.0),
                                 [("position", 0), ("position", 1), ("velocity", 0), ("velocity", 1),
                                  ("effort", 0), ("effort", 1)])
        self._t_gear = GearStateCdr()
        self._t_clock = ClockTemplate()
        self.pub_truth = self._t_js_motor = None
        if self.enc is not None:
            self.pub_truth = self.create_lifecycle_publisher(JointState, R.GROUND_TRUTH_JOINT_STATES,
                                                   T.qos(R.GROUND_TRUTH_JOINT_STATES))
            if self.tap is not None:
                self.pub_truth = self.tap.wrap(self.pub_truth)
            if not sc.sensors.measures_load:     # joint_states [motor]: position, velocity, effort
                self._t_js_motor = CdrTemplate(T.measured_joint_states(0, 0.0, np.nan, 0.0, np.nan, 0.0, 0.0),
                                               [("position", 0), ("velocity", 0), ("effort", 0)])
        parse_motor_torque_command_raw(self._t_cmd_probe())     # build the fast layout now, not at the first command
        self._sim_time = None
        if self.sim and not self.get_parameter("use_sim_time").value:
            # the node's own clock is the simulated time it publishes on /clock
            try:
                self._sim_time = SimTime(self)
                self._sim_time.set(0)
            except AttributeError:   # pragma: no cover - other rclpy versions
                self._sim_time = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.get_logger().info(
            f"clock={p['clock']} period={period * 1e6:g} us steps={'unlimited' if not steps else steps} "
            f"control_delay={self.delay} x0={list(map(float, self.plant.state))} u_init={self.u_init:g} N m "
            f"command_timeout={p['command_timeout'] * 1e6:g} us"
            + ("" if self.sim else f" wall_loop={'deadline' if self.deadline_loop else 'timer'}"))

    def activate(self) -> None:
        """on_activate: the housekeeping timer (start conditions, sample 0, resends, the sim
        watchdog); a re-activation goes on from the current sample (wall clock: the sampling
        clock restarts, the next tick one period from now)."""
        p = self.cfg
        # one timer for start-up, resend and the sim watchdog (cheap: <= 100 Hz)
        tick = min(0.02, p["resend_period"] / 2,
                   p["sim_wait_timeout"] / 4 if p["sim_wait_timeout"] > 0 else 0.02)
        self._house_timer = self.create_timer(max(tick, 0.001), self._housekeeping, clock=self._steady)
        if self.activations and self.started and not self.done:
            now = time.monotonic_ns()
            self._wait_since = self._last_resend = now
            if not self.sim and self._was_armed:
                self._t0 = now - (self.k + self._dropped) * self.period_ns
                self.armed = True
                if not self.deadline_loop:
                    self._wall_timer = self.create_timer(self.period, self._wall_tick, clock=self._steady)
            self.get_logger().info(f"active again at t = {self.t_ns * 1e-9:.6f} s (sample {self.k})")

    def deactivate(self) -> None:
        """on_deactivate: the loop stops (no step, no sample), no torque acts; said in the log and
        on /diagnostics before the publishers are disabled."""
        self._was_armed = self.armed
        self.armed = False
        self.destroy_entities(self._house_timer, self._wall_timer)
        self._house_timer = self._wall_timer = None
        self.get_logger().warning(f"inactive at t = {self.t_ns * 1e-9:.6f} s (sample {self.k}): not stepping, "
                                  f"zero torque, commands refused")
        self.publish_diagnostics(full=False)
        if self.tap is not None:
            self.tap.flush()

    def release(self) -> None:
        """on_cleanup / on_shutdown (and a failed configure): every publisher, subscription and
        timer destroyed."""
        self.destroy_entities(self._house_timer, self._wall_timer, *getattr(self, "_bare", ()))
        self._house_timer = self._wall_timer = None
        self._bare = []
        for name in ("pub_js", "pub_gear", "pub_events", "pub_diag", "pub_clock", "pub_truth", "sub_cmd",
                     "sub_load", "sub_horizon", "tap"):
            self.destroy_entities(getattr(self, name, None))
            setattr(self, name, None)

    @staticmethod
    def _t_cmd_probe() -> bytes:
        return CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)]).pack(0, 0.0)

    # ================================================================ publishing
    def _publish_sample(self) -> None:
        """Publish the current sample k (state, gear, events of the last interval, clock)."""
        ns = self.t_ns
        plant = self.plant
        x = plant.values
        self._pub_wall[ns] = time.monotonic_ns()
        # effort = torques that acted over the interval ending here (sample 0: u_init, T_l(0))
        if self.enc is None:
            self.pub_js.publish(self._t_js.pack(ns, x[2], x[3], x[0], x[1], self._eff_m, self._eff_l))
        else:
            self._publish_measured(ns, x)
        mode = plant.mode_code
        if (self._gear_every == 1 or self.k % self._gear_every == 0 or mode != self._gear_mode
                or (self.steps and self.k >= self.steps)):
            self._gear_mode = mode
            self.n["gear_state_published"] += 1
            self.pub_gear.publish(self._t_gear.pack(ns, x[2] - x[3], x[4], float(mode), plant.gear_torque))
        if self.events_pending:
            self.pub_events.publish(gear_events_cdr(ns, self.events_pending))
            self.n["events"] += len(self.events_pending)
            self.events_pending = []
        if self.pub_clock is not None:
            self.pub_clock.publish(self._t_clock.pack(ns))
        if self._sim_time is not None:
            self._sim_time.set(ns)
        if len(self._pub_wall) > 256:      # amortised: once every ~200 samples
            for s in [s for s in self._pub_wall if s < ns - 32 * self.period_ns]:
                del self._pub_wall[s]

    def _publish_measured(self, ns: int, x) -> None:
        """With encoders: joint_states as the sensors measure sample ``ns`` (measured once: sample 0
        is resent until the first command), then the true state on ground_truth/joint_states."""
        y = self._measured
        if y is None or y[0] != ns:
            y = self._measured = (ns,) + self.enc.measure(x[2], x[3])
        em, el = self._eff_m, self._eff_l
        if self._t_js_motor is None:
            self.pub_js.publish(self._t_js.pack(ns, y[1], y[2], y[3], y[4], em, el))
        else:
            self.pub_js.publish(self._t_js_motor.pack(ns, y[1], y[3], em))
        self.pub_truth.publish(self._t_js.pack(ns, x[2], x[3], x[0], x[1], em, el))

    def _js_values(self) -> tuple:
        """(th_m, th_l, w_m, w_l, T_m, T_l) of the current sample's joint_states."""
        x = self.plant.values
        return x[2], x[3], x[0], x[1], self._eff_m, self._eff_l

    # ================================================================ start-up
    def _start_conditions(self) -> bool:
        need = self.cfg["wait_for_subscribers"]
        if need and (self.pub_js.get_subscription_count() < need or self.sub_cmd.get_publisher_count() < 1):
            return False
        if not (self.tap is None or self.tap.matched()):
            return False
        if self.wait_profile and not self.sync.ready(0, None, self.load):
            return False
        return True

    def _start(self) -> None:
        self.started = True
        self._t_start = time.monotonic()
        self._cpu_start = time.process_time()
        self._thr_start = time.thread_time()
        self.steal.start()
        self._eff_m = self.u_init
        self._eff_l = self.load.value_at(0)
        now = time.monotonic_ns()
        self._rt_off = time.time_ns() - now
        self._wait_since = now
        self._last_resend = now
        self.get_logger().info("starting: publishing sample 0")
        if self.sim:
            self._publish_sample()
            return
        # wall clock: publish x_0 (resent every resend_period) and start the sampling clock once
        # the controller has answered it (_arm): the first round trip (discovery, the first
        # message through each shared-memory segment) takes milliseconds and is not a deadline
        self._publish_sample()

    def _arm(self, now: int) -> None:
        """Wall clock: tick 0 is ``now`` (the command of sample 0 has arrived); apply the torque of
        [t_0, t_1) and step; the ticks follow on absolute deadlines from here."""
        if self.armed:
            return
        self.armed = True
        self._t0 = now
        self._t_start = time.monotonic()
        self._cpu_start = time.process_time()
        self._thr_start = time.thread_time()
        self.steal.start()
        self.ticks = 1
        self.jitter.add(0.0)
        self._step(*self.sched.torque(0))
        if not self.deadline_loop:
            self._wall_timer = self.create_timer(self.period, self._wall_tick, clock=self._steady)

    def _command_publishers(self) -> list:
        """Fully qualified names of the nodes publishing on the command topic (as resolved)."""
        sub = self.sub_cmd
        topic = sub.topic_name if hasattr(sub, "topic_name") else sub.handle.get_topic_name()
        return [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in self.get_publishers_info_by_topic(topic)]

    def _check_commander(self, changed: bool) -> None:
        """Say so (log, /diagnostics at once) when the gate closes or opens."""
        if not changed:
            return
        g = self.gate
        if g.open:
            self.get_logger().info("one commander again: commands are applied")
        else:
            self.get_logger().warning(f"refusing every command: {g.reason}; holding the last valid "
                                      f"command for command_timeout, then zero torque")
        self.publish_diagnostics(full=False)

    def _housekeeping(self) -> None:
        if self.done:
            return
        if self.tap is not None:
            self.tap.poll()
        self._check_commander(self.gate.refresh())
        now = time.monotonic_ns()
        if not self.started:
            if self._start_conditions():
                if self._start_ok_since is None:
                    self._start_ok_since = now
                if now - self._start_ok_since >= self.cfg["start_delay"] * 1e9:
                    self._start()
            else:
                self._start_ok_since = None
            return
        if not self.sim:
            if not self.armed and now - self._last_resend >= self.cfg["resend_period"] * 1e9:
                self._last_resend = now            # no answer to sample 0 yet (discovery)
                self.n["resends"] += 1
                self._publish_sample()
            return
        wt = self.cfg["sim_wait_timeout"]
        if self._closing:
            if not self.sched.missing(self.steps) or (wt > 0 and now - self._wait_since >= wt * 1e9):
                self._finish()
            return
        if not self.sched.got_command:
            if now - self._last_resend >= self.cfg["resend_period"] * 1e9:
                self._last_resend = now
                self.n["resends"] += 1
                self._publish_sample()
            return
        if self.sched.ready(self.k):
            # the torque is known but the profile value is not yet
            self._try_step()
            return
        rp = self.cfg["resend_period"] * 1e9
        if now - self._wait_since >= rp and now - self._last_resend >= rp:
            # the command due is late: resend the current sample, so that a controller that missed
            # it (restarted, or started late) answers it and the loop goes on
            self._last_resend = now
            self.n["resends"] += 1
            if getattr(self, "enc", None) is None:
                self.pub_js.publish(self._t_js.pack(self.t_ns, *self._js_values()))
            else:
                self._publish_measured(self.t_ns, self.plant.values)
        if wt > 0 and now - self._wait_since >= wt * 1e9:
            # watchdog: the command due did not come within sim_wait_timeout of wall time
            if self.wait_profile and not self.sync.ready(self.t_ns, None, self.load):
                self.n["profile_waits"] += 1
                return
            self._advance(*self.sched.torque(self.k))

    # ================================================================ inputs
    def _on_command(self, raw: bytes, recv: int | None = None) -> None:
        if not self.active:
            self.n["inactive_commands"] += 1     # an inactive plant applies no torque
            return
        recv = time.monotonic_ns() if recv is None else recv
        try:
            s, u, plan = parse_motor_torque_command_plan_raw(raw)
        except T.MessageError as exc:
            self._reject("rejected_commands", f"command refused: {exc}", exc.reason)
            return
        mt = self.max_torque
        if abs(u) > mt or (plan and max(map(abs, plan)) > mt):
            what, v = ("T_m", u) if abs(u) > mt else next(
                (T.PLAN_JOINT.format(j + 1), v) for j, v in enumerate(plan) if abs(v) > mt)
            self._reject("rejected_commands", f"command refused: {what} = {v!r} N m exceeds max_torque = "
                                              f"{self.max_torque:g} N m", T.OUT_OF_RANGE)
            return
        gate = self.gate
        was_open = gate.open
        if not gate.admit():
            self.n["commander_refusals"] = gate.refused
            self._check_commander(was_open)
            return
        self._check_commander(not was_open)
        t_pub = self._pub_wall.pop(s, None)
        if t_pub is not None:
            self.latency.add((recv - t_pub) * 1e-9)
        if not self.started or self.done:
            self.n["stale_commands"] += 1
            return
        r = self.sched.offer(s, u, self.t_ns, plan)
        if not self.sim and not self.armed and self.sched.got_command:
            self._arm(time.monotonic_ns())
        if r == LATE and self._throttle("late"):
            self.get_logger().warning(f"command of t = {s * 1e-9:.6f} s arrived after its deadline (t = "
                                      f"{(s + self.delay * self.period_ns) * 1e-9:.6f} s): held from now on "
                                      f"({self.n['late_commands']} late so far)")
        if self.sim:
            if self._closing:
                if not self.sched.missing(self.steps):
                    self._finish()
            else:
                self._try_step()

    def _take_commands(self) -> None:
        """Deadline loop: every command that has arrived, without an executor."""
        take = self.sub_cmd.take
        off = self._rt_off
        while True:
            r = take()
            if r is None:
                return
            recv = r[1].get("received_timestamp")
            self._on_command(r[0], recv - off if recv else None)

    def _drain_inputs(self) -> None:
        for sub in self._inputs:
            sub.drain()

    def _on_load(self, msg: JointState) -> None:
        try:
            s, v = checked_profile_value(msg, T.parse_load_torque, self.max_load, "T_l", "N m",
                                         "max_load_torque")
        except T.MessageError as exc:
            self._reject("rejected_load", f"load torque refused: {exc}", exc.reason)
            return
        self.load.add(s, v)
        if len(self.load) > 64:
            self.load.prune(self.t_ns)
        if self.sim and self.started and self.active:
            self._try_step()

    def _on_horizon(self, msg: ProfileHorizon) -> None:
        try:
            self.sync.on_horizon(msg)
        except T.MessageError as exc:
            self._reject("rejected_load", str(exc), exc.reason)
            return
        if self.sim and self.started and self.active:
            self._try_step()

    # ================================================================ stepping
    def _try_step(self) -> None:
        """Sim clock: step while the torque of the current interval and T_l(t_k) are known."""
        sched = self.sched
        while not self.done and not self._closing:
            if not sched.got_command:
                return
            if not sched.ready(self.k) and not sched.superseded(self.k):
                # (a command newer than the one due means that one never comes: commands of one
                # controller arrive in order; e.g. a restarted controller answers from the sample
                # it first got: step on at once, holding, instead of waiting sim_wait_timeout)
                return
            if self.wait_profile and not self.sync.ready(self.t_ns, None, self.load):
                self.n["profile_waits"] += 1
                return
            self._advance(*sched.torque(self.k))

    def _step(self, u: float, kind: str) -> None:
        """Hold u and T_l(t_k) over [t_k, t_k+1]: the plant's state becomes x_{k+1}."""
        self._watchdog(kind)
        T_l = self.load.value_at(self.t_ns)
        t0 = time.perf_counter()
        plant = self.plant
        plant.step(u, T_l, self.period)
        if plant.events:
            # each event is published once: out of the plant's log, which would keep every event
            # of the run (about 170 B each, 0.2 a step on a reversing profile: memory not flat)
            self.events_pending.extend(plant.events)
            plant.events.clear()
        self.step_time.add(time.perf_counter() - t0)
        self._eff_m = u
        self._eff_l = T_l
        self.n["steps"] += 1

    def _advance(self, u: float, kind: str) -> None:
        """Sim clock: step over [t_k, t_k+1] and publish sample k+1."""
        self._step(u, kind)
        self.k += 1
        self.t_ns = self.k * self.period_ns
        self._wait_since = time.monotonic_ns()
        self._publish_sample()
        if self._ack_every and self.k % self._ack_every == 0:
            self._ack_pubs = self._ack_pubs or [p for p in (self.pub_js, self.pub_truth, self.pub_gear,
                                                            self.pub_events, self.pub_clock) if p is not None]
            if not wait_acked(self._ack_pubs, self.cfg["ack_timeout"]):
                self.n["ack_timeouts"] += 1
        if self.k % self._diag_every == 0:
            self.publish_diagnostics(full=False)
        if self.steps and self.k >= self.steps:
            if self.sched.missing(self.steps):
                self._closing = True      # the commands of the last samples are still to come
            else:
                self._finish()

    def _watchdog(self, kind: str) -> None:
        if kind == "zero" and not self.watchdog_active and self.sched.got_command:
            self.watchdog_active = True
            self.n["watchdog_trips"] += 1
            self._trip = (self.t_ns, self.n["zero_torque_steps"] - 1, time.monotonic_ns())
            if self._throttle("watchdog"):
                age = self.sched.age(self.k) * 1e-9
                self.get_logger().warning(
                    f"watchdog: the held command outlived its interval by {age * 1e6:.0f} us (> "
                    f"command_timeout = {self.timeout_ns * 1e-3:.0f} us) at t = {self.t_ns * 1e-9:.6f} s: "
                    f"applying zero torque ({self.n['watchdog_trips']} trips so far)")
            if self._throttle_diag("watchdog"):
                self.publish_diagnostics(full=False)
        elif kind in ("command", "late") and self.watchdog_active:
            self.watchdog_active = False
            if len(self._stretches) < MAX_STRETCHES:
                self._stretches.append(self._stretch(time.monotonic_ns()))
            self._trip = None
            if self._throttle("watchdog_back"):
                self.get_logger().info(f"watchdog: commands are back at t = {self.t_ns * 1e-9:.6f} s")
            if self._throttle_diag("watchdog_back"):
                self.publish_diagnostics(full=False)

    def _stretch(self, end_ns: int) -> dict:
        """The watchdog stretch open since ``_trip``: ``t`` (s, its first zero-torque interval),
        ``steps``, ``from`` / ``to`` (CLOCK_MONOTONIC s of the trip and of the command's return)."""
        t_ns, before, start = self._trip
        return {"t": t_ns * 1e-9, "steps": self.n["zero_torque_steps"] - before, "from": start * 1e-9,
                "to": end_ns * 1e-9}

    # ================================================================ wall clock
    def deadline_of(self, k: int) -> int:
        """Monotonic ns of tick k (wall clock)."""
        return self._t0 + (k + self._dropped) * self.period_ns

    def _wall_tick(self, now: int | None = None) -> None:
        """Wall clock, at (or after) a tick: take the commands, then for every sample due: publish
        it, apply the torque of its interval and step."""
        if self.done or not self.armed:
            return
        now = time.monotonic_ns() if now is None else now
        pns = self.period_ns
        first = self.deadline_of(self.k + 1)
        if now < first:
            return                      # early (a timer's tick within the period already done)
        todo = (now - first) // pns + 1
        self.ticks += 1
        late = now - first
        self.jitter.add(late * 1e-9)
        if late > pns // 2:
            self.late_ticks += 1
        if self.deadline_loop:
            self._take_commands()
            if self.ticks % 16 == 0:
                # the load profile every 4 ms: it is published ahead of time, and an empty take
                # costs 4-7 us after a sleep here
                self._drain_inputs()
        if todo > 1:
            self.n["missed_periods"] += todo - 1
        mc = self.cfg["max_catchup"]
        if todo > mc:
            # hopelessly late: those periods never happen for the plant (its time falls behind)
            self._dropped += todo - mc
            self.n["dropped_periods"] += todo - mc
            todo = mc
        quiet = self._catchup_publish and todo > self._catchup_publish
        # when quiet, the newest max(1, N - 1) samples still go out: their commands can meet their
        # deadlines (a period to spare), so a long delay rides out a stall without holding
        loud = todo - max(1, self.delay - 1)
        for i in range(todo):
            self.k += 1
            self.t_ns = self.k * pns
            if quiet and i < loud and not (self.steps and self.k >= self.steps):
                # far behind: step, do not publish (counted); publishing costs most of a period,
                # so a plant publishing every missed sample fell further behind until it collapsed.
                # With record_batch the sample still goes into the recorder's batch (microseconds)
                self.n["unpublished_samples"] += 1
                if self.tap is not None:
                    self.tap.muted = True
                    try:
                        self._publish_sample()
                    finally:
                        self.tap.muted = False
            else:
                self._publish_sample()
            if self.steps and self.k >= self.steps:
                self._finish()
                return
            self._step(*self.sched.torque(self.k))
            if self.k % self._diag_every == 0:
                self.publish_diagnostics(full=False)

    def _lockstep_loop(self, executor, should_stop) -> bool:
        """Sim clock, ``receive`` waitset: wait on the subscriptions, take what came (inputs first,
        then commands: each may step the plant), the housekeeping (start, resend, watchdog) every
        few ms and the executor (services) every 0.1 s."""
        from backlash_common.take import Waiter
        waiter = Waiter(self.context, [self.sub_cmd] + [s for i in self._inputs for s in i.subscriptions])
        take = self.sub_cmd.take
        house_ns = int(min(0.005, self.cfg["resend_period"] / 2) * 1e9)
        next_house = next_spin = time.monotonic_ns()
        while not self.finished and not should_stop():
            waiter.wait(house_ns)
            for sub in self._inputs:
                sub.drain()
            while True:
                r = take()
                if r is None:
                    break
                self._on_command(r[0])
            now = time.monotonic_ns()
            if now >= next_house:
                next_house = now + house_ns
                self._housekeeping()
                if now >= next_spin:
                    next_spin = now + 100_000_000
                    executor.spin_once(timeout_sec=0)
            if self.done and not self.finished:
                return True             # a standalone plant: the default loop from here on
        return True

    def spin_loop(self, executor, should_stop) -> bool:
        """The process's loop (run_node): on the wall clock, apply the real-time settings, and with
        ``wall_loop`` deadline sleep to each tick's absolute deadline and do the tick there; on the
        sim clock with ``receive`` waitset the lockstep loop. Returns False where the default
        executor loop is to run instead."""
        if self.sim:
            return self._lockstep_loop(executor, should_stop) if self.waitset_loop else False
        p = self.cfg
        warned = []

        def warn(text):
            warned.append(text)
            self.get_logger().warning(text)
        self.rt = apply_realtime(p["thread_priority"], p["cpu_affinity"], p["lock_memory"], warn,
                                 cpu_dma_latency=p["cpu_dma_latency"])
        if not self.deadline_loop:
            return False
        # the executor (services; nothing of the loop's) only every 0.1 s: one spin_once(0) costs
        # about 100 us of wall time here, 40 % of a period (docs/BENCHMARKS.md)
        spin_every = max(1, int(round(0.1 / self.period)))
        gc.collect()
        gc.freeze()                     # no collector pauses in the loop (allocations are acyclic);
        gc.disable()                    # before the start: a collection takes tens of ms
        i = 0
        try:
            while not self.armed and not should_stop():
                executor.spin_once(timeout_sec=0.001)     # start conditions, resending sample 0
                self._drain_inputs()
                if self.started:
                    self._take_commands()               # the answer to sample 0 arms the clock
            thr = time.thread_time_ns
            margin = self._wake_margin_ns
            # the ticks' thread CPU is the loop thread's less the executor's (stats): reading a
            # thread's CPU is a system call here (0.5 us), so not twice per tick
            while not self.done and not should_stop():
                target = self.deadline_of(self.k + 1)
                now = wait_until(target, margin)
                if now < target:
                    continue            # a signal ended the sleep
                self._wall_tick(now)
                i += 1
                if i % spin_every == 0:
                    c1 = thr()
                    executor.spin_once(timeout_sec=0)
                    self._executor_cpu_ns += thr() - c1
        finally:
            gc.enable()
        return True

    def _finish(self) -> None:
        self.done = True
        self._closing = False
        self._t_done = time.monotonic()
        self._cpu_done = time.process_time()
        self._thr_done = time.thread_time()
        self.steal.stop()
        self.finished = bool(self.cfg["exit_when_done"])
        if self._wall_timer is not None:
            self._wall_timer.cancel()
        self.get_logger().info(f"done: {self.k} steps, t = {self.t_ns * 1e-9:.6f} s")
        if self.tap is not None:
            self.tap.flush()
        self.publish_diagnostics()

    # ================================================================ reporting
    def stats(self, full: bool = True) -> dict:
        """Counters and timings; ``full`` adds medians and p99 (sorts the sample rings)."""
        sn = self.n
        out = dict(sn)
        out["deadline_met_share"] = (1.0 - sn["deadline_misses"] / sn["deadlines"]) if sn["deadlines"] else None
        out["control_delay"] = self.delay
        out["commander_open"] = self.gate.open
        out["commander_closings"] = self.gate.closings
        out["period"] = self.period
        out["clock"] = "sim" if self.sim else "wall"
        out["sample"] = self.k
        out["t"] = self.t_ns * 1e-9
        out["watchdog_active"] = self.watchdog_active
        out["command_timeout"] = self.timeout_ns * 1e-9
        out["watchdog_stretches"] = self._stretches + (
            [self._stretch(int((self._t_done if self.done else time.monotonic()) * 1e9))]
            if self._trip is not None else [])
        out["active"] = self.active
        if self.started:
            run = (self._t_done if self.done else time.monotonic()) - self._t_start
            out["run_wall_time"] = run
            out["steps_per_second"] = self.n["steps"] / run if run > 0 else 0.0
            cpu = (self._cpu_done if self.done else time.process_time()) - self._cpu_start
            out["cpu_per_step"] = cpu / self.n["steps"] if self.n["steps"] else 0.0
            periods = max(self.k, 1)
            out["cpu_per_period"] = cpu / periods
            out["cpu_share"] = cpu / periods / self.period
            if not self.sim:
                thr = (self._thr_done if self.done else time.thread_time()) - self._thr_start
                out["loop_cpu_per_period"] = thr / periods
                if self.deadline_loop:
                    # the loop thread's CPU outside the executor: the ticks and the sleeps between them
                    ex = self._executor_cpu_ns * 1e-9
                    out["tick_cpu_per_period"] = (thr - ex) / periods
                    out["executor_cpu_per_period"] = ex / periods
            st = self.steal.share
            if st is not None:
                out["steal"] = st
        out.update(flatten("latency_", self.latency.summary(full=full)))
        out.update(flatten("step_time_", self.step_time.summary(full=full)))
        if not self.sim:
            periods = max(self.k + self._dropped, 1)
            out["tick_ticks"] = self.ticks
            out["tick_missed_share"] = self.n["missed_periods"] / periods
            out["tick_late_share"] = self.late_ticks / max(self.ticks, 1)
            if self.started:
                run = (self._t_done if self.done else time.monotonic()) - self._t_start
                out["tick_rate"] = self.ticks / run if run > 0 else 0.0
            out.update(flatten("tick_jitter_", self.jitter.summary(full=full)))
            out["wall_loop"] = "deadline" if self.deadline_loop else "timer"
            out.update(flatten("rt_", self.rt))
            if self.deadline_loop:
                out["rt_wake_margin"] = self._wake_margin_ns * 1e-9
        else:
            out["receive"] = "waitset" if self.waitset_loop else "executor"
        return out

    def publish_diagnostics(self, full: bool = True) -> None:
        st = self.stats(full)
        level = (DiagnosticStatus.WARN if self.watchdog_active or st["rejected_commands"] or not self.gate.open
                 or not (self.active or self.done)
                 else DiagnosticStatus.OK)
        msg = ("inactive: not stepping, zero torque" if not self.active and not self.done else
               f"refusing commands: {self.gate.reason}" if not self.gate.open else
               "watchdog: zero torque (no command)" if self.watchdog_active else
               "done" if self.done else "running" if self.started else "waiting to start")
        self.pub_diag.publish(diag_array(self.t_ns, [diag_status(f"{self.get_name()}: plant",
                                                                 "backlash_plant", st, level, msg)]))

    def on_stop(self, reason: str = "") -> None:
        if not self.configured:
            return
        if self.active:
            self.publish_diagnostics()
        if self.tap is not None:
            self.tap.flush()
        if not wait_acked([self.pub_js, self.pub_gear, self.pub_events, self.pub_diag]
                          + ([self.pub_truth] if self.pub_truth is not None else [])
                          + ([self.tap.publisher] if self.tap is not None else [])
                          + ([self.pub_clock] if self.pub_clock is not None else []), self.cfg["ack_timeout"]):
            self.get_logger().warning("some readers did not acknowledge every sample before exit")
        st = self.stats()
        keys = ("sample", "steps", "control_delay", "commands", "rejected_commands", "stale_commands",
                "deadline_misses", "watchdog_trips", "zero_torque_steps", "late_commands", "missed_periods",
                "latency_median", "latency_p99")
        self.get_logger().info("summary: " + ", ".join(f"{k}={st.get(k)}" for k in keys))
        self.get_logger().info("stats " + json.dumps(st))

    def destroy_node(self):
        for s in getattr(self, "_bare", ()):
            s.destroy()
        self._bare = []
        return super().destroy_node()


def _yaml_fields(path: str) -> dict:
    """The fields present in a PlantParams YAML (optionally under ``plant:``), validated."""
    from backlash_common.validation import load_yaml
    data = load_yaml(path, "PlantParams")
    if isinstance(data, dict) and set(data) == {"plant"}:
        data = data["plant"]
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"PlantParams: {path} must hold a mapping of fields")
    PlantParams.from_dict(data)          # unknown keys, bad values
    return dict(data)


def main(args=None) -> int:
    return run_node(lambda ctx: PlantNode(context=ctx, own_loop=True), args, prog="plant_node")


if __name__ == "__main__":
    raise SystemExit(main())

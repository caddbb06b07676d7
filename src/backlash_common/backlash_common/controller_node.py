"""What ``mpc_node`` and ``pi_node`` have in common: :class:`ControllerNode`.

A thin adapter over a core controller with the interface of docs/INTERFACES.md
(``reset(u_prev)``, ``update(time, period, w_m, w_l, dtheta, w_ref, T_l)``, ``info``,
``fallback_count``). Subclasses declare their own parameters and build the core
(:meth:`ControllerNode.extra_params`, :meth:`ControllerNode.build_controller`).

Subscribes ``/joint_states``, ``/speed_reference``, ``/load_torque`` (and, with
``wait_for_profile``, ``/profile_horizon``); publishes ``/motor_torque_command`` (stamped with the
sample it was computed for), ``/controller_state`` per step (mode code, fallback, compute time)
and ``/diagnostics`` (low rate).

Sim clock: event driven and matched by stamp. When ``/joint_states`` for sample k has arrived
and the profile values in force at t_k are known (``wait_for_profile``: proven complete by
``/profile_horizon``; otherwise the latest received with stamp <= t_k) the controller computes
u_k once and publishes it. A repeated ``/joint_states`` for the sample just computed gets the
same command again (no second update).

Both clocks: the controller serves one sample stream (:mod:`backlash_common.sample_stream`,
docs/INTERFACES.md "The sample stream"): a sample far ahead of it (``max_jump``) is a stray,
refused and counted (``stray_states``) unless ``stream_confirm`` in a row continue it; sample 0
again, or a jump back, is a restart: the core is reset (u_{k-1} := the initial torque, switching
memory cleared), logged and on /diagnostics (``stream_restarts``); a few samples behind is stale.

Wall clock (``trigger`` sample, default): the sample clock drives the controller, as a sampling
interrupt drives a drive's control loop: it computes u_k as soon as sample k arrives, from the
profile values in force at t_k, and stamps it with t_k. A sample whose command could only reach
the plant after its deadline is skipped (``skipped_samples``): those that arrive more than N
periods later than the fastest delivery seen and, with ``receive`` waitset, those that queued up
behind a newer one more than N - 2 periods late (the others are computed oldest first: with a
long delay a stalled controller catches up instead of holding).
In its own process (``main``) the node waits for samples on an rcl wait set and takes them, and
its profile inputs, without an executor; ``controller_state`` goes out every ``state_every``
samples and whenever the mode or the fallback flag changes, so that one message per period is
published. ``trigger`` timer: the node's own 4 kHz wall timer computes from the latest sample
(a tick with no new sample holds the output, counted as stale). Real-time scheduling:
``thread_priority``, ``cpu_affinity``, ``lock_memory``, ``cpu_dma_latency`` (wall clock, own process).

Computational delay N (``control_delay``): the command of sample k acts over [t_{k+N},
t_{k+N+1}) at the plant; the MPC predicts the state N samples ahead (mpc_node
``compensate_delay``), the PI uses the delayed command as it is.

Bad input never becomes torque: a malformed, non-finite or out-of-range message is refused and
counted; a non-finite core output is not published; an output beyond ``max_torque`` is clamped.
"""
from __future__ import annotations

import gc
import json
import math
import time

from backlash_msgs.msg import ControllerState, ProfileHorizon
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState

from . import topics as T
from .cdr import ControllerStateCdr, CdrTemplate, parse_joint_states_raw, parse_measured_joint_states_raw
from .diagnostics import diag_array, diag_status, flatten
from .controller import Planning, Skippable
from .input_subscription import InputSubscription
from . import node_parameters as N
from .managed_node import ManagedNode, declare_once
from .node_clock import SimTime
from .refusals import Refusals
from .parameters import NodeConfigError, P, load_scenario_param
from .profile_sync import PROFILE_HORIZON, ProfileSync, Schedule, checked_profile_value, horizon_qos
from .runner import wait_acked
from . import sample_stream as SS
from .realtime import apply_realtime
from .stats import Samples, Throttle, TickStats

TRIGGERS = ("sample", "timer")

COMMON_PARAMS = (
    N.AUTOSTART,
    N.CLOCK.variant(description="sim: compute when /joint_states of a sample arrives, matched by stamp "
                    "(lockstep with the plant; the node clock follows the sample stamps, or /clock with "
                    "use_sim_time:=true); wall: real time, computing as trigger says"),
    N.SCENARIO.variant(description="scenario YAML (path, or name of a file in scenarios/): plant parameters "
                       "for the model, controller settings, initial torque (controller memory) and number "
                       "of steps"),
    N.PERIOD,
    N.STEPS.variant(description="samples to compute: -1 = the scenario's duration (unlimited without a "
                    "scenario), 0 = unlimited; samples at or beyond are not answered"),
    N.INITIAL_TORQUE.variant(description="u_{k-1} before the first sample (controller memory) when there "
                             "is no scenario (the scenario's initial torque otherwise)"),
    N.WAIT_FOR_PROFILE.variant(description="compute sample k only once /profile_horizon proves every "
                               "/speed_reference and /load_torque message up to t_k has arrived (sim clock: "
                               "deterministic, the sample waits; wall clock: a sample before that gets no "
                               "command, the plant holds; needs profile_node)"),
    P("default_speed_reference", 0.0, "w_ref before any /speed_reference message", unit="rad/s"),
    P("default_load_torque", 0.0, "T_l before any /load_torque message", unit="N m"),
    P("max_speed", 1.0e4, "/joint_states speeds and /speed_reference values with a magnitude above "
      "this are refused", unit="rad/s", gt=0.0, le=N.MAX_GUARD),
    N.MAX_LOAD_TORQUE,
    N.MAX_TORQUE.variant(description="commands are clamped to +-max_torque (the core never exceeds its "
                         "own limits; this guards the actuator)"),
    N.CONTROL_DELAY.variant(description="computational delay N in samples the loop runs with: the command "
                            "of sample k acts over [t_{k+N}, t_{k+N+1}) (the MPC predicts the state N "
                            "samples ahead, see compensate_delay; the PI ignores it); -1 = the scenario's "
                            "control_delay (0 without one) on the sim clock, on the wall clock the "
                            f"scenario's if >= 1, else {N.WALL_CONTROL_DELAY}; 0 is refused on the wall clock"),
    P("trigger", "sample", "wall clock: sample = compute as soon as a sample arrives (the sample clock "
      "drives the controller); timer = the node's own 4 kHz wall timer computes from the latest sample",
      choices=TRIGGERS),
    N.RECEIVE,
    N.RECORD_BATCH,
    N.WAIT_FOR_RECORDER,
    P("max_jump", SS.MAX_JUMP, "a /joint_states sample up to this far ahead of the latest one (wall clock: or "
      "of the plant's clock, estimated from the fastest delivery seen) continues the stream (wall clock: "
      "skipped samples, a plant that stalled); farther ahead it is refused as a stray (counted) unless "
      "stream_confirm samples in a row continue it (docs/INTERFACES.md, \"The sample stream\"); at least "
      "the period (the next sample is a period ahead)", unit="s", gt=0.0, le=3600.0),
    P("stream_confirm", SS.CONFIRM, "samples in a row, each continuing the last, that make another stream "
      "the one served (far ahead of it), or that establish a restarted stream (sample 0 again, or a jump "
      "back; until then the stream it replaced may resume)", ge=1, le=100000),
    P("state_every", 40, "wall clock: publish controller_state every this many samples and whenever the "
      "mode or the fallback flag changes, and (with a sensor model) estimated_joint_states every this many "
      "samples (1 = every sample; the sim clock publishes both every sample)",
      ge=1, le=100000),
    N.subscriber_count("wait_for_command_subscribers", "answer sample 0 only once /motor_torque_command has "
                       "this many matched subscriptions (the plant resends it until answered), so that a "
                       "recorder misses no command; backlash run: the plant and the recorder"),
    N.subscriber_count("wait_for_state_subscribers", "the same for /controller_state (backlash run: the recorder)"),
    N.DIAGNOSTICS_PERIOD,
    N.ACK_TIMEOUT,
    N.ACK_EVERY,
) + N.REALTIME


class ControllerNode(Refusals, ManagedNode):
    """Base of the controller nodes; subclasses set ``kind`` and implement the two hooks (and,
    for live retuning, :meth:`retune`).

    A managed node (backlash_common.managed_node): configure declares the parameters and builds
    the core, its front end, the subscriptions, the (lifecycle) publishers and the serialized
    templates; activate starts the timers and lets samples through; an inactive node computes
    nothing and publishes nothing (samples offered to it are counted: ``inactive_samples``), while
    it keeps taking the profile inputs (they are published once, latched); re-activated, it takes
    up the sample stream afresh, bumplessly (u_{k-1} := the last command it sent)."""

    kind = "controller"
    #: hook for a scenario with a sensor model: ``front_end(controller, scenario, period_ns,
    #: control_delay)`` -> the controller behind its estimator, kept as ``self.ctrl`` (its reset,
    #: info, fallback_count, and ``sample(...)`` per measured sample, ``joints`` for
    #: estimated_joint_states). backlash_plant.estimation.SampleFrontEnd, set by mpc_node and
    #: pi_node; None: ideal sensors only
    front_end = None
    #: live retuning (backlash_common.retune.Retuner), made by build_controller; None: nothing live
    retuner = None

    # ------------------------------------------------------------------ hooks
    def extra_params(self, scenario) -> tuple:
        """Parameters of the subclass (defaults may come from ``scenario``, which may be None)."""
        return ()

    def build_controller(self, scenario, values: dict):
        """Return the core controller (not yet reset). Raise NodeConfigError for bad values.
        Called by configure (every configuration: declare parameters with ``declare_once``)."""
        raise NotImplementedError

    def retune(self, params):
        """Hook for live retuning: ``params`` (rclpy Parameters of one set-parameters request) are
        about to be set on a configured node (inactive or active). Return None to accept, or an
        ``rcl_interfaces.msg.SetParametersResult`` refusing with its reason. The node's one
        on-set-parameters callback calls it; not called while the parameters are being declared
        (configure) nor while the node is unconfigured. Default: accept (every parameter of this
        class is read-only: rclpy refuses those itself)."""
        return None

    # ------------------------------------------------------------------ setup
    def __init__(self, node_name: str, context=None, own_loop: bool = False, **kwargs):
        super().__init__(node_name, context=context, **kwargs)
        self.own_loop = own_loop
        self.ctrl = None
        self._timers = []
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.autostart_now()

    def _on_set_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult
        if not self.configured:
            return SetParametersResult(successful=True)      # declaring (configure), or unconfigured
        r = self.retune(params)
        return SetParametersResult(successful=True) if r is None else r

    def configure(self) -> None:
        """on_configure: declare and check the parameters, build the core and the topics."""
        p = declare_once(self, COMMON_PARAMS)
        self.cfg = p
        self.sim = p["clock"] == "sim"
        own_loop = self.own_loop
        self.on_sample = not self.sim and p["trigger"] == "sample"
        # the process's own loop takes the subscriptions (wall clock: trigger sample; sim clock:
        # sim_loop waitset); otherwise callbacks on the executor
        self.sample_loop = own_loop and p["receive"] == "waitset" and (self.on_sample or self.sim)
        self._sim_time = None
        if self.sim and not self.get_parameter("use_sim_time").value:
            # simulated time without a /clock subscription: the node clock follows the stamps of
            # /joint_states, which are the /clock values (one message less per step)
            try:
                self._sim_time = SimTime(self)
            except AttributeError:   # pragma: no cover - other rclpy versions
                from rclpy.parameter import Parameter
                self.set_parameters([Parameter("use_sim_time", value=True)])
        sc = load_scenario_param(p["scenario"])
        self.scenario = sc
        self.period = p["period"]
        self.period_ns = N.period_ns(self.period, sc)
        if p["max_jump"] < self.period:
            raise NodeConfigError(f"parameter 'max_jump' = {p['max_jump']!r}: must be >= period = {self.period!r} s "
                                  "(the next sample is a period ahead)")
        self.delay = N.effective_delay(p["control_delay"], sc, p["clock"])
        extra = declare_once(self, self.extra_params(sc))
        self.cfg.update(extra)
        ctrl = self.build_controller(sc, extra)
        # a sensor model: the measured joints go through the estimator front end (no extra hop)
        self.sensed = sc is not None and not sc.sensors.ideal
        if self.sensed:
            if self.front_end is None:
                raise NodeConfigError(f"scenario {sc.name!r}: has a sensor model (sensors) and this node "
                                      f"has no estimator front end")
            try:
                ctrl = self.front_end(ctrl, sc, self.period_ns, self.delay)
            except ValueError as exc:
                raise NodeConfigError(f"scenario {sc.name!r}: estimator: {exc}") from None
        u_init = sc.initial_state()[1] if sc is not None else p["initial_torque"]
        try:
            ctrl.reset(u_init)
        except ValueError as exc:
            raise NodeConfigError(f"initial torque {u_init!r}: {exc}") from None
        self.ctrl = ctrl
        self.u_init = u_init
        steps = p["steps"]
        self.steps = (sc.n_steps if sc is not None else 0) if steps == -1 else steps
        self.end_ns = self.steps * self.period_ns if self.steps else None
        self.max_speed = p["max_speed"]
        self.max_load = p["max_load_torque"]
        self.max_torque = p["max_torque"]
        self.wait_profile = p["wait_for_profile"]

        # state
        self.ref = Schedule(p["default_speed_reference"])
        self.load = Schedule(p["default_load_torque"])
        self.sync = ProfileSync()
        self.pending = None            # (stamp, w_m, w_l, dtheta) awaiting computation (sim)
        self.latest = None             # latest sample (wall)
        self.last_stamp = -1           # stamp of the last computed sample
        self.n = dict(samples=0, rejected_states=0, rejected_reference=0, rejected_load=0,
                      stale_states=0, repeated_states=0, beyond_end=0, profile_waits=0,
                      bad_outputs=0, clamped_outputs=0, stale_ticks=0, errors=0, ack_timeouts=0,
                      state_published=0, backlog_max=0, skipped_samples=0, inactive_samples=0,
                      start_waits=0)
        self._ack_every = p["ack_every"] if self.sim else 0
        self.compute = Samples(400_000)
        self.rt = {}
        self._state_every = 1 if self.sim else p["state_every"]
        self._forget_arrivals()         # wall clock: min(arrival - stamp), see _lateness
        self._rt_off = time.time_ns() - time.monotonic_ns()   # system - monotonic (received_timestamp)
        self._last_info = None
        self._throttle = Throttle(1.0)
        self.ticks = TickStats(self.period_ns)
        self._last_tick_stamp = -1
        # the sample stream served (backlash_common.sample_stream): strays refused, restarts reset
        self.stream = SS.SampleStream(self.period_ns, int(round(p["max_jump"] * 1e9)), p["stream_confirm"],
                                      counters=self.n)
        self._last_u = None             # the last command published (a bumpless reset on resume)
        self._throttle_diag = Throttle(0.1)

        # topics
        # relative names (the node's namespace applies); inputs accept latched and volatile publishers
        R = T.REL
        # lifecycle publishers: nothing leaves an inactive controller
        self.pub_cmd = self.create_lifecycle_publisher(JointState, R.MOTOR_TORQUE_COMMAND,
                                                       T.qos(R.MOTOR_TORQUE_COMMAND))
        self.pub_state = self.create_lifecycle_publisher(ControllerState, R.CONTROLLER_STATE, T.qos(R.CONTROLLER_STATE))
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, R.DIAGNOSTICS, T.qos(R.DIAGNOSTICS))
        # record_batch: the per-sample topics also go to the recorder in batches
        self.tap = self.record_tap(p["record_batch"], p["wait_for_recorder"])
        if self.tap is not None:
            self.pub_cmd, self.pub_state = self.tap.wrap(self.pub_cmd), self.tap.wrap(self.pub_state)
        self.pub_est = self.sub_horizon = None
        self._bare = []
        self._inputs = []
        if self.sample_loop:
            # taken by spin_loop, no executor involved (backlash_common.take)
            from .take import BareInput, BareSubscription
            self.sub_js = BareSubscription(self, JointState, R.JOINT_STATES, T.qos(R.JOINT_STATES))
            self.sub_ref = BareInput(self, JointState, R.SPEED_REFERENCE, self._on_reference,
                                   on_error=self._refuser("rejected_reference"))
            self.sub_load = BareInput(self, JointState, R.LOAD_TORQUE, self._on_load,
                                    on_error=self._refuser("rejected_load"))
            self._inputs = [self.sub_ref, self.sub_load]
            self._bare = [self.sub_js, self.sub_ref, self.sub_load]
        else:
            self.sub_js = self.create_subscription(JointState, R.JOINT_STATES, self._on_joint_states,
                                                   T.qos(R.JOINT_STATES), raw=True)
            self.sub_ref = InputSubscription(self, JointState, R.SPEED_REFERENCE, self._on_reference,
                                   on_error=self._refuser("rejected_reference"))
            self.sub_load = InputSubscription(self, JointState, R.LOAD_TORQUE, self._on_load,
                                    on_error=self._refuser("rejected_load"))
        if self.wait_profile and self.sample_loop:
            self.sub_horizon = BareInput(self, ProfileHorizon, R.PROFILE_HORIZON, self._on_horizon,
                                       on_error=self._refuser("rejected_reference"))
            self._inputs.append(self.sub_horizon)
            self._bare.append(self.sub_horizon)
        elif self.wait_profile:
            self.sub_horizon = InputSubscription(self, ProfileHorizon, R.PROFILE_HORIZON, self._on_horizon,
                                       on_error=self._refuser("rejected_reference"))
        self._t_cmd = CdrTemplate(T.motor_torque_command(0, 0.0), [("effort", 0)])
        # a Planning core with a horizon: every command carries its plan (topics.PLAN_JOINT)
        M = getattr(self.ctrl, "plan_horizon", 0) if isinstance(self.ctrl, Planning) else 0
        self._planning = M > 0
        self._t_plan = (CdrTemplate(T.motor_torque_command(0, 0.0, (0.0,) * M), [("effort", j) for j in range(M + 1)])
                        if M else None)
        self._t_state = ControllerStateCdr(self.period_ns)
        # build the fast layout of joint_states now, not at the first sample (milliseconds)
        parse_joint_states_raw(CdrTemplate(T.joint_states(0, [0.0] * 5, 0.0, 0.0), [("position", 0)]).pack(0, 0.0))
        self._last_cmd = None
        if self.sensed:
            self.pub_est = self.create_lifecycle_publisher(JointState, R.ESTIMATED_JOINT_STATES,
                                                 T.qos(R.ESTIMATED_JOINT_STATES))
            if self.tap is not None:
                self.pub_est = self.tap.wrap(self.pub_est)
            self._t_est = CdrTemplate(T.estimated_joint_states(0, (0.0,) * 4),
                                      [("position", 0), ("position", 1), ("velocity", 0), ("velocity", 1)])
            nan = float("nan")            # build both fast layouts now, not at the first sample
            parse_measured_joint_states_raw(CdrTemplate(T.measured_joint_states(0, 0.0, nan, 0.0, nan, 0.0, 0.0),
                                                        [("position", 0)]).pack(0, 0.0))
        self.get_logger().info(
            f"{self.kind}: clock={p['clock']} period={self.period * 1e6:g} us u_init={u_init:g} N m "
            f"steps={'unlimited' if not self.steps else self.steps} control_delay={self.delay} "
            f"wait_for_profile={self.wait_profile}" + ("" if self.sim else f" trigger={p['trigger']}"))

    def activate(self) -> None:
        """on_activate: the timers start and samples are computed. A re-activation takes up the
        sample stream afresh (the plant may have gone on meanwhile), bumplessly: u_{k-1} := the
        last command sent (the initial torque if none)."""
        if self.activations:
            u = self.u_init if self._last_u is None else self._last_u
            self.ctrl.reset(u)
            p = self.cfg
            self.stream = SS.SampleStream(self.period_ns, int(round(p["max_jump"] * 1e9)), p["stream_confirm"],
                                          counters=self.n)
            self.last_stamp = -1
            self._last_cmd = None
            self.latest = None
            self._last_tick_stamp = -1
            self._last_info = None
            self._forget_arrivals()
        self._timers = [self.create_timer(self.cfg["diagnostics_period"], self.publish_diagnostics)]
        if not self.sim and not self.on_sample:
            self._timers.append(self.create_timer(self.period, self._wall_tick,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME)))

    def deactivate(self) -> None:
        """on_deactivate: no more commands (a sample waiting for its profile is dropped), the
        timers stop; said on /diagnostics before the publishers are disabled."""
        self.pending = None
        self.destroy_entities(*self._timers)
        self._timers = []
        self.publish_diagnostics(full=False)
        if self.tap is not None:
            self.tap.flush()

    def release(self) -> None:
        """on_cleanup / on_shutdown (and a failed configure): every publisher, subscription and
        timer configure or activate created is destroyed."""
        self.destroy_entities(*self._timers, *getattr(self, "_bare", ()))
        self._timers = []
        self._bare = []
        for name in ("pub_cmd", "pub_state", "pub_diag", "pub_est", "sub_js", "sub_ref", "sub_load", "sub_horizon",
                     "tap"):
            self.destroy_entities(getattr(self, name, None))
            setattr(self, name, None)

    # ------------------------------------------------------------------ inputs
    def _on_joint_states(self, raw: bytes, margin_ns: int = 0, arrival: int | None = None) -> None:
        """A sample (CDR bytes); wall clock: skipped if its command could reach the plant only
        later than ``margin_ns`` before its deadline (``_too_late``). ``arrival``: when the
        middleware received it (monotonic ns; the process's own loop knows it), else when taken."""
        if not self.active:
            self.n["inactive_samples"] += 1     # an inactive controller computes nothing
            return
        try:
            if self.sensed:   # the measured joints (the load's NaN if not measured), applied torques
                s, th_m, th_l, w_m, w_l, T_m, T_la = parse_measured_joint_states_raw(raw)
                y = (th_m, th_l, w_m, w_l, T_m, T_la)
            else:
                s, w_m, w_l, th_m, th_l = parse_joint_states_raw(raw)
                y = (w_m, w_l, th_m - th_l)
        except T.MessageError as exc:
            self._reject("rejected_states", f"joint state refused: {exc}", exc.reason)
            return
        if abs(w_m) > self.max_speed or abs(w_l) > self.max_speed:
            self._reject("rejected_states", f"joint state refused: speed (w_m = {w_m!r}, w_l = {w_l!r}) "
                                            f"beyond max_speed = {self.max_speed:g} rad/s", T.OUT_OF_RANGE)
            return
        if s == 0 and not self._readers_matched():
            self.n["start_waits"] += 1           # the plant resends sample 0 until it is answered
            return
        prev = self.stream.last
        if self.sim:
            now = 0
            r = self.stream.offer(s)
        else:
            # the stamp the plant has reached (from the fastest delivery seen) continues the stream
            # too: a plant that stalled publishes only its newest sample, as far ahead as it stalled
            now = time.monotonic_ns()
            r = self.stream.offer(s, now - self._arrival_off)
            if arrival is None:
                arrival = now
        if r not in SS.ANSWERED:
            if r == SS.STRAY and self._throttle("stray_states"):
                self.get_logger().warning(
                    f"joint state refused: t = {s * 1e-9:.6f} s does not continue the sample stream (latest "
                    f"t = {prev * 1e-9:.6f} s; max_jump = {self.cfg['max_jump']:g} s) "
                    f"({self.n['stray_states']} strays so far)")
            if r == SS.STRAY and self._throttle_diag("stray_states"):
                self.publish_diagnostics(full=False)
            return                       # stale or stray: counted by the stream
        if r in SS.RESETS:
            self._stream_reset(r, s, prev)
        if r == SS.REPEAT and s == self.last_stamp:
            if self.sim and self._last_cmd is not None:
                # the plant resent its sample (discovery, a restarted controller): the same command
                # again, no second update
                self.pub_cmd.publish(self._last_cmd)
            self.n["repeated_states"] += 1
            return
        if self.sim:
            if self.end_ns is not None and s >= self.end_ns:
                self.n["beyond_end"] += 1
                return
            self.pending = (s, *y)
            self._try_compute()
        elif self.on_sample:
            # the sample clock drives the controller: compute now (unless its command could only be
            # late: _too_late). A repeat not yet answered is computed: sample 0, resent by the plant,
            # may first have come before the profile was known (profile_waits)
            if self.end_ns is not None and s >= self.end_ns:
                self.n["beyond_end"] += 1
                return
            if self.wait_profile and not self.sync.ready(s, self.ref, self.load):
                # no command from profile values not known to be complete (the plant holds)
                self.n["profile_waits"] += 1
                return
            if self._too_late(s, now, margin_ns, arrival):
                self.n["skipped_samples"] += 1
                if self.sensed:
                    self._observe(s, y)
                return
            self._compute(s, *y)
        elif r != SS.REPEAT:
            if s:
                self._lateness(s, now, arrival)     # (the stamp reached, for the stream rule)
            cur = self.latest
            if self.sensed and cur is not None and cur[0] != self._last_tick_stamp:
                self._observe(cur[0], cur[1:])      # replaced before a tick computed it
            self.latest = (s, *y)

    def _observe(self, s: int, y) -> None:
        """A sensed sample not computed: the estimator still takes its measurement
        (``SampleFrontEnd.observe``), so the next sample computed is estimated as ``backlash sim``
        estimates it."""
        try:
            self.ctrl.observe(s, y, self.load.value_at)
        except Exception as exc:   # noqa: BLE001 - a core failure must not kill the loop
            self.n["errors"] += 1
            if self._throttle("errors"):
                self.get_logger().error(f"estimator update failed at t = {s * 1e-9:.6f} s: {exc}")

    def _readers_matched(self) -> bool:
        """Have /motor_torque_command, /controller_state and record_batch the readers the run waits
        for (matched by this node's writers: a reader the graph shows may not be matched yet, and a
        command published before the match is lost to it: volatile)?"""
        p = self.cfg
        return (self.pub_cmd.get_subscription_count() >= p["wait_for_command_subscribers"]
                and self.pub_state.get_subscription_count() >= p["wait_for_state_subscribers"]
                and (self.tap is None or self.tap.matched()))

    def _stream_reset(self, r: str, s: int, prev: int) -> None:
        """The sample stream started over (RESTART: u_{k-1} := the initial torque, as at start) or
        the controller takes up another one (RESUME, RESYNC: u_{k-1} := the last command sent,
        bumpless): the core and the node's per-stream state start afresh; logged, /diagnostics."""
        u = self.u_init if r == SS.RESTART or self._last_u is None else self._last_u
        try:
            self.ctrl.reset(u)
        except Exception as exc:   # noqa: BLE001 - a failed reset must not kill the loop
            self.n["errors"] += 1
            self.get_logger().error(f"controller reset failed: {exc}")
        self.last_stamp = -1
        self._last_cmd = None
        self.pending = None
        self.latest = None
        self._last_tick_stamp = -1
        if r != SS.RESUME:               # another timeline: its deliveries are measured afresh
            self._forget_arrivals()
        self._last_info = None
        what = {SS.RESTART: "the sample stream restarted", SS.RESUME: "the sample stream resumed (the restart "
                "was a stray sample)", SS.RESYNC: "another sample stream taken up"}[r]
        if self._throttle(r):
            self.get_logger().warning(
                f"{what}: t = {s * 1e-9:.6f} s after t = {prev * 1e-9:.6f} s; controller reset (u_(k-1) = "
                f"{u:g} N m; restarts {self.n['stream_restarts']}, resumes {self.n['stream_resumes']}, "
                f"resyncs {self.n['stream_resyncs']})")
        if self._throttle_diag(r):
            self.publish_diagnostics(full=False)

    def _serve_queue(self, take) -> None:
        """Wall clock, ``receive`` waitset: the samples ``take()`` gives (raw, info) until None.
        The newest is computed, and of those that queued up while the controller was held off the
        ones whose commands can still meet their deadlines with two periods to spare (oldest
        first: the earliest deadline first; so none with a delay of 1 or 2, where the newest
        alone has the time); the others are skipped (counted), as a drive's control
        interrupt skips the overrun ones: their commands could only be late, and computing them
        would make the next ones late too (measured: a controller that computed every queued
        sample fell further behind until the watchdog zeroed the torque)."""
        last = take()
        if last is None:
            return
        r = take()
        queued = None
        while r is not None:             # (a list only when samples queued up)
            if queued is None:
                queued = []
            queued.append(last)
            last = r
            r = take()
        if queued is not None and len(queued) + 1 > self.n["backlog_max"]:
            self.n["backlog_max"] = len(queued) + 1
        if queued is not None or self.n["samples"] % 16 == 0:
            # the profile every 16 samples (published ahead of time; an empty take costs 4-7 us
            # after a wait here)
            for sub in self._inputs:
                sub.drain()
        if queued is not None:
            for q in queued:
                self._on_joint_states(q[0], 2 * self.period_ns, self._arrival(q[1]))
        self._on_joint_states(last[0], 0, self._arrival(last[1]))

    def _arrival(self, info) -> int | None:
        """When the middleware received a sample (monotonic ns) from its take's info (the receive
        thread's time, however late the loop takes it); None where the info does not say."""
        recv = info.get("received_timestamp") if info else None
        return recv - self._rt_off if recv else None

    def _too_late(self, s: int, now: int, margin_ns: int = 0, arrival: int | None = None) -> bool:
        """Wall clock: would the command of sample ``s`` (stamp, ns; taken at ``now``, monotonic ns)
        reach the plant only after its deadline (tick k+N)? The plant's clock (started once sample 0
        was answered) is estimated from the fastest delivery seen (arrival - stamp, its minimum over
        the last few thousand samples, so that a plant whose timeline slipped is followed): a sample
        that arrives more than N periods (less ``margin_ns``) later than that is skipped, its command
        could only be late (a drive's control interrupt skips an overrun the same way)."""
        if s == 0:
            return False          # sample 0 is resent until answered: the plant's clock starts after it
        return self._lateness(s, now, arrival) > self.delay * self.period_ns - margin_ns

    def _forget_arrivals(self) -> None:
        """No delivery seen yet: the next sample's is the fastest (a new stream's timeline)."""
        self._arrival_off = self._arrival_next = 2 ** 62
        self._arrival_count = 0

    def _lateness(self, s: int, now: int, arrival: int | None = None) -> int:
        """Wall clock: how much later (ns) than the fastest delivery seen sample ``s`` is taken (at
        ``now``); the fastest delivery (arrival - stamp, ``arrival`` the middleware's reception,
        default ``now``) is the minimum over the last few thousand samples, this one included. The
        reception, not the taking: a controller held off from the start would otherwise take its
        own lateness for the plant's clock, and a plant's newest sample after a stall for a stray."""
        off = (now if arrival is None else arrival) - s
        if off < self._arrival_next:
            self._arrival_next = off
        self._arrival_count += 1
        if self._arrival_count >= 4000:           # a new window: forget older minima
            self._arrival_off, self._arrival_next, self._arrival_count = self._arrival_next, off, 0
        if off < self._arrival_off:
            self._arrival_off = off
        late = now - s - self._arrival_off
        return late if late > 0 else 0

    def _on_reference(self, msg: JointState) -> None:
        try:
            s, v = checked_profile_value(msg, T.parse_speed_reference, self.max_speed, "w_ref", "rad/s",
                                         "max_speed")
        except T.MessageError as exc:
            self._reject("rejected_reference", f"speed reference refused: {exc}", exc.reason)
            return
        self.ref.add(s, v)
        if len(self.ref) > 64:
            self.ref.prune(max(self.last_stamp, 0))
        if self.pending is not None:
            self._try_compute()

    def _on_load(self, msg: JointState) -> None:
        try:
            s, v = checked_profile_value(msg, T.parse_load_torque, self.max_load, "T_l", "N m",
                                         "max_load_torque")
        except T.MessageError as exc:
            self._reject("rejected_load", f"load torque refused: {exc}", exc.reason)
            return
        self.load.add(s, v)
        if len(self.load) > 64:
            self.load.prune(max(self.last_stamp, 0))
        if self.pending is not None:
            self._try_compute()

    def _on_horizon(self, msg: ProfileHorizon) -> None:
        try:
            self.sync.on_horizon(msg)
        except T.MessageError as exc:
            self._reject("rejected_reference", str(exc), exc.reason)
            return
        if self.pending is not None:
            self._try_compute()

    # ------------------------------------------------------------------ computing
    def _try_compute(self) -> None:
        s = self.pending[0]
        if self.wait_profile and not self.sync.ready(s, self.ref, self.load):
            self.n["profile_waits"] += 1
            return
        pending = self.pending
        self.pending = None
        self._compute(*pending)

    def _compute(self, s: int, *y) -> None:
        """Sample ``s``: ``y`` = (w_m, w_l, dtheta), or with a sensor model the measured joints and
        applied torques (``SampleFrontEnd.sample``)."""
        r = self.retuner
        if r is not None and r.due:
            r.at_sample(s)           # live retuning: what was accepted applies at this sample boundary
        if self._sim_time is not None:
            self._sim_time.set(s)
        w_ref = self.ref.value_at(s)
        T_l = self.load.value_at(s)
        k, rem = divmod(s, self.period_ns)
        t = k * self.period if rem == 0 else s * 1e-9     # as backlash_tools.sim: t_k = k * period
        t0 = time.perf_counter()
        try:
            last = self.last_stamp
            if last >= 0 and s - last > self.period_ns:
                # samples skipped since the last command (or failed): the plant applies that one's
                # plan over their intervals (command_plan), else holds it, and a predicting
                # controller must know
                if self._planning:
                    self.ctrl.resume((s - last) // self.period_ns - 1)
                elif isinstance(self.ctrl, Skippable):
                    self.ctrl.skip((s - last) // self.period_ns - 1)
            if self.sensed:
                u = self.ctrl.sample(s, t, self.period, y, w_ref, T_l, self.load.value_at)
            else:
                u = self.ctrl.update(t, self.period, y[0], y[1], y[2], w_ref, T_l)
        except Exception as exc:   # noqa: BLE001 - a core failure must not kill the loop
            self.n["errors"] += 1
            if self._throttle("errors"):
                self.get_logger().error(f"controller update failed at t = {s * 1e-9:.6f} s: {exc}")
            return
        dt = time.perf_counter() - t0
        self.last_stamp = s
        self.compute.add(dt)
        if not math.isfinite(u):
            self.n["bad_outputs"] += 1
            if self._throttle("bad_outputs"):
                self.get_logger().error(f"controller output {u!r} at t = {s * 1e-9:.6f} s not published")
            self._last_cmd = None       # a resent sample gets no command either
            return
        if u > self.max_torque or u < -self.max_torque:
            self.n["clamped_outputs"] += 1
            u = self.max_torque if u > 0 else -self.max_torque
        plan = self.ctrl.plan() if self._planning else ()
        if plan and max(map(abs, plan)) <= self.max_torque:     # (finite: the controller's outputs)
            cmd = self._t_plan.pack(s, u, *plan)
        else:                    # none yet, or one the plant would refuse: the command alone
            cmd = self._t_cmd.pack(s, u)
            if plan and self.sensed:
                self.ctrl.drop_plan()    # (the front end's bridge over a gap: the plant holds)
        self.pub_cmd.publish(cmd)
        self._last_cmd = cmd
        prev = self.u_init if self._last_u is None else self._last_u   # u_{k-1}, for delta_u
        self._last_u = u
        info = self.ctrl.info
        n = self.n["samples"] = self.n["samples"] + 1
        key = (info.mode_code, info.fallback)
        if self._state_every == 1 or info.fallback or key != self._last_info or n % self._state_every == 1:
            # wall clock: on change (and every fallback step) and every state_every samples
            self._last_info = key
            self.n["state_published"] += 1
            self.pub_state.publish(self._t_state.pack(s, info.mode_code, info.fallback, dt, u, u - prev))
        if self.pub_est is not None and (self._state_every == 1 or n % self._state_every == 1):
            # the estimate, for monitoring (wall clock: every state_every samples)
            self.pub_est.publish(self._t_est.pack(s, *self.ctrl.joints))
        if self._ack_every and n % self._ack_every == 0:
            if not wait_acked((self.pub_cmd, self.pub_state) + ((self.pub_est,) if self.pub_est else ()),
                              self.cfg["ack_timeout"]):
                self.n["ack_timeouts"] += 1
        if n <= 64 or n % 64 == 0:
            # the process's CPU is a system call here (0.6 us): read every 64 samples in a long run
            if n == 1:
                self._cpu0 = time.process_time()
            self._cpu1 = time.process_time()
            self._cpu_n = n

    def spin_loop(self, executor, should_stop) -> bool:
        """The process's loop (run_node). Wall clock: apply the real-time settings; with trigger
        sample wait for samples on a wait set and compute each as it arrives (profile inputs taken
        first), the executor only every 0.1 s (timers, services). Sim clock with receive waitset:
        the same loop, lockstep (a sample may wait for the profile). False: the default loop runs."""
        p = self.cfg
        if not self.sim:
            def warn(text):
                self.get_logger().warning(text)
            self.rt = apply_realtime(p["thread_priority"], p["cpu_affinity"], p["lock_memory"], warn,
                                     cpu_dma_latency=p["cpu_dma_latency"], reception_above=self.on_sample)
        if not self.sample_loop:
            return False
        from .take import Waiter
        # sim clock: a sample may wait for the profile, so the inputs wake the loop too
        waiter = Waiter(self.context, [self.sub_js] + ([s for i in self._inputs for s in i.subscriptions]
                                                       if self.sim else []))
        take = self.sub_js.take
        spin_ns = 100_000_000           # the executor (timers, services) every 0.1 s: ~100 us each
        next_spin = time.monotonic_ns()
        quiet = not self.sim            # real time: no collector pauses in the loop
        if quiet:
            gc.collect()
            gc.freeze()                 # (the loop's allocations are acyclic)
            gc.disable()
        try:
            while not should_stop():
                waiter.wait(2_000_000)
                if self.sim:
                    for sub in self._inputs:
                        sub.drain()
                if self.sim:
                    # lockstep: every sample, in order
                    while True:
                        r = take()
                        if r is None:
                            break
                        for sub in self._inputs:
                            sub.drain()
                        self._on_joint_states(r[0])
                else:
                    self._serve_queue(take)
                now = time.monotonic_ns()
                if now >= next_spin:
                    next_spin = now + spin_ns
                    for sub in self._inputs:
                        sub.drain()
                    executor.spin_once(timeout_sec=0)
        finally:
            if quiet:
                gc.enable()
        return True

    def destroy_node(self):
        for s in getattr(self, "_bare", ()):
            s.destroy()
        self._bare = []
        return super().destroy_node()

    def _wall_tick(self) -> None:
        self.ticks.tick(time.monotonic_ns())
        cur = self.latest
        if cur is None:
            return
        s = cur[0]
        if self.end_ns is not None and s >= self.end_ns:
            return
        if s == self._last_tick_stamp:
            # no new sample since the last tick: the output is held (the plant keeps the last
            # command); recomputing would integrate the same measurement twice
            self.n["stale_ticks"] += 1
            return
        self._last_tick_stamp = s
        self._compute(*cur)

    # ------------------------------------------------------------------ reporting
    def stats(self, full: bool = True) -> dict:
        """Counters and timings; ``full`` adds medians and p99 (sorts the sample rings)."""
        out = dict(self.n)
        info = self.ctrl.info
        out["mode"] = info.mode
        out["mode_code"] = info.mode_code
        out["fallback_count"] = getattr(self.ctrl, "fallback_count", 0)
        out["last_sample"] = self.last_stamp * 1e-9 if self.last_stamp >= 0 else -1.0
        out.update(flatten("compute_time_", self.compute.summary(full=full)))
        out["control_delay"] = self.delay
        if self.retuner is not None:
            out.update(self.retuner.n)
        if self.sensed:
            out["estimator"] = self.scenario.estimator.type
            out.update(self.ctrl.n)
        if self.n["samples"] > 1:
            out["cpu_per_sample"] = (self._cpu1 - self._cpu0) / (self._cpu_n - 1)
            out["cpu_share"] = out["cpu_per_sample"] / self.period
        if not self.sim:
            out["trigger"] = self.cfg["trigger"]
            out.update(flatten("rt_", self.rt))
            if not self.on_sample:
                out.update(flatten("tick_", self.ticks.summary()))
        return out

    def publish_diagnostics(self, full: bool = False) -> None:
        if self.tap is not None:
            self.tap.poll()              # (a timer: the batch of a controller that has no sample)
        st = self.stats(full)
        bad = (st["rejected_states"] + st["rejected_reference"] + st["rejected_load"] + st["bad_outputs"]
               + st["errors"] + st["stray_states"] + st["stream_restarts"] + st["stream_resumes"]
               + st["stream_resyncs"])
        level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        self.pub_diag.publish(diag_array(max(self.last_stamp, 0), [
            diag_status(f"{self.get_name()}: {self.kind} controller", f"backlash_{self.kind}", st, level,
                        f"mode {st['mode']}")]))

    def on_stop(self, reason: str = "") -> None:
        if not self.configured:
            return
        if self.active:
            self.publish_diagnostics(full=True)
        if self.tap is not None:
            self.tap.flush()
        if not wait_acked([self.pub_cmd, self.pub_state, self.pub_diag] + ([self.pub_est] if self.pub_est else [])
                          + ([self.tap.publisher] if self.tap is not None else []),
                          self.cfg["ack_timeout"]):
            self.get_logger().warning("some readers did not acknowledge every command before exit")
        st = self.stats()
        keys = ("samples", "control_delay", "fallback_count", "rejected_states", "repeated_states", "stale_states",
                "stray_states", "stream_restarts", "stream_resumes", "stream_resyncs", "bad_outputs",
                "compute_time_median", "compute_time_p99", "cpu_per_sample", "tick_missed", "tick_late",
                "stale_ticks")
        self.get_logger().info("summary: " + ", ".join(f"{k}={st.get(k)}" for k in keys if k in st))
        self.get_logger().info("stats " + json.dumps(st))

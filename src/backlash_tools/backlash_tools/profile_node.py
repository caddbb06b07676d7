"""``profile_node``: publishes ``speed_reference`` and ``load_torque`` from a scenario file.

Topic names are relative: in the node's namespace (``--ros-args -r __ns:=/drive2``).

Both profiles are published *on change*, reliable and transient-local (late joiners get them),
each message stamped with the sample time from which its value applies: the first value at
t = 0, then one message at every sample where the value changes (a step: one message; a linear
ramp: one per sample of the ramp). The values are ``Scenario.reference_samples()`` and
``load_torque_samples()``, the very floats ``backlash sim`` uses. After the end of the scenario
the last values hold.

Changes are published *ahead of time*, with their future stamps; receivers keep them in a
schedule keyed by stamp (``backlash_common.profile_sync.Schedule``). After each burst the node
publishes ``profile_horizon`` (see ``backlash_common.profile_sync.PROFILE_HORIZON``): every profile message with
stamp <= H is out, and which one was last, so that a receiver with ``wait_for_profile`` knows
for certain when it has the values for a sample, whatever the scheduling.

If each profile has at most ``burst`` messages (all step profiles), everything is published at
start and the horizon is "forever": no message per step, no /clock subscription. Longer
schedules (long ramps) are published in a window of ``lookahead`` messages per topic ahead of
the plant's time, which the node follows on the sample stamps of ``joint_states`` (sim clock; on
``/clock`` until the first sample arrives, so no /clock is needed) or estimates from the first
``joint_states`` it sees and its wall clock (wall clock). On the wall clock, run as its own
process, it applies ``thread_priority``, ``cpu_affinity``, ``lock_memory`` and ``cpu_dma_latency``.

A managed node (backlash_common.managed_node): configure reads the scenario and builds the
schedules and the (lifecycle) publishers; activate starts publishing (once the subscribers are
matched); deactivate stops the windowed publishing where it is (what was published stays in the
transient-local history); re-activated it goes on from there.
"""
from __future__ import annotations

import bisect
import struct
import time

import numpy as np
from backlash_msgs.msg import ProfileHorizon
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from backlash_common import topics as T
from backlash_common import node_parameters as N
from backlash_common.managed_node import ManagedNode, declare_once
from backlash_common.parameters import NodeConfigError, P, load_scenario_param
from backlash_common.profile_sync import FOREVER_NS, PROFILE_HORIZON, horizon_message, horizon_qos
from backlash_common.realtime import apply_realtime
from backlash_common.runner import run_node, wait_acked
from backlash_common.plant_params import SAMPLE_PERIOD

NODE_NAME = "profile"

PARAMS = (
    N.AUTOSTART,
    N.CLOCK.variant(description="sim: follow /clock for windowed publishing; wall: follow the plant's time "
                    "estimated from its first /joint_states"),
    N.SCENARIO.variant(description="scenario YAML (path, or name of a file in scenarios/); empty: constant "
                       "speed_reference and load_torque below"),
    P("speed_reference", 0.0, "w_ref held from t = 0 when there is no scenario", unit="rad/s"),
    P("load_torque", 0.0, "T_l held from t = 0 when there is no scenario", unit="N m"),
    P("burst", 500, "publish everything at start if each profile has at most this many messages "
      "(else windowed, see lookahead)", ge=1, le=1000),
    P("lookahead", 200, "windowed publishing: messages per topic kept published ahead of the "
      "plant's time", ge=1, le=900),
    N.subscriber_count("wait_for_reference_subscribers", "publish nothing until /speed_reference has this "
                       "many matched subscriptions (live delivery instead of the slower transient-local "
                       "catch-up)"),
    N.subscriber_count("wait_for_load_subscribers", "likewise for /load_torque"),
    N.subscriber_count("wait_for_horizon_subscribers", "likewise for /profile_horizon"),
) + N.REALTIME


def change_messages(values: np.ndarray, period_ns: int) -> list[tuple[int, float]]:
    """(stamp_ns, value) at k = 0 and at every k where values[k] != values[k-1]."""
    v = np.asarray(values, dtype=float)
    ks = [0] + (np.nonzero(v[1:] != v[:-1])[0] + 1).tolist()
    return [(int(k) * period_ns, float(v[k])) for k in ks]


class ProfileNode(ManagedNode):
    def __init__(self, context=None, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, context=context, **kwargs)
        self._timers = []
        self._sub = self._sub_samples = None
        self.autostart_now()

    def configure(self) -> None:
        """on_configure: the scenario's schedules checked, the publishers created."""
        p = declare_once(self, PARAMS)
        self.cfg = p
        sc = load_scenario_param(p["scenario"])
        if sc is not None:
            pns = sc.period_ns
            self.ref = change_messages(sc.reference_samples(), pns)
            self.tl = change_messages(sc.load_torque_samples(), pns)
            self.period_ns = pns
            label = f"scenario {sc.name}"
        else:
            self.ref = [(0, p["speed_reference"])]
            self.tl = [(0, p["load_torque"])]
            self.period_ns = int(round(SAMPLE_PERIOD * 1e9))
            label = "constant"
        for name, sched in (("speed_reference", self.ref), ("load_torque", self.tl)):
            for _, v in sched:
                if not np.isfinite(v):
                    raise NodeConfigError(f"{name}: value {v!r} is not finite")
        self.n_pub = {"ref": 0, "tl": 0}
        self.horizon = -1
        R = T.REL          # relative names: the node's namespace applies
        pub = self.create_lifecycle_publisher    # nothing leaves an inactive profile node
        self.pub_ref = pub(JointState, R.SPEED_REFERENCE, T.qos(R.SPEED_REFERENCE))
        self.pub_tl = pub(JointState, R.LOAD_TORQUE, T.qos(R.LOAD_TORQUE))
        self.pub_h = pub(ProfileHorizon, R.PROFILE_HORIZON, T.qos(R.PROFILE_HORIZON))
        self.windowed = max(len(self.ref), len(self.tl)) > p["burst"]
        self._sub = None
        self._sub_samples = None
        self._t_est = None
        self._next_wake = -1
        self.started = False
        self._start_timer = None
        self.get_logger().info(
            f"{label}: {len(self.ref)} speed-reference and {len(self.tl)} load-torque changes"
            f"{', windowed (lookahead ' + str(p['lookahead']) + ')' if self.windowed else ''}")

    def activate(self) -> None:
        """on_activate: publish once the subscribers are matched (re-activated: go on)."""
        if self.started:
            self._follow()
        elif self._subscribers_ready():
            self._begin()
            self.get_logger().info("profiles published")
        else:
            self._start_timer = self.create_timer(0.005, self._try_begin,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._timers.append(self._start_timer)
            self.get_logger().info("waiting for subscribers")

    def deactivate(self) -> None:
        """on_deactivate: the windowed publishing stops where it is."""
        self.destroy_entities(*self._timers, self._sub, self._sub_samples)
        self._timers = []
        self._sub = self._sub_samples = self._start_timer = None

    def release(self) -> None:
        """on_cleanup / on_shutdown: publishers, subscriptions and timers destroyed."""
        self.deactivate()
        for name in ("pub_ref", "pub_tl", "pub_h"):
            self.destroy_entities(getattr(self, name, None))
            setattr(self, name, None)

    def _subscribers_ready(self) -> bool:
        return (self.pub_ref.get_subscription_count() >= self.cfg["wait_for_reference_subscribers"]
                and self.pub_tl.get_subscription_count() >= self.cfg["wait_for_load_subscribers"]
                and self.pub_h.get_subscription_count() >= self.cfg["wait_for_horizon_subscribers"])

    def _try_begin(self) -> None:
        if self.active and not self.started and self._subscribers_ready():
            self._start_timer.cancel()
            self._begin()
            self.get_logger().info("subscribers matched: profiles published")

    def _begin(self) -> None:
        self.started = True
        if not self.windowed:
            self._publish_until(None)
        else:
            self._publish_until(0)
            self._follow()

    def _follow(self) -> None:
        """Windowed: follow the plant's time (subscriptions, the wall clock's timer)."""
        if self.windowed and self._next_wake is not None:
            p = self.cfg
            R = T.REL
            if p["clock"] == "sim":
                # the plant's time: the sample stamps of this namespace's joint_states (no /clock
                # needed: several plants may share a domain), and /clock until the first sample
                self._sub = self.create_subscription(ClockMsg, R.CLOCK, self._on_clock, T.qos(R.CLOCK))
                self._sub_samples = self.create_subscription(JointState, R.JOINT_STATES, self._on_sample,
                                                             T.qos(R.JOINT_STATES), raw=True)
            else:
                self._sub = self.create_subscription(JointState, R.JOINT_STATES, self._on_first_state,
                                                     T.qos(R.JOINT_STATES))
                self._timers.append(self.create_timer(0.02, self._wall_window,
                                                      clock=Clock(clock_type=ClockType.STEADY_TIME)))

    # ------------------------------------------------------------------ publishing
    def _publish_until(self, t_ns) -> None:
        """Publish, per topic, everything (t_ns None) or up to ``lookahead`` messages past t_ns."""
        look = self.cfg["lookahead"]
        h = FOREVER_NS
        last = []
        for key, sched, pub, build in (("ref", self.ref, self.pub_ref, T.speed_reference),
                                       ("tl", self.tl, self.pub_tl, T.load_torque)):
            if t_ns is None:
                target = len(sched)
            else:
                due = bisect.bisect_right(sched, (t_ns, float("inf")))
                target = min(len(sched), due + look)
            i = self.n_pub[key]
            while i < target:
                s, v = sched[i]
                pub.publish(build(s, v))
                i += 1
            self.n_pub[key] = i
            if i < len(sched):
                h = min(h, sched[i][0] - 1)
            last.append(sched[i - 1][0] if i > 0 else -1)
        if h != self.horizon:
            self.horizon = h
            self.pub_h.publish(horizon_message(h, last[0], last[1]))
        # next time the window must move: when the plant reaches the stamp of a message that
        # is `look/2` before the end of a window
        wakes = []
        for key, sched in (("ref", self.ref), ("tl", self.tl)):
            i = self.n_pub[key]
            if i < len(sched):
                wakes.append(sched[max(0, i - look // 2)][0])
        self._next_wake = min(wakes) if wakes else None
        if self._next_wake is None:
            self._drop_time_subscriptions(clock_only=False)

    def _drop_time_subscriptions(self, clock_only: bool) -> None:
        if self._sub is not None:
            self.destroy_subscription(self._sub)
            self._sub = None
        if not clock_only and self._sub_samples is not None:
            self.destroy_subscription(self._sub_samples)
            self._sub_samples = None

    def _on_clock(self, msg: ClockMsg) -> None:
        t = T.stamp_ns(msg.clock)
        if self._next_wake is not None and t >= self._next_wake:
            self._publish_until(t)

    def _on_sample(self, raw: bytes) -> None:
        if len(raw) < 12:
            return
        sec, nsec = struct.unpack_from("<iI" if raw[1] else ">iI", raw, 4)   # header.stamp
        if self._sub is not None:
            self._drop_time_subscriptions(clock_only=True)   # the samples are the plant's time
        t = sec * 1_000_000_000 + nsec
        if self._next_wake is not None and t >= self._next_wake:
            self._publish_until(t)

    def _on_first_state(self, msg: JointState) -> None:
        if self._t_est is None:
            self._t_est = (T.stamp_ns(msg.header.stamp), time.monotonic_ns())
            self.destroy_subscription(self._sub)
            self._sub = None

    def _wall_window(self) -> None:
        if self._t_est is None or self._next_wake is None:
            return
        s0, w0 = self._t_est
        t = s0 + (time.monotonic_ns() - w0)
        if t >= self._next_wake:
            self._publish_until(t)

    def spin_loop(self, executor, should_stop) -> bool:
        """Own process (run_node), wall clock: apply the real-time settings; then the default loop."""
        if self.cfg["clock"] == "wall":
            p = self.cfg
            self.rt = apply_realtime(p["thread_priority"], p["cpu_affinity"], p["lock_memory"],
                                     self.get_logger().warning, cpu_dma_latency=p["cpu_dma_latency"])
        return False

    def on_stop(self, reason: str = "") -> None:
        if not self.configured:
            return
        wait_acked([self.pub_ref, self.pub_tl, self.pub_h], 2.0)
        self.get_logger().info(f"published {self.n_pub['ref']}/{len(self.ref)} speed-reference and "
                               f"{self.n_pub['tl']}/{len(self.tl)} load-torque messages")


def main(args=None) -> int:
    return run_node(lambda ctx: ProfileNode(context=ctx), args, prog="profile_node")


if __name__ == "__main__":
    raise SystemExit(main())

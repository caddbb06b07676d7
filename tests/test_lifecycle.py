"""Managed (lifecycle) nodes in process: every transition of plant, PI, MPC and profile node,
nothing published by an inactive node, no command from an inactive controller, the plant at zero
torque once its controller is deactivated and stopped while it is itself inactive, reconfigure
after cleanup, a bad parameter at configure (failure with the reason, nothing built)."""
from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rclpy.lifecycle import TransitionCallbackReturn as R
from sensor_msgs.msg import JointState

from backlash_common import topics as T
from backlash_plant.plant_node import PlantNode
from backlash_pi.pi_node import PINode
from backlash_tools.profile_node import ProfileNode

from support import Harness, params

pytestmark = pytest.mark.ros

PNS = 250_000


def _mpc(**kw):
    from backlash_mpc.mpc_node import MPCNode
    return MPCNode(**kw)


MAKERS = {"plant": PlantNode, "pi": PINode, "mpc": _mpc, "profile": ProfileNode}


def _entities(node) -> tuple:
    """(publishers, subscriptions, timers) the node holds (rclpy's own lists)."""
    return len(list(node.publishers)), len(list(node.subscriptions)), len(list(node.timers))


@pytest.fixture
def h():
    harness = Harness()
    yield harness
    harness.close()


def _client(h, topics=(T.JOINT_STATES, T.MOTOR_TORQUE_COMMAND, T.DIAGNOSTICS)):
    n = h.client("lc_client")
    got = {t: [] for t in topics}
    types = {T.DIAGNOSTICS: DiagnosticArray}
    for t in topics:
        n.create_subscription(types.get(t, JointState), t, lambda m, t=t: got[t].append(m), T.qos(t))
    return n, got


@pytest.mark.parametrize("kind", list(MAKERS))
def test_every_transition(h, kind):
    """unconfigured -> inactive -> active -> inactive -> unconfigured -> inactive -> finalized,
    through the node's own standard services (as ``ros2 lifecycle set`` calls them); cleanup
    leaves exactly the entities of an unconfigured node; activate adds only timers."""
    node = h.add(MAKERS[kind](context=h.ctx, parameter_overrides=params(autostart=False)))
    cli = h.client("lc_srv")
    name = node.get_fully_qualified_name()
    change = cli.create_client(ChangeState, f"{name}/change_state")
    get = cli.create_client(GetState, f"{name}/get_state")
    avail = cli.create_client(GetAvailableTransitions, f"{name}/get_available_transitions")
    assert h.spin_until(lambda: change.service_is_ready() and get.service_is_ready() and avail.service_is_ready(), 10)

    def call(client, req):
        f = client.call_async(req)
        assert h.spin_until(f.done, 30), "no answer from the lifecycle service"
        return f.result()

    def state():
        return call(get, GetState.Request()).current_state.label

    def go(tid) -> bool:
        return call(change, ChangeState.Request(transition=Transition(id=tid))).success

    def transitions():
        return {t.transition.label for t in call(avail, GetAvailableTransitions.Request()).available_transitions}

    bare = _entities(node)
    assert state() == "unconfigured" and not node.configured and not node.active
    assert {"configure", "shutdown"} <= transitions()
    assert go(Transition.TRANSITION_CONFIGURE) and state() == "inactive" and node.configured
    configured = _entities(node)
    assert configured[0] > bare[0]          # its publishers exist now (disabled)
    assert {"activate", "cleanup"} <= transitions()
    assert go(Transition.TRANSITION_ACTIVATE) and state() == "active" and node.active
    assert _entities(node)[:2] == configured[:2]
    assert go(Transition.TRANSITION_DEACTIVATE) and state() == "inactive" and not node.active
    assert _entities(node) == configured
    assert go(Transition.TRANSITION_CLEANUP) and state() == "unconfigured" and not node.configured
    assert _entities(node) == bare
    assert go(Transition.TRANSITION_CONFIGURE) and state() == "inactive"     # reconfigure after cleanup
    assert _entities(node) == configured
    assert go(Transition.TRANSITION_INACTIVE_SHUTDOWN) and state() == "finalized"
    assert _entities(node) == bare and node.finished
    assert transitions() == set()                        # finalized: nothing more


@pytest.mark.parametrize("kind", ["plant", "pi", "profile"])
def test_bad_parameter_at_configure_fails_with_the_reason(h, kind):
    bad = {"plant": dict(max_catchup=0), "pi": dict(p=-1.0), "profile": dict(lookahead=0)}[kind]
    text = {"plant": "parameter 'max_catchup' = 0: must be >= 1", "pi": "parameter 'p' = -1.0: must be finite, >= 0",
            "profile": "parameter 'lookahead' = 0: must be >= 1"}[kind]
    node = h.add(MAKERS[kind](context=h.ctx, parameter_overrides=params(autostart=False, **bad)))
    bare = _entities(node)
    for _ in range(2):       # the same refusal again: the parameter cannot change (read-only)
        assert node.trigger_configure() == R.FAILURE
        assert node.lifecycle_state() == "unconfigured" and not node.configured
        assert node.config_error.startswith(text) and "\n" not in node.config_error
        assert _entities(node) == bare
    with pytest.raises(Exception):
        node.trigger_activate()      # not a transition of the unconfigured state


def _standalone_pi(h, **kw):
    return h.add(PINode(context=h.ctx, parameter_overrides=params(autostart=False, default_speed_reference=10.0, **kw)))


def test_no_command_leaves_an_inactive_controller(h):
    """Samples offered to a configured but inactive PI (and to one deactivated after answering)
    get no command, no controller_state, no diagnostics; counted as inactive_samples."""
    node = _standalone_pi(h)
    cli, got = _client(h, (T.MOTOR_TORQUE_COMMAND, T.DIAGNOSTICS))
    js = cli.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
    assert node.trigger_configure() == R.SUCCESS
    assert h.spin_until(lambda: js.get_subscription_count() >= 1, 10)

    def offer(ks):
        for k in ks:
            js.publish(T.joint_states(k * PNS, [0.0] * 5, 0.0, 0.0))
            h.spin_for(0.02)

    offer(range(3))
    h.spin_for(0.3)
    assert node.n["inactive_samples"] == 3 and node.n["samples"] == 0 and node.n["state_published"] == 0
    assert all(not v for v in got.values()), {k: len(v) for k, v in got.items()}
    assert node.trigger_activate() == R.SUCCESS
    offer(range(3, 6))
    assert h.spin_until(lambda: len(got[T.MOTOR_TORQUE_COMMAND]) == 3, 10)
    u = [m.effort[0] for m in got[T.MOTOR_TORQUE_COMMAND]]
    assert all(v != 0.0 and np.isfinite(v) for v in u)          # w_ref = 10 rad/s at rest: it commands
    assert node.trigger_deactivate() == R.SUCCESS
    h.spin_for(0.2)
    n_diag = len(got[T.DIAGNOSTICS])          # the deactivation says so on /diagnostics, once
    assert n_diag >= 1
    offer(range(6, 10))
    h.spin_for(0.5)
    assert len(got[T.MOTOR_TORQUE_COMMAND]) == 3 and node.n["samples"] == 3 and node.n["state_published"] == 3
    assert node.n["inactive_samples"] == 3 + 4
    assert len(got[T.DIAGNOSTICS]) == n_diag
    # re-activated: it takes up the stream afresh, bumplessly (u_(k-1) = its last command)
    assert node.trigger_activate() == R.SUCCESS
    offer(range(10, 12))
    assert h.spin_until(lambda: len(got[T.MOTOR_TORQUE_COMMAND]) == 5, 10)
    stamps = [T.stamp_ns(m.header.stamp) for m in got[T.MOTOR_TORQUE_COMMAND]]
    assert stamps == [k * PNS for k in (3, 4, 5, 10, 11)]


def _loop(h, plant_kw=None, pi_kw=None):
    """A lockstep plant and PI in process (no scenario), w_ref = 10 rad/s from rest."""
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(autostart=False, **(plant_kw or {}))))
    pi = _standalone_pi(h, **(pi_kw or {}))
    cli, got = _client(h)
    for n in (pi, plant):
        assert n.trigger_configure() == R.SUCCESS
    assert pi.trigger_activate() == R.SUCCESS
    assert plant.trigger_activate() == R.SUCCESS
    return plant, pi, got


def _efforts(got, k_from):
    """{sample: T_m that acted over the interval ending at it} for samples >= k_from."""
    return {T.stamp_ns(m.header.stamp) // PNS: m.effort[0] for m in got[T.JOINT_STATES]
            if T.stamp_ns(m.header.stamp) // PNS >= k_from}


def test_plant_holds_zero_torque_once_its_controller_is_deactivated(h):
    """Lockstep: the controller stops answering; after sim_wait_timeout the plant steps holding
    the last command for command_timeout (4 samples), then applies zero torque, and says so
    (watchdog in the log and on /diagnostics)."""
    plant, pi, got = _loop(h, plant_kw=dict(sim_wait_timeout=0.02, command_timeout=0.001))
    assert h.spin_until(lambda: plant.k >= 40, 30)
    assert pi.trigger_deactivate() == R.SUCCESS
    k0 = plant.k
    assert h.spin_until(lambda: plant.k >= k0 + 12, 30)
    assert pi.n["inactive_samples"] >= 1
    held = plant.n["zero_torque_steps"]
    assert held >= 1 and plant.n["watchdog_trips"] == 1 and plant.watchdog_active
    h.spin_for(0.2)
    eff = _efforts(got, k0 + 8)      # the last command held over 4 samples, then zero
    assert eff and all(v == 0.0 for v in eff.values()), eff
    before = _efforts(got, 1)
    assert any(v != 0.0 for k, v in before.items() if k <= k0)
    diag = [s for m in got[T.DIAGNOSTICS] for s in m.status if "plant" in s.name]
    assert any("watchdog" in s.message for s in diag)


def test_plant_inactive_stops_and_goes_on_from_the_same_sample(h):
    plant, pi, got = _loop(h)
    assert h.spin_until(lambda: plant.k >= 30, 30)
    assert plant.trigger_deactivate() == R.SUCCESS
    h.spin_for(0.2)
    k0, n_js = plant.k, len(got[T.JOINT_STATES])
    diag = [s for m in got[T.DIAGNOSTICS] for s in m.status if "plant" in s.name]
    assert diag and diag[-1].message.startswith("inactive") and diag[-1].level == diag[-1].WARN
    h.spin_for(0.5)
    assert plant.k == k0 and len(got[T.JOINT_STATES]) == n_js          # nothing steps, nothing published
    assert plant.lifecycle_state() == "inactive"
    assert plant.trigger_activate() == R.SUCCESS
    assert h.spin_until(lambda: plant.k >= k0 + 20, 30)
    stamps = sorted({T.stamp_ns(m.header.stamp) // PNS for m in got[T.JOINT_STATES]})
    assert stamps == list(range(0, stamps[-1] + 1))                     # the same sample stream, no gap
    assert plant.n["watchdog_trips"] == 0


def test_reconfigure_after_cleanup_runs_again(h):
    plant, pi, got = _loop(h)
    assert h.spin_until(lambda: plant.k >= 20, 30)
    for n in (plant, pi):
        assert n.trigger_deactivate() == R.SUCCESS
        assert n.trigger_cleanup() == R.SUCCESS
        assert n.lifecycle_state() == "unconfigured"
    got[T.JOINT_STATES].clear()
    for n in (pi, plant):
        assert n.trigger_configure() == R.SUCCESS
    assert pi.trigger_activate() == R.SUCCESS and plant.trigger_activate() == R.SUCCESS
    assert h.spin_until(lambda: plant.k >= 20, 30)     # a new plant from sample 0, answered
    assert min(T.stamp_ns(m.header.stamp) for m in got[T.JOINT_STATES]) == 0
    assert pi.n["samples"] >= 20


def test_a_transition_not_available_is_refused_and_the_node_lives_on(h):
    """``ros2 lifecycle set /pi activate`` on an unconfigured node, or a repeated request, is
    answered success = false (rclpy alone raises out of the service callback)."""
    node = _standalone_pi(h)
    cli = h.client("lc_bad")
    change = cli.create_client(ChangeState, f"{node.get_fully_qualified_name()}/change_state")
    assert h.spin_until(change.service_is_ready, 10)

    def go(tid) -> bool:
        f = change.call_async(ChangeState.Request(transition=Transition(id=tid)))
        assert h.spin_until(f.done, 10)
        return f.result().success

    assert not go(Transition.TRANSITION_ACTIVATE) and node.lifecycle_state() == "unconfigured"
    assert go(Transition.TRANSITION_CONFIGURE)
    assert not go(Transition.TRANSITION_CONFIGURE) and node.lifecycle_state() == "inactive"
    assert go(Transition.TRANSITION_ACTIVATE) and node.active


def test_wall_clock_plant_reactivated_and_controller_deactivated(h):
    """Wall clock (the plant's 4 kHz timer in process): a deactivated plant's sampling clock stops
    and restarts one period after its re-activation (the inactive time is neither caught up nor
    counted as missed); a deactivated controller leaves the plant at zero torque once the held
    command is older than command_timeout."""
    timeout = 0.005
    # catchup_publish 0: every sample is published, also by a tick that comes late on a busy
    # machine (the default publishes only the newest of those: the stamps below would have gaps)
    plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(
        autostart=False, clock="wall", wait_for_subscribers=1, control_delay=1, command_timeout=timeout,
        catchup_publish=0)))
    pi = _standalone_pi(h, clock="wall", control_delay=1)
    cli, got = _client(h)
    for n in (pi, plant):
        assert n.trigger_configure() == R.SUCCESS
    assert pi.trigger_activate() == R.SUCCESS and plant.trigger_activate() == R.SUCCESS
    assert h.spin_until(lambda: plant.k >= 100, 30)
    assert plant.trigger_deactivate() == R.SUCCESS
    k0 = plant.k
    # what was published before is still being delivered (tens of ms on a loaded machine): up to
    # sample k0, the last (one reliable writer: in order)
    js = got[T.JOINT_STATES]
    assert h.spin_until(lambda: js and T.stamp_ns(js[-1].header.stamp) == k0 * PNS, 10), (k0, len(js))
    n_js, missed0, dropped0 = len(got[T.JOINT_STATES]), plant.n["missed_periods"], plant.n["dropped_periods"]
    h.spin_for(0.3)                     # 1200 periods inactive
    assert plant.k == k0 and len(got[T.JOINT_STATES]) == n_js
    t_act = time.monotonic_ns()
    assert plant.trigger_activate() == R.SUCCESS
    assert h.spin_until(lambda: plant.k >= k0 + 100, 30)
    # the timeline since the re-activation (periods stepped, late or not, and dropped) is no longer
    # than the time since the re-activation: the 1200 inactive periods are neither caught up nor
    # dropped (a host stall meanwhile only moves both; the missed periods are within the stepped)
    elapsed = (time.monotonic_ns() - t_act) // PNS
    timeline = (plant.k - k0) + (plant.n["dropped_periods"] - dropped0)
    assert timeline <= elapsed + 1, (timeline, elapsed, plant.n["missed_periods"] - missed0)
    assert plant.n["missed_periods"] - missed0 <= plant.k - k0
    stamps = sorted({T.stamp_ns(m.header.stamp) // PNS for m in got[T.JOINT_STATES]})
    assert [k for k in stamps if k > k0][:3] == [k0 + 1, k0 + 2, k0 + 3]
    # the controller deactivated: the plant holds its last command for command_timeout, then zero
    assert pi.trigger_deactivate() == R.SUCCESS
    k1 = plant.k
    assert h.spin_until(lambda: plant.k >= k1 + 200, 30)
    h.spin_for(0.05)
    late = [v for k, v in _efforts(got, k1 + 100).items()]
    assert late and all(v == 0.0 for v in late), set(late)
    assert plant.watchdog_active and plant.n["watchdog_trips"] >= 1

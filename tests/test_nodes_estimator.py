"""The estimator in the controller nodes (in process): fed the measured joint_states of an offline
run (the measured joints only, the applied torques in effort), pi_node and mpc_node answer with that
run's commands and publish its estimate on estimated_joint_states, sample for sample, bit for bit;
the plant node publishes the measurement and the truth; ideal sensors publish neither."""
import math
import time

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState

from backlash_common import topics as T
from backlash_common.scenario import load_scenario
from backlash_mpc.mpc_node import MPCNode
from backlash_pi.pi_node import PINode
from backlash_plant.plant_node import PlantNode
from backlash_tools.sim import simulate

from support import SCENARIOS, Collector, Harness, measured_sample, params

pytestmark = pytest.mark.ros

PNS = 250_000
NODES = {"pi": PINode, "mpc": MPCNode}


def _scenario(tmp_path, name, duration=0.1):
    data = yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text())
    data["duration"] = duration
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _changes(v):
    return [0] + [k for k in range(1, len(v)) if v[k] != v[k - 1]]


def _send_profile(h, node, ref, load, res):
    """The offline run's profile, on change, until the node has it all."""
    for k in _changes(res.w_ref):
        ref.publish(T.speed_reference(k * PNS, res.w_ref[k]))
    for k in _changes(res.T_l):
        load.publish(T.load_torque(k * PNS, res.T_l[k]))
    assert h.spin_until(lambda: node.ref.count == len(_changes(res.w_ref))
                        and node.load.count == len(_changes(res.T_l)), 5)


def _measured(res, k):
    """The measured joint_states of the offline run's sample k (effort: the torques that acted)."""
    return T.measured_joint_states(k * PNS, *measured_sample(res, k))


@pytest.mark.parametrize("kind", ["pi", "mpc"])
@pytest.mark.parametrize("name", ["paper_fig3_encoders", "paper_fig3_motor_encoder"])
def test_controller_node_publishes_the_offline_estimate(name, kind, tmp_path):
    path = _scenario(tmp_path, name)
    res = simulate(load_scenario(path), kind)
    n = len(res.T_m)
    with Harness() as h:
        c = h.client("est_client")
        rec = Collector(c, [T.MOTOR_TORQUE_COMMAND, T.ESTIMATED_JOINT_STATES])
        js = c.create_publisher(JointState, T.JOINT_STATES, T.qos(T.JOINT_STATES))
        ref = c.create_publisher(JointState, T.SPEED_REFERENCE, T.qos(T.SPEED_REFERENCE))
        load = c.create_publisher(JointState, T.LOAD_TORQUE, T.qos(T.LOAD_TORQUE))
        node = h.add(NODES[kind](context=h.ctx, parameter_overrides=params(scenario=str(path))))
        assert node.sensed and node.delay == 1
        assert h.spin_until(lambda: js.get_subscription_count() >= 1 and ref.get_subscription_count() >= 1
                            and load.get_subscription_count() >= 1 and rec.matched(), 10)
        _send_profile(h, node, ref, load, res)
        cmds = rec.msgs[T.MOTOR_TORQUE_COMMAND]
        for k in range(n):
            js.publish(_measured(res, k))
            assert h.spin_until(lambda: len(cmds) == k + 1, 5), k
        est = rec.msgs[T.ESTIMATED_JOINT_STATES]
        assert h.spin_until(lambda: len(est) == n, 5)
        stats = node.stats()
    assert [s for s, _ in cmds] == [s for s, _ in est] == [k * PNS for k in range(n)]
    np.testing.assert_array_equal([m.effort[0] for _, m in cmds], res.T_cmd)
    E = np.array([list(m.position) + list(m.velocity) for _, m in est])
    np.testing.assert_array_equal(E, res.estimated_joints)
    assert all(list(m.name) == T.JOINT_NAMES and not len(m.effort) for _, m in est)
    assert stats["estimator"] == "switched_kf" and stats["rejected_states"] == 0
    assert stats["estimator_predictions"] == 0 and stats["estimator_restarts"] == 0


@pytest.mark.parametrize("name", ["paper_fig3_encoders", "paper_fig3_motor_encoder", "paper_fig3"])
def test_plant_node_publishes_the_measurement_and_the_truth(name, tmp_path):
    """Sample 0 and, after one command, sample 1 (resends of sample 0 measured once; no delay here)."""
    path = _scenario(tmp_path, name, 0.01)
    sc = load_scenario(path)
    with Harness() as h:
        c = h.client("plant_client")
        topics = [T.JOINT_STATES, T.GROUND_TRUTH_JOINT_STATES]
        rec = Collector(c, topics)
        cmd = c.create_publisher(JointState, T.MOTOR_TORQUE_COMMAND, T.qos(T.MOTOR_TORQUE_COMMAND))
        plant = h.add(PlantNode(context=h.ctx, parameter_overrides=params(scenario=str(path), resend_period=0.02,
                                                                        wait_for_subscribers=1, control_delay=0)))
        assert h.spin_until(lambda: rec.msgs[T.JOINT_STATES], 10)
        h.spin_for(0.1)                          # a few resends of sample 0
        cmd.publish(T.motor_torque_command(0, 2.0))
        assert h.spin_until(lambda: any(s == PNS for s, _ in rec.msgs[T.JOINT_STATES]), 5)
        h.spin_for(0.05)
        truth = rec.by_stamp(T.GROUND_TRUTH_JOINT_STATES)
        meas = rec.msgs[T.JOINT_STATES]
        x1 = plant.plant.state
    if sc.sensors.ideal:
        assert not truth and plant.enc is None
        return
    assert len({s for s, _ in meas if s == 0}) == 1 and sum(1 for s, _ in meas if s == 0) >= 2
    zero = [m for s, m in meas if s == 0]
    assert all(list(m.position) == list(zero[0].position) for m in zero)        # measured once
    q = sc.sensors.motor_encoder.resolution
    m1 = [m for s, m in meas if s == PNS][-1]
    g1 = truth[PNS]
    if sc.sensors.measures_load:
        assert list(m1.name) == T.JOINT_NAMES and list(m1.effort) == [2.0, 0.0]
    else:
        assert list(m1.name) == ["motor"] and list(m1.effort) == [2.0]
    assert m1.position[0] == math.floor(g1.position[0] / q + 0.5) * q
    assert m1.velocity[0] == (m1.position[0] - zero[0].position[0]) / sc.period
    assert list(g1.name) == T.JOINT_NAMES and list(g1.effort) == [2.0, 0.0]
    np.testing.assert_array_equal(list(g1.velocity) + list(g1.position), x1[:4])


def test_ideal_sensors_publish_no_estimate(tmp_path):
    path = _scenario(tmp_path, "paper_fig3", 0.01)
    with Harness() as h:
        node = h.add(PINode(context=h.ctx, parameter_overrides=params(scenario=str(path))))
        assert not node.sensed and node.pub_est is None
        assert T.ESTIMATED_JOINT_STATES not in [t for t, _ in node.get_topic_names_and_types()
                                                if node.count_publishers(t)]


@pytest.mark.parametrize("kind,trigger,plan,max_torque", [
    ("pi", "sample", 0, None), ("mpc", "sample", 0, None), ("mpc", "timer", 0, None),
    ("mpc", "sample", 8, None), ("mpc", "sample", 8, 5.0)])
def test_a_wall_clock_sample_skipped_as_too_late_still_corrects_the_estimate(kind, trigger, plan, max_torque,
                                                                            tmp_path, monkeypatch):
    """Wall clock: the samples that queued up behind a late one are skipped (``_serve_queue``, the
    node's clock a fake one; ``trigger`` timer: replaced by newer ones before a tick), but their
    measurements still reach the estimator (``SampleFrontEnd.observe``): at the next sample
    computed the estimate is the offline run's, bit for bit (predicted over blind, as before, it
    was not). With ``command_plan`` the front end keeps each plan the node sends, and drops it
    when the node sends the command alone (a plan entry beyond the node's ``max_torque``)."""
    from types import SimpleNamespace
    from rclpy.serialization import serialize_message
    from backlash_common import controller_node as CN
    path = _scenario(tmp_path, "paper_fig3_encoders", 0.03)
    res = simulate(load_scenario(path), kind)
    with Harness() as h:
        c = h.client("est_client")
        ref = c.create_publisher(JointState, T.SPEED_REFERENCE, T.qos(T.SPEED_REFERENCE))
        load = c.create_publisher(JointState, T.LOAD_TORQUE, T.qos(T.LOAD_TORQUE))
        node = h.add(NODES[kind](context=h.ctx, parameter_overrides=params(
            scenario=str(path), clock="wall", diagnostics_period=10.0, trigger=trigger,
            **({"command_plan": plan} if plan else {}), **({"max_torque": max_torque} if max_torque else {}))))
        cmds = Collector(c, [T.MOTOR_TORQUE_COMMAND]).msgs[T.MOTOR_TORQUE_COMMAND]
        assert node.sensed and node.delay == 1 and not node.sim
        assert h.spin_until(lambda: ref.get_subscription_count() >= 1 and load.get_subscription_count() >= 1, 10)
        _send_profile(h, node, ref, load, res)
        now = [10**12]

        def serve(*ks):
            msgs = [(serialize_message(_measured(res, k)), None) for k in ks]
            now[0] = 10**12 + ks[-1] * PNS           # the newest on time, the queued ones late
            if trigger == "sample":
                node._serve_queue(lambda: msgs.pop(0) if msgs else None)
            else:
                for raw, _ in msgs:
                    node._on_joint_states(raw)
                node._wall_tick()                    # (the node's timer, not spun here)
            assert node.last_stamp == ks[-1] * PNS, node.n
            assert node.ctrl.joints == tuple(res.estimated_joints[ks[-1]]), ks[-1]
            if plan:
                assert h.spin_until(lambda: cmds and cmds[-1][0] == ks[-1] * PNS, 5)
                sent = tuple(cmds[-1][1].effort[1:])
                assert node.ctrl._plan == sent and len(sent) in (0, plan), (ks[-1], sent)
                planned.append(bool(sent))
        planned = []
        with monkeypatch.context() as m:
            m.setattr(CN, "time", SimpleNamespace(monotonic_ns=lambda: now[0], perf_counter=time.perf_counter,
                                                 process_time=time.process_time))
            for k in range(50):
                serve(k)
            serve(*range(50, 62))                    # 50..60 skipped, 61 computed
            for k in range(62, 80):
                serve(k)
        stats = node.stats()
    if plan:               # the test has teeth: both kinds of command were sent
        assert any(planned) and (max_torque is None or not all(planned)), planned
    if trigger == "sample":
        assert stats["skipped_samples"] == 11 and stats["backlog_max"] == 12
    assert stats["estimator_observations"] == 11 and stats["estimator_predictions"] == 0

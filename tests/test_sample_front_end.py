"""``backlash_plant.estimation.SampleFrontEnd``, the estimator front end as the controller nodes
run it (no ROS): fed the measured joint_states of an offline run sample by sample it gives that
run's commands and estimates bit for bit; without a load joint the load torque comes from the
profile; samples that never came are predicted over with the torques that acted, those that came
but were not computed (observe) still correct the estimate; a long gap restarts the estimator;
the controller's attributes show through."""
from dataclasses import replace
import math

import numpy as np
import pytest

from backlash_common.scenario import load_scenario
from backlash_plant.estimation import MAX_BRIDGE, EstimatedController, SampleFrontEnd, make_estimator
from backlash_tools.sim import make_controller, simulate

from support import measured_sample

PNS = 250_000


def _short(name, duration=0.1):
    return replace(load_scenario(name), duration=duration)


def _meas(res, k, drop_load=False):
    """Sample k as the node hands it over: the measured joints and joint_states' effort (the
    torques that acted over [t_{k-1}, t_k]; the load's NaN without a load joint)."""
    y = measured_sample(res, k)
    return y[:5] + (math.nan,) if drop_load else y


def _feed(front, res, ks, load_at, drop_load=False):
    """The nodes' call for each sample k in ks."""
    sc = res.scenario
    out = {}
    for k in ks:
        meas = _meas(res, k, drop_load)
        u = front.sample(k * PNS, k * sc.period, sc.period, meas, res.w_ref[k], res.T_l[k], load_at)
        out[k] = (u, front.joints)
    return out


def _pi_fronts(name):
    """The offline PI run of ``name`` (30 ms), the profile's load_at, and two front ends from its
    start: ``SampleFrontEnd`` and the reference ``EstimatedController`` a test drives by hand."""
    sc = _short(name, 0.03)
    res = simulate(sc, "pi")
    T_l = res.T_l

    def load_at(s):
        return float(T_l[max(s // PNS, 0)])
    front = SampleFrontEnd(make_controller(sc, "pi"), sc, PNS, res.control_delay)
    front.reset(res.u_init)
    ref = EstimatedController(make_controller(sc, "pi"), make_estimator(sc))
    ref.reset(res.u_init)
    return sc, res, res.control_delay, T_l, load_at, front, ref


@pytest.mark.parametrize("kind", ["pi", "mpc"])
@pytest.mark.parametrize("name", ["paper_fig3_encoders", "paper_fig3_motor_encoder"])
def test_fed_the_measurement_it_gives_the_offline_run(name, kind):
    sc = _short(name)
    res = simulate(sc, kind)
    front = SampleFrontEnd(make_controller(sc, kind), sc, PNS, res.control_delay)
    front.reset(res.u_init)
    T_l = res.T_l

    def load_at(s):                      # the profile in force at stamp s (as the node's Schedule)
        return float(T_l[max(s // PNS, 0)])
    motor_only = not sc.sensors.measures_load
    out = _feed(front, res, range(len(res.T_m)), load_at, drop_load=motor_only)
    np.testing.assert_array_equal([out[k][0] for k in sorted(out)], res.T_cmd)
    np.testing.assert_array_equal([out[k][1] for k in sorted(out)], res.estimated_joints)
    assert front.n == {"estimator_predictions": 0, "estimator_restarts": 0, "estimator_observations": 0}
    assert front.info is front.controller.info and front.fallback_count == front.controller.fallback_count
    if kind == "mpc":
        assert front.solver_name == front.controller.solver_name   # the controller's attributes


def test_skipped_samples_are_predicted_over_with_the_torques_that_acted():
    sc, res, N, T_l, load_at, front, ref = _pi_fronts("paper_fig3_motor_encoder")
    ks = list(range(40)) + list(range(45, 60))          # samples 40..44 never arrive
    got = _feed(front, res, ks, load_at)
    cmds = {}
    for k in ks:
        if k == 45:
            for j in range(40, 45):                     # what acted over [t_{j-1}, t_j]
                due = j - 1 - N
                T_m = cmds[max(i for i in cmds if i <= due)]
                ref.missed(T_m, float(T_l[j - 1]))
        u = ref.step(k * sc.period, sc.period, *_meas(res, k), res.w_ref[k], T_l[k])
        cmds[k] = u
        assert got[k] == (u, ref.joints), k
    assert front.n["estimator_predictions"] == 5


@pytest.mark.parametrize("dropped", [False, True])
def test_with_a_plan_a_gap_is_predicted_over_with_the_plans_entries(dropped):
    """The MPC's command_plan behind the front end, called as the node calls it (sample, plan;
    after a gap resume, then sample): the plant applied the last plan's entries over the samples
    never computed, so the estimator predicts with them; a command sent without its plan
    (``drop_plan``: the node refused it) leaves the held torque."""
    sc = _short("paper_fig3_motor_encoder", 0.06)
    res = simulate(sc, "mpc")
    N, M, G = res.control_delay, 8, 215                 # samples G..G+4 never arrive (the torque moving)
    assert N == 1
    T_l = res.T_l

    def load_at(s):
        return float(T_l[max(s // PNS, 0)])
    front = SampleFrontEnd(make_controller(sc, "mpc", plan_horizon=M), sc, PNS, N)
    front.reset(res.u_init)
    ref = EstimatedController(make_controller(sc, "mpc", plan_horizon=M), make_estimator(sc))
    ref.reset(res.u_init)
    cmds, used, last_plan = {}, [], ()
    for k in list(range(G)) + list(range(G + 5, G + 20)):
        if k == G + 5:
            front.resume(5)
            for j in range(G, G + 5):                   # what acted over [t_{j-1}, t_j]
                due = j - 1 - N
                held = cmds[max(i for i in cmds if i <= due)]
                T_m = last_plan[min(due - (G - 1), M) - 1] if due > G - 1 and not dropped else held
                used.append((T_m, held))
                ref.missed(T_m, float(T_l[j - 1]))
            ref.controller.resume(5)
        meas = _meas(res, k, drop_load=True)
        u = front.sample(k * PNS, k * sc.period, sc.period, meas, res.w_ref[k], res.T_l[k], load_at)
        assert u == ref.step(k * sc.period, sc.period, *meas[:5], load_at(k * PNS - PNS), res.w_ref[k], T_l[k]), k
        assert front.joints == ref.joints, k
        cmds[k] = u
        last_plan = front.plan()
        assert last_plan == ref.controller.plan() and len(last_plan) == M, k
        if dropped and k == G - 1:
            front.drop_plan()
    assert front.n["estimator_predictions"] == 5
    # the test has teeth: over the gap the plan's entries are not the held torque
    assert dropped or any(T_m != held for T_m, held in used), used


@pytest.mark.parametrize("kind", ["pi", "mpc"])
@pytest.mark.parametrize("name", ["paper_fig3_encoders", "paper_fig3_motor_encoder"])
def test_an_observed_sample_corrects_the_estimate_as_the_offline_run(name, kind):
    """Samples 40..44 reach the node but are not computed (``observe``; 44 then computed after
    all, without a second update): the estimator takes each with the torques joint_states says
    acted, so its estimate is the offline run's at every sample, observed or computed, bit for
    bit; the controller gets that estimate (a twin fed it gives the same commands)."""
    sc = _short(name, 0.03)
    res = simulate(sc, kind)
    T_l = res.T_l

    def load_at(s):
        return float(T_l[max(s // PNS, 0)])
    front = SampleFrontEnd(make_controller(sc, kind), sc, PNS, res.control_delay)
    front.reset(res.u_init)
    twin = make_controller(sc, kind)
    twin.reset(res.u_init)
    drop_load = not sc.sensors.measures_load
    for k in range(60):
        meas = _meas(res, k, drop_load)
        if 40 <= k < 45:
            front.observe(k * PNS, meas, load_at)
            front.observe(k * PNS, meas, load_at)      # (a resent sample: taken once)
        if not 40 <= k < 44:
            u = front.sample(k * PNS, k * sc.period, sc.period, meas, res.w_ref[k], T_l[k], load_at)
            assert u == twin.update(k * sc.period, sc.period, *front.front.estimate, res.w_ref[k], T_l[k]), k
        assert front.joints == tuple(res.estimated_joints[k]), k
    assert front.n == {"estimator_predictions": 0, "estimator_restarts": 0, "estimator_observations": 5}


def test_samples_that_never_came_before_an_observed_one_are_predicted_over():
    """40, 41 never come, 42..44 are observed, 45 is computed: the bridge predicts over 40 and 41
    with the commands that acted (as in the test above: the node's own), then the observed samples
    correct the estimate with their torques."""
    sc, res, N, T_l, load_at, front, ref = _pi_fronts("paper_fig3_encoders")
    cmds = {}
    for k in list(range(40)) + list(range(42, 50)):
        meas = _meas(res, k)
        if k == 42:
            for j in (40, 41):
                ref.missed(cmds[max(i for i in cmds if i <= j - 1 - N)], float(T_l[j - 1]))
        if 42 <= k < 45:
            front.observe(k * PNS, meas, load_at)
            ref.estimator.update(*meas)
        else:
            u = front.sample(k * PNS, k * sc.period, sc.period, meas, res.w_ref[k], T_l[k], load_at)
            assert u == ref.step(k * sc.period, sc.period, *meas, res.w_ref[k], T_l[k]), k
            cmds[k] = u
        assert front.joints == ref.joints, k
    assert front.n == {"estimator_predictions": 2, "estimator_restarts": 0, "estimator_observations": 3}
    assert front.joints != tuple(res.estimated_joints[49])   # (the bridge is not the offline run's)


def test_a_long_gap_restarts_the_estimator():
    sc = _short("paper_fig3_encoders", 0.25)
    res = simulate(sc, "pi")
    T_l = res.T_l

    def load_at(s):
        return float(T_l[max(s // PNS, 0)])
    front = SampleFrontEnd(make_controller(sc, "pi"), sc, PNS, 1)
    front.reset(res.u_init)
    gap = MAX_BRIDGE + 2
    _feed(front, res, [0, 1, 2 + gap], load_at)
    assert front.n == {"estimator_predictions": 0, "estimator_restarts": 1, "estimator_observations": 0}
    kf = front.front.estimator.kf
    assert kf.steps == 1                                 # started over from that measurement


def test_ideal_sensors_have_no_front_end():
    sc = load_scenario("paper_fig3")
    with pytest.raises(ValueError, match="ideal"):
        SampleFrontEnd(make_controller(sc, "pi"), sc, PNS, 0)

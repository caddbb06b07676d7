"""Computational delay N: u computed from sample k acts over [t_{k+N}, t_{k+N+1}); the MPC
compensates it by predicting the state N samples ahead with its design model."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from backlash_common import ConfigError, PlantParams, load_scenario
from backlash_mpc import SwitchedMPC
from backlash_mpc.delay import DelayPredictor
from backlash_plant import SAMPLE_PERIOD, BacklashPlant
from backlash_plant.model import design_model_zoh
from backlash_tools.metrics import compute_metrics
from backlash_tools.sim import make_controller, simulate

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["paper_fig3", "paper_fig3_steady"]


def test_predictor_equals_the_reduced_model_stepped_with_numpy():
    p = PlantParams()
    pred = DelayPredictor(p, SAMPLE_PERIOD, 3)
    pred.reset(0.0)
    for u in (1.5, -2.0, 4.0):
        pred.commit(u)
    assert pred.committed() == [1.5, -2.0, 4.0]
    K = pred.substeps
    modes = ("backlash", "positive_contact", "negative_contact")
    whole = {m: design_model_zoh(p, m, SAMPLE_PERIOD) for m in modes}
    part = {m: design_model_zoh(p, m, SAMPLE_PERIOD / K) for m in modes}

    def mode(z):
        return "positive_contact" if z[2] >= p.alpha else "negative_contact" if z[2] <= -p.alpha else "backlash"

    def step(models, m, z, u, T_l):
        Ad, Bd, fd, gd = models[m]
        return Ad @ z + Bd[:, 0] * u + fd[:, 0] * T_l + gd

    crossed = 0
    for z0, T_l in (([3.0, 2.5, 0.0], -1.0), ([10.0, 9.0, 1.2 * p.alpha], 0.5), ([-5.0, -4.0, -2 * p.alpha], 2.0),
                    ([30.0, 10.0, 0.0], 0.0)):
        z = np.array(z0)
        for u in (1.5, -2.0, 4.0):
            y = step(whole, mode(z), z, u, T_l)
            if mode(y) != mode(z):          # a flank crossed: the sample again in K parts
                crossed += 1
                y = z
                for _ in range(K):
                    y = step(part, mode(y), y, u, T_l)
            z = y
        assert np.allclose(pred.predict(*z0, T_l), z, rtol=1e-13, atol=1e-15)
    assert crossed >= 2                     # the refinement is exercised


def test_a_landing_within_the_delay_converges_to_the_exact_plant_as_the_sample_is_split():
    """Stepped whole, a sample in which the teeth land runs free all the way into the flank; split
    in K parts, the switch is located to tau/K, and the prediction approaches the exact plant's
    (event-located) state: in free flight from zero shaft twist and in contact the reduced model
    is the plant, the switch instant is its only error."""
    p = PlantParams()
    a = p.alpha
    for w_m, w_l, dth, us in ((15.0, 5.0, 0.3 * a, [0.5] * 4), (-4.0, 0.0, -0.6 * a, [-1.0] * 5)):
        plant = BacklashPlant(p, np.array([w_m, w_l, dth, 0.0, dth]))
        for u in us:
            plant.step(u, 0.0, SAMPLE_PERIOD)
        assert [e.kind for e in plant.events] == ["impact"] and plant.mode != "backlash"
        x = plant.state
        exact = np.array([x[0], x[1], x[2] - x[3]])
        err = {}
        for K in (1, 16, 64):
            pred = DelayPredictor(p, SAMPLE_PERIOD, len(us), substeps=K)
            pred.reset(us[0])
            for u in us:
                pred.commit(u)
            err[K] = np.abs(np.array(pred.predict(w_m, w_l, dth, 0.0)) - exact)
        assert np.all(err[64] < err[16]) and np.all(err[16] < err[1])
        assert err[1][2] > 0.05 * a and err[64][2] < 1e-3 * a


def test_predictor_matches_the_exact_plant_in_free_flight():
    """In the gap the shaft carries no torque: the reduced model is the plant (no model error)."""
    p = PlantParams()
    plant = BacklashPlant(p, np.zeros(5))
    pred = DelayPredictor(p, SAMPLE_PERIOD, 2)
    pred.reset(0.2)
    pred.commit(-0.1)                     # committed: 0.2 then -0.1
    for u in pred.committed():
        plant.step(u, 0.0, SAMPLE_PERIOD)
    assert plant.mode == "backlash" and not plant.events
    x = plant.state
    w_m, w_l, dth = pred.predict(0.0, 0.0, 0.0, 0.0)
    assert abs(w_m - x[0]) < 1e-12 and abs(w_l - x[1]) < 1e-12 and abs(dth - (x[2] - x[3])) < 1e-15


def test_delay_semantics_in_the_simulator():
    sc = load_scenario(ROOT / "scenarios" / "paper_fig3.yaml")
    for N in (1, 3):
        r = simulate(sc, "pi", control_delay=N)
        assert r.control_delay == N
        assert np.all(r.T_m[:N] == r.u_init)                 # the initial torque acts until t_N
        assert np.array_equal(r.T_m[N:], r.T_cmd[:-N])       # u_k acts over [t_{k+N}, t_{k+N+1})
    r0 = simulate(sc, "pi")
    assert r0.control_delay == 0 and r0.T_cmd is r0.T_m


def test_delay_from_the_scenario_and_refused_values(tmp_path):
    text = (ROOT / "scenarios" / "paper_fig3.yaml").read_text()
    f = tmp_path / "d.yaml"
    f.write_text(text + "control_delay: 2\n")
    sc = load_scenario(f)
    assert sc.control_delay == 2
    r = simulate(sc, "mpc")
    assert r.control_delay == 2
    assert make_controller(sc, "mpc").control_delay == 2
    for bad in ("-1", "1.5", "true", "1000"):
        f.write_text(text + f"control_delay: {bad}\n")
        with pytest.raises(ConfigError, match="scenario.control_delay"):
            load_scenario(f)
    with pytest.raises(ValueError, match="control_delay"):
        SwitchedMPC(control_delay=-1)


@pytest.fixture(scope="module", params=SCENARIOS)
def delayed(request):
    sc = load_scenario(ROOT / "scenarios" / f"{request.param}.yaml")
    out = {}
    for N in (1, 2):
        for key, comp in (("mpc", True), ("mpc_naive", False)):
            ctrl = make_controller(sc, "mpc", control_delay=N, compensate_delay=comp)
            out[key, N] = compute_metrics(simulate(sc, "mpc", ctrl=ctrl, control_delay=N).trace())
        out["pi", N] = compute_metrics(simulate(sc, "pi", control_delay=N).trace())
    out["mpc", 0] = compute_metrics(simulate(sc, "mpc").trace())
    return out


@pytest.mark.parametrize("N", [1, 2])
def test_compensated_mpc_keeps_the_paper_claims_under_delay(delayed, N):
    m, m0 = delayed["mpc", N], delayed["mpc", 0]
    assert m["impacts"] >= 2 and m["rebounds"] == 0 and m["max_impact_speed"] < 1.0
    assert abs(m["final_speed_error"]) < 0.5
    assert m["iae"] < 1.05 * m0["iae"]                        # tracking as without delay
    assert delayed["pi", N]["rebounds"] > 0                   # the PI still rebounds


def test_without_compensation_the_mpc_rebounds(delayed):
    """The compensation is what keeps the claims: the same MPC on the measured state rebounds."""
    assert delayed["mpc_naive", 2]["rebounds"] > 0
    assert delayed["mpc_naive", 2]["max_impact_speed"] > 1.0


def test_a_delayed_sim_bag_analyses_as_the_sim_and_carries_the_computed_commands(tmp_path):
    from backlash_common import topics as T
    from backlash_tools.bag import BagReader
    from backlash_tools.recording import read_trace, write_sim_bag
    sc = load_scenario(ROOT / "scenarios" / "paper_fig3.yaml")
    r = simulate(sc, "mpc", control_delay=2)
    write_sim_bag(r, tmp_path / "bag")
    m_sim, m_bag = compute_metrics(r.trace()), compute_metrics(read_trace(tmp_path / "bag"))
    for key in ("impacts", "rebounds", "max_impact_speed", "iae", "max_abs_torque", "final_speed_error",
                "fallback_steps"):
        assert m_bag[key] == m_sim[key], key
    cmds = [T.parse_motor_torque_command(m)[1] for _, _, m in BagReader(tmp_path / "bag").messages(
        topics=[T.MOTOR_TORQUE_COMMAND])]
    assert np.array_equal(cmds, r.T_cmd)                    # stamped with the sample they were computed for


@pytest.mark.parametrize("config,solver", [(None, "daqp"), (None, "explicit_c"), ("gap-adaptive", "explicit")])
def test_a_skipping_controller_predicts_over_the_torques_the_plant_holds(config, solver):
    """Samples a real-time node skipped (``skip(n)``, Skippable): at every update the MPC's
    committed torques are those the plant's CommandSchedule then applies over [t_k, t_{k+N}),
    the held command over the skipped samples' intervals included; a controller not told
    predicts over the wrong ones."""
    from backlash_common.controller import Skippable
    from backlash_plant.command_schedule import CommandSchedule
    sc = load_scenario(ROOT / "scenarios" / "paper_fig3.yaml")
    res = simulate(sc, "mpc")
    N, pns, K = 3, sc.period_ns, 400
    skipped = set(range(40, 45)) | {100} | set(range(200, 202)) | set(range(303, 310))
    runs = {}
    for told in (True, False):
        ctrl = make_controller(sc, "mpc", config, solver=solver, control_delay=N)
        assert isinstance(ctrl, Skippable)
        ctrl.reset(res.u_init)
        sched = CommandSchedule(N, pns, 10**12, res.u_init)
        committed, last = {}, 0
        for k in range(K):
            if k in skipped:
                continue
            if told and k - last > 1:
                ctrl.skip(k - last - 1)
            committed[k] = ctrl._memory()[2]
            if ctrl._gap is not None:        # and the torque the gap estimator takes as acted last
                committed[k] = committed[k] + [ctrl._gap.applied]
            x = res.x[k]
            u = ctrl.update(k * sc.period, sc.period, x[0], x[1], x[2] - x[3], res.w_ref[k], res.T_l[k])
            assert sched.offer(k * pns, u, k * pns) == "accepted"
            last = k
        applied = [sched.torque(j)[0] for j in range(K + N)]
        gap = ctrl._gap is not None
        runs[told] = [k for k in committed if k and committed[k] != applied[k:k + N] + ([applied[k - 1]] if gap else [])]
    assert runs[True] == []
    # not told: wrong wherever the held command differs from those computed before the gap (at
    # 45 the torque was at its limit, the same either way)
    assert runs[False] and set(runs[False]) <= {k + i for k in (45, 101, 202, 310) for i in range(N)}

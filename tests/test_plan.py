"""The MPC's closed-loop plan (SwitchedMPC.plan / resume, the Planning protocol): after sample k,
u_{k+1..k+M} of its own law on its design model stepped from x_k, w_ref and T_l held; the plan
leaves the controller as it was, and resume takes up the memory of the planned samples."""
import numpy as np
import pytest

from backlash_common import PlantParams, load_scenario
from backlash_common.controller import Planning, Skippable
from backlash_mpc import SwitchedMPC
from backlash_plant import SAMPLE_PERIOD
from backlash_plant.model import design_model_zoh
from backlash_tools.sim import make_controller, simulate

M = 6


def _samples(res, k):
    x = res.x[k]
    return x[0], x[1], x[2] - x[3]


@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("solver", ["daqp", "explicit_c"])
def test_a_plan_after_every_sample_changes_no_command(solver, delay):
    sc = load_scenario("paper_fig3")
    ref = simulate(sc, "mpc", solver=solver, control_delay=delay)
    ctrl = make_controller(sc, "mpc", solver=solver, control_delay=delay, plan_horizon=M)
    assert isinstance(ctrl, Planning) and isinstance(ctrl, Skippable)
    ctrl.reset(sc.initial_state()[1])
    w_ref, T_l, P = sc.reference_samples(), sc.load_torque_samples(), sc.period
    us = []
    for k in range(sc.n_steps):
        us.append(ctrl.update(k * P, P, *_samples(ref, k), w_ref[k], T_l[k]))
        info = vars(ctrl.info).copy()
        plan = ctrl.plan()
        assert vars(ctrl.info) == info and ctrl.info.mode_code == ref.ctrl_mode[k]
        assert len(plan) == M and all(np.isfinite(plan))
    assert np.array_equal(np.array(us), ref.T_cmd)          # bit for bit: the plan restored everything
    assert ctrl.steps == sc.n_steps and ctrl.fallback_count == int(ref.fallback.sum())


def _design_step(p, z, u, T_l):
    """One sample of the reduced model (numpy, the mode by dtheta; no flank crossed here)."""
    m = "positive_contact" if z[2] >= p.alpha else "negative_contact" if z[2] <= -p.alpha else "backlash"
    Ad, Bd, fd, gd = design_model_zoh(p, m, SAMPLE_PERIOD)
    return Ad @ z + Bd[:, 0] * u + fd[:, 0] * T_l + gd


def _crosses(p, zs):
    side = [1 if z[2] >= p.alpha else -1 if z[2] <= -p.alpha else 0 for z in zs]
    return len(set(side)) > 1


@pytest.mark.parametrize("delay,solver", [(0, "daqp"), (2, "daqp"), (2, "explicit_c")])
def test_the_plan_is_the_law_on_the_design_model_from_the_sample(delay, solver):
    """An independent second controller, without a plan, fed the design model's states from x_k
    (numpy) under the torques the plant applies (u_{k-N}, ..., then its own): its commands are the
    plan, at samples in contact and in the gap (k picked where no flank is crossed). explicit_c
    with a delay plans in the generated C (backlash_mpc_plan)."""
    sc = load_scenario("paper_fig3")
    p = sc.plant
    ref = simulate(sc, "mpc", solver=solver, control_delay=delay)
    w_ref, T_l, P = sc.reference_samples(), sc.load_torque_samples(), sc.period
    checked = set()
    for k in (150, 250, 700, 1200):
        a = make_controller(sc, "mpc", solver=solver, control_delay=delay, plan_horizon=M)
        b = make_controller(sc, "mpc", solver=solver, control_delay=delay)
        for c in (a, b):
            c.reset(sc.initial_state()[1])
        for j in range(k + 1):
            ua = a.update(j * P, P, *_samples(ref, j), w_ref[j], T_l[j])
            ub = b.update(j * P, P, *_samples(ref, j), w_ref[j], T_l[j])
        assert ua == ub == ref.T_cmd[k]
        plan = a.plan()
        applied = list(ref.T_cmd[k - delay:k + 1]) if delay else [ua]     # over [t_k, t_k+1), ...
        z, zs, mine = np.array(_samples(ref, k)), [], []
        for j in range(1, M + 1):
            z = _design_step(p, z, applied[j - 1], T_l[k])
            zs.append(z)
            u = b.update((k + j) * P, P, *z, w_ref[k], T_l[k])
            applied.append(u)
            mine.append(u)
        if _crosses(p, [np.array(_samples(ref, k))] + zs):
            continue
        checked.add(b.info.mode)
        assert np.allclose(plan, mine, rtol=0, atol=1e-9), (k, plan, mine)
        # the plan left a as it was: its next command is the one without a plan
        assert a.update((k + 1) * P, P, *_samples(ref, k + 1), w_ref[k + 1], T_l[k + 1]) == ref.T_cmd[k + 1]
    assert len(checked) >= 2            # in contact and in the gap


@pytest.mark.parametrize("solver", ["daqp", "explicit_c"])
@pytest.mark.parametrize("n", [1, 3, M, M + 3])
def test_resume_takes_up_the_memory_of_the_planned_samples(n, solver):
    """After resume(n), the next command is that of a controller that computed the planned samples
    itself (on the plan's states) and then, beyond the plan, held its last command (skip)."""
    sc = load_scenario("paper_fig3")
    delay, k = 2, 240                                 # just before a landing: the memory matters
    ref = simulate(sc, "mpc", solver=solver, control_delay=delay)
    w_ref, T_l, P = sc.reference_samples(), sc.load_torque_samples(), sc.period
    a = make_controller(sc, "mpc", solver=solver, control_delay=delay, plan_horizon=M)
    b = make_controller(sc, "mpc", solver=solver, control_delay=delay, plan_horizon=M)
    for c in (a, b):
        c.reset(sc.initial_state()[1])
        for j in range(k + 1):
            c.update(j * P, P, *_samples(ref, j), w_ref[j], T_l[j])
    plan = a.plan()
    b.plan()
    # b: the planned samples computed for real, from the states the plan went through
    applied = list(ref.T_cmd[k - delay:k + 1])
    z = np.array(_samples(ref, k))
    b.plan_horizon = 0
    for j in range(1, min(n, M) + 1):
        z = np.array(b._model.step(*z, applied[j - 1], T_l[k]))
        u = b.update((k + j) * P, P, *z, w_ref[k], T_l[k])
        assert u == plan[j - 1]
        applied.append(u)
    if n > M:
        b.skip(n - M)
    a.resume(n)
    s = k + n + 1
    assert a.steps == b.steps
    ua = a.update(s * P, P, *_samples(ref, s), w_ref[s], T_l[s])
    ub = b.update(s * P, P, *_samples(ref, s), w_ref[s], T_l[s])
    assert ua == ub
    # and without a plan, resume is skip
    c = make_controller(sc, "mpc", control_delay=delay, plan_horizon=M)
    d = make_controller(sc, "mpc", control_delay=delay)
    for e in (c, d):
        e.reset(1.0)
        e.update(0.0, P, 1.0, 1.0, 0.0, 2.0, 0.0)
    c.plan()                               # ... nor with a plan of an earlier sample
    for e in (c, d):
        e.update(P, P, 1.0, 1.0, 0.0, 2.0, 0.0)
    c.resume(2)
    d.skip(2)
    assert c.update(4 * P, P, 1.0, 1.0, 0.0, 2.0, 0.0) == d.update(4 * P, P, 1.0, 1.0, 0.0, 2.0, 0.0)


def test_a_plan_is_refused_where_it_cannot_be_made():
    sc = load_scenario("paper_fig3")
    with pytest.raises(ValueError, match="MPC's only"):
        make_controller(sc, "pi", plan_horizon=4)
    with pytest.raises(ValueError, match="compensate_delay"):
        SwitchedMPC(plant_params=PlantParams(), control_delay=2, compensate_delay=False, plan_horizon=4)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="plan_horizon"):
            SwitchedMPC(plant_params=PlantParams(), plan_horizon=bad)
    c = SwitchedMPC(plant_params=PlantParams(), plan_horizon=3)
    assert c.plan() == ()                  # no sample yet
    assert SwitchedMPC(plant_params=PlantParams()).plan() == ()


def test_the_generated_c_plans_what_the_python_loop_plans():
    """explicit_c with a delay plans in C (backlash_mpc_plan, on a copy of its state); the same
    controller planning through the generic loop (the reduced model in Python, one C update per
    planned sample) gives the same plan, bit for bit, at every sample of the paper's run."""
    sc = load_scenario("paper_fig3")
    ref = simulate(sc, "mpc", solver="explicit_c", control_delay=2)
    a = make_controller(sc, "mpc", solver="explicit_c", control_delay=2, plan_horizon=M)
    b = make_controller(sc, "mpc", solver="explicit_c", control_delay=2, plan_horizon=M)
    assert a._c.can_plan
    b._c._plan = None                      # the generic loop
    assert not b._c.can_plan
    w_ref, T_l, P = sc.reference_samples(), sc.load_torque_samples(), sc.period
    for c in (a, b):
        c.reset(sc.initial_state()[1])
    for k in range(sc.n_steps):
        ua = a.update(k * P, P, *_samples(ref, k), w_ref[k], T_l[k])
        ub = b.update(k * P, P, *_samples(ref, k), w_ref[k], T_l[k])
        assert ua == ub == ref.T_cmd[k]
        assert a.plan() == b.plan(), k

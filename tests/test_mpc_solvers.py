"""Online solvers (DAQP, OSQP), the soft fallback, and the SwitchedMPC interface."""
import math

import numpy as np
import pytest

from backlash_mpc import SwitchedMPC
from backlash_mpc.design import CONTROLLERS, design
from backlash_mpc.regions import sample_box, sample_operating
from backlash_mpc.solvers import DaqpSolver, OsqpSolver, SoftFallback, make_solver
from backlash_plant import SAMPLE_PERIOD, PlantParams

P = PlantParams()


@pytest.mark.parametrize("config", ["paper-literal", "paper-tuned"])
def test_daqp_and_osqp_agree(config):
    """Exact active-set (DAQP) vs OSQP within 1e-6 N m on thousands of random states."""
    rng = np.random.default_rng(4)
    total = 0
    for name, d in design(config).items():
        fb = SoftFallback(d.qp)
        a, b = DaqpSolver(d.qp, fb), OsqpSolver(d.qp, fb)
        X = np.vstack([sample_operating(d, 600, rng, P), sample_box(d.qp, 150, rng)])
        feasible = 0
        for x in X:
            ua, fa = a.solve(x)
            ub, fbb = b.solve(x)
            assert fa == fbb, (name, x, b.last_status)
            assert abs(ua - ub) <= 1e-6, (name, x, ua, ub)
            feasible += not fa
        assert feasible >= 300, (name, feasible)
        total += len(X)
    assert total >= 3000


def test_make_solver():
    qp = design("paper-tuned")["PC"].qp
    assert isinstance(make_solver("daqp", qp), DaqpSolver)
    assert isinstance(make_solver("osqp", qp), OsqpSolver)
    with pytest.raises(ValueError, match="solver = 'cvx'"):
        make_solver("cvx", qp)


def test_fallback_when_load_speed_bound_fails():
    """Backlash at w_l = 101 rad/s: |w_l(k+1)| <= 100 cannot hold whatever the motor does."""
    d = design("paper-tuned")["PB"]
    s = DaqpSolver(d.qp)
    x = np.array([99.0, 101.0, 0.0, 0.5, 0.0])
    assert not d.qp.param_feasible(x)
    du, fb = s.solve(x)
    assert fb and math.isfinite(du)
    # the fallback is the hard QP without the rows no input can change: compare with x at 99.9
    x_ok = x.copy()
    x_ok[1] = 99.9
    du_ok, fb_ok = s.solve(x_ok)
    assert not fb_ok and math.isfinite(du_ok)


def test_fallback_with_slack_when_state_bound_unreachable():
    """Contact at w_m = 160 rad/s: w_m(k+1) <= 100 is out of reach: slack, torque limit kept."""
    d = design("paper-tuned")["PC"]
    for solver in (DaqpSolver(d.qp), OsqpSolver(d.qp)):
        x = np.array([160.0, 55.0, P.alpha + 1e-4, 2.0, 100.0, 0.0])
        du, fb = solver.solve(x)
        assert fb
        # minimal violation: brake as hard as the limits allow
        assert 2.0 + du == pytest.approx(-10.0, abs=1e-6)


def test_controller_counts_fallback_and_clips():
    c = SwitchedMPC("paper-tuned")
    c.reset(0.5)
    u = c.update(0.0, SAMPLE_PERIOD, 99.0, 101.0, 0.0, 100.0, 0.0)
    assert c.info.fallback and c.fallback_count == 1 and c.info.mode == "negative_backlash"
    assert math.isfinite(u) and abs(u) <= 10.0
    u = c.update(SAMPLE_PERIOD, SAMPLE_PERIOD, 160.0, 55.0, P.alpha + 1e-4, 100.0, 0.0)
    assert c.info.fallback and c.fallback_count == 2 and c.info.mode_code == 1
    assert u == pytest.approx(-10.0) and abs(u) <= 10.0
    c.reset()
    assert c.fallback_count == 0 and c.u_prev == 0.0


def test_controller_interface_and_mode_codes():
    c = SwitchedMPC()
    assert c.config.name == "paper-tuned" and c.solver_name == "daqp" and c.tau == SAMPLE_PERIOD
    a = P.alpha
    cases = [(2 * a * 0.6, 0.0, "positive_contact", 1), (-a, 0.0, "negative_contact", -1),
             (0.0, 1.0, "negative_backlash", -2), (0.0, 0.0, "positive_backlash", 2)]
    for dth, e_l, mode, code in cases:
        c.reset()
        u = c.update(0.0, SAMPLE_PERIOD, 50.0, 50.0 + e_l, dth, 50.0, 0.0)
        assert (c.info.mode, c.info.mode_code, c.info.fallback) == (mode, code, False)
        assert u == pytest.approx(c.info.du) and abs(u) <= 10.0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("arg", range(5))
def test_non_finite_measurement_raises(bad, arg):
    c = SwitchedMPC()
    args = [10.0, 10.0, 0.0, 10.0, 0.0]
    args[arg] = bad
    with pytest.raises(ValueError, match="non-finite measurement"):
        c.update(0.0, SAMPLE_PERIOD, *args)
    assert c.steps == 0


def test_period_and_reset_checked():
    c = SwitchedMPC()
    with pytest.raises(ValueError, match="designed for tau"):
        c.update(0.0, 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0)
    for bad in (float("nan"), 10.5, -11.0):
        with pytest.raises(ValueError, match="u_prev"):
            c.reset(bad)
    with pytest.raises(ValueError, match="solver"):
        SwitchedMPC(solver="quadprog")
    with pytest.raises(ValueError, match="tau"):
        SwitchedMPC(tau=0.0)


def test_other_tau_designs_and_runs():
    c = SwitchedMPC("paper-tuned", tau=500e-6)
    u = c.update(0.0, 500e-6, 0.0, 0.0, 0.0, 100.0, 0.0)
    assert math.isfinite(u) and c.info.mode == "positive_backlash"


def test_random_measurements_never_nan():
    rng = np.random.default_rng(5)
    for solver in ("daqp", "osqp"):
        c = SwitchedMPC("paper-tuned", solver=solver)
        for _ in range(300):
            w_m, w_l, w_ref = rng.uniform(-400, 400, 3)
            u = c.update(0.0, SAMPLE_PERIOD, w_m, w_l, rng.uniform(-5, 5) * P.alpha, w_ref,
                         rng.uniform(-30, 30))
            assert math.isfinite(u) and abs(u) <= 10.0
        assert c.fallback_count > 0

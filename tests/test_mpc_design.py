"""Augmented models (sec. 4.2-4.3) and the condensed QP (eqs. 12-16) against direct constructions."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from backlash_mpc.design import CONTROLLERS, augmented_model, design
from backlash_mpc.regions import sample_operating
from backlash_mpc.solvers import DaqpSolver
from backlash_plant import SAMPLE_PERIOD, PlantParams

P = PlantParams()
TAU = SAMPLE_PERIOD


def reduced_rhs(name, T_m, T_l):
    """Reduced continuous model written from eqs. 5-8 with dtheta = th_m - th_l (sec. 4.2)."""
    Jm, Jl, bm, bl, c, b, a = P.J_m, P.J_l, P.b_m, P.b_l, P.c, P.b, P.alpha
    family = CONTROLLERS[name][2]
    th_b = {"PC": a, "NC": -a}.get(name)

    def rhs(t, s):
        w_m, w_l, dth = s
        if family == "contact":
            ts = c * (dth - th_b) + b * (w_m - w_l)      # shaft torque
            return [(T_m - bm * w_m - ts) / Jm, (T_l - bl * w_l + ts) / Jl, w_m - w_l]
        return [(T_m - bm * w_m) / Jm, (T_l - bl * w_l) / Jl, w_m - w_l]
    return rhs


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_augmented_model_matches_continuous_simulation(name):
    rng = np.random.default_rng(1)
    m = augmented_model(P, name, TAU, target_factor=1.05)
    contact = CONTROLLERS[name][2] == "contact"
    for _ in range(20):
        w_m, w_l = rng.uniform(-100, 100, 2)
        dth = rng.uniform(-2, 2) * P.alpha
        u_prev, du, T_l, w_ref = rng.uniform(-10, 10), rng.uniform(-20, 20), rng.uniform(-10, 10), rng.uniform(-100, 100)
        sol = solve_ivp(reduced_rhs(name, u_prev + du, T_l), (0, TAU), [w_m, w_l, dth], method="DOP853",
                        rtol=1e-12, atol=[1e-10, 1e-10, 1e-15])
        w_m1, w_l1, dth1 = sol.y[:, -1]
        if contact:
            x = np.array([w_m, w_l - w_ref, dth, u_prev, w_ref, T_l])
            expected = [w_m1, w_l1 - w_ref, dth1, u_prev + du, w_ref, T_l]
        else:
            x = np.array([w_m, w_l, dth, u_prev, T_l])
            expected = [w_m1, w_l1, dth1, u_prev + du, T_l]
        err = np.abs(m.step(x, du) - expected)
        tol = 1e-9 * np.abs(expected) + np.array([1e-7, 1e-7, 1e-13, 1e-12, 1e-12, 1e-12])[:len(x)]
        assert np.all(err <= tol), (err, tol)


def test_references():
    d = design("paper-tuned")
    np.testing.assert_array_equal(d["PC"].model.x_ref, np.zeros(6))
    np.testing.assert_array_equal(d["NC"].model.x_ref, np.zeros(6))
    np.testing.assert_allclose(d["PB"].model.x_ref, [0, 0, 1.05 * P.alpha, 0, 0])
    np.testing.assert_allclose(d["NB"].model.x_ref, [0, 0, -1.05 * P.alpha, 0, 0])
    lit = design("paper-literal")
    np.testing.assert_allclose(lit["PB"].model.x_ref, [0, 0, P.alpha, 0, 0])


def _simulated_cost(d, cc, x0, z):
    """Eq. 12 by forward simulation of the augmented model: Delta u = z then 0 (eq. 14)."""
    Q, Pm, R = cc.weights(P.alpha)
    m = d.model
    x, J = x0.copy(), 0.0
    for i in range(cc.N):
        e = x - m.x_ref
        du = z[i] if i < len(z) else 0.0
        J += e @ Q @ e + R * du * du
        x = m.step(x, du)
    e = x - m.x_ref
    return J + e @ Pm @ e, x


def _direct_constraints(d, cc, x0, z):
    """Bounds (15) on Delta u (i = 0, 1) and (16) on x_{k+1}, as g >= 0."""
    x1 = d.model.step(x0, z[0])
    xm = cc.bounds(P.alpha)
    return np.concatenate([xm - x1, xm + x1, cc.du_max - np.abs(z)])


@pytest.mark.parametrize("config", ["paper-literal", "paper-tuned"])
@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_condensed_cost_equals_simulated_cost(config, name):
    from backlash_mpc import load_config
    cfg = load_config(config)
    d = design(cfg)[name]
    cc = cfg.contact if CONTROLLERS[name][2] == "contact" else cfg.backlash
    rng = np.random.default_rng(2)
    for x0 in sample_operating(d, 10, rng, P):
        J0, _ = _simulated_cost(d, cc, x0, np.zeros(2))
        for _ in range(3):
            z = rng.uniform(-20, 20, 2)
            J, _ = _simulated_cost(d, cc, x0, z)
            assert J - J0 == pytest.approx(d.qp.objective(z, x0), rel=1e-9, abs=1e-9 * abs(J0))
            # the condensed rows say exactly what the direct bounds say (parameter rows included)
            direct_ok = bool(np.all(_direct_constraints(d, cc, x0, z) >= -1e-9))
            cond_ok = bool(np.all(d.qp.G @ z <= d.qp.h(x0) + 1e-9)) and d.qp.param_feasible(x0)
            assert direct_ok == cond_ok


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_condensed_qp_solution_matches_direct_formulation(name):
    """DAQP on the condensed QP vs SLSQP on the simulated cost with the direct constraints.

    The DAQP move must be feasible for the direct constraints and at least as good as
    SLSQP's (SLSQP stalls around 1e-4 N m on these ill-conditioned costs, so its point
    is only required to be near).
    """
    from backlash_mpc import load_config
    cfg = load_config("paper-tuned")
    d = design(cfg)[name]
    cc = cfg.contact if CONTROLLERS[name][2] == "contact" else cfg.backlash
    solver = DaqpSolver(d.qp)
    rng = np.random.default_rng(3)
    checked = 0
    for x0 in sample_operating(d, 60, rng, P):
        du, fb = solver.solve(x0)
        if fb:
            continue
        J0, _ = _simulated_cost(d, cc, x0, np.zeros(2))
        scale = float(np.trace(d.qp.H)) * 100.0   # cost of O(10 N m) moves
        res = minimize(lambda z: (_simulated_cost(d, cc, x0, z)[0] - J0) / scale, np.zeros(2),
                       method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda z: _direct_constraints(d, cc, x0, z)}],
                       options={"ftol": 1e-14, "maxiter": 500})
        assert res.success or res.status == 8, res.message
        z = solver.last_z.copy()
        assert z[0] == pytest.approx(du, abs=1e-12)
        assert np.all(_direct_constraints(d, cc, x0, z) >= -1e-8)
        J_daqp = (_simulated_cost(d, cc, x0, z)[0] - J0) / scale
        assert J_daqp <= res.fun + 1e-12
        assert abs(res.x[0] - du) <= 2e-3, (x0, res.x, du)
        checked += 1
    assert checked >= 30

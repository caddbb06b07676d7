"""BacklashPlant against closed-form solutions (independent of its expm/grid machinery).

* free flight in the gap: first-order speeds, exactly exponential twist relaxation,
  impact time from the closed form of th_b(t);
* contact: eigen-decomposition of the 4x4 contact system (variation of constants);
* grazes: a dip of th_b above the flank inside one 250 us step that the step's end
  points do not show, found as an impact/release pair at the closed-form times;
* event times checked on the exact solution of the original eq. 4 (scipy expm of
  the 5x5 model plus inputs, not the plant's internal coordinates).
"""
import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from backlash_plant import BacklashPlant, PlantParams
from backlash_plant.model import backlash_matrix, contact_matrix, energy, input_matrices
from backlash_plant.oracle import pi_recorded_torques, square_torques

P = PlantParams()
DT = 250e-6
R = P.c / P.b


# ----------------------------------------------------------------- closed forms
def _phi1(x):
    """(1 - e^{-x}) / x without cancellation."""
    return -math.expm1(-x) / x if x > 1e-3 else sum((-x) ** k / math.factorial(k + 1) for k in range(12))


def _phi2(x):
    """(x - 1 + e^{-x}) / x^2 without cancellation."""
    return (x + math.expm1(-x)) / (x * x) if x > 1e-2 else sum((-x) ** k / math.factorial(k + 2) for k in range(14))


def _lin(w0, T, bf, J, t):
    """Speed and angle increment of an inertia J with viscous friction bf under torque T."""
    x = bf / J * t
    return w0 * math.exp(-x) + T / J * t * _phi1(x), w0 * t * _phi1(x) + T / J * t * t * _phi2(x)


def free_flight(x0, T_m, T_l, t, p=P):
    """Exact backlash-mode state at t: speeds first order, twist q = dtheta - th_b decays as e^{-rt}."""
    w_m, dth_m = _lin(x0[0], T_m, p.b_m, p.J_m, t)
    w_l, dth_l = _lin(x0[1], T_l, p.b_l, p.J_l, t)
    q0 = (x0[2] - x0[3]) - x0[4]
    th_m, th_l = x0[2] + dth_m, x0[3] + dth_l
    dtheta = (x0[2] - x0[3]) + (dth_m - dth_l)
    return np.array([w_m, w_l, th_m, th_l, dtheta - q0 * math.exp(-(p.c / p.b) * t)])


def contact_solution(x0, T_m, T_l, flank, t, p=P):
    """Exact contact-mode state at t via the eigen-decomposition of the 4x4 system."""
    A = contact_matrix(p)
    B, f = input_matrices(p)
    th_b = flank * p.alpha
    A4 = A[:4, :4]
    b4 = A[:4, 4] * th_b + B[:4, 0] * T_m + f[:4, 0] * T_l
    lam, V = np.linalg.eig(A4)
    c0 = np.linalg.solve(V, x0[:4].astype(complex))
    u = np.linalg.solve(V, b4.astype(complex))
    lt = lam * t
    phi = np.where(np.abs(lam) > 1e-300, np.expm1(lt) / np.where(lam == 0, 1, lam), t)
    x4 = (V @ (np.exp(lt) * c0 + phi * u)).real
    return np.array([x4[0], x4[1], x4[2], x4[3], th_b])


def s_of(x, p=P):
    return (x[0] - x[1]) + (p.c / p.b) * (x[2] - x[3] - x[4])


def exact_event_function(x_start, T_m, T_l, mode, tau, p=P):
    """(g, g') at tau on the exact solution of eq. 4 (original matrices, 5x5 + inputs)."""
    A = backlash_matrix(p) if mode == 0 else contact_matrix(p)
    B, f = input_matrices(p)
    M = np.zeros((6, 6))
    M[:5, :5] = A
    M[:5, 5] = B[:, 0] * T_m + f[:, 0] * T_l
    x = (expm(M * tau) @ np.append(x_start, 1.0))[:5]
    xd = A @ x + B[:, 0] * T_m + f[:, 0] * T_l
    return x, xd


# ------------------------------------------------------------------- free flight
@pytest.mark.parametrize("w0, T_m, T_l, q0", [
    ((3.0, -1.0), 0.5, -0.2, 0.0),
    ((-2.0, 1.5), -0.3, 0.4, 2e-4),          # initial twist relaxes with b/c = 40 us
    ((0.7, 0.2), 0.0, 0.0, -1e-4),
])
def test_free_flight_in_the_gap_matches_closed_form(w0, T_m, T_l, q0):
    x0 = np.array([w0[0], w0[1], 1e-3 + q0, 1e-3, 0.0])   # dtheta = q0 beyond th_b = 0
    x0[4] = (x0[2] - x0[3]) - q0
    plant = BacklashPlant(P, x0)
    # the first impact from the closed form of th_b(t) = +-alpha
    th_b = lambda t, s: free_flight(x0, T_m, T_l, t)[4] - s * P.alpha  # noqa: E731
    t_grid = np.linspace(0.0, 0.2, 20001)
    k = 0
    while k < len(t_grid) and abs(free_flight(x0, T_m, T_l, t_grid[k])[4]) < P.alpha:
        k += 1
    assert k < len(t_grid), "the case must reach a flank"
    flank = 1 if free_flight(x0, T_m, T_l, t_grid[k])[4] > 0 else -1
    t_imp = brentq(th_b, t_grid[k - 1], t_grid[k], args=(flank,), xtol=1e-18, rtol=8.9e-16)
    n = int(t_imp / DT)
    for j in range(1, n + 1):
        x = plant.step(T_m, T_l, DT)
        ref = free_flight(x0, T_m, T_l, j * DT)
        assert plant.mode == "backlash"
        assert np.max(np.abs(x[:2] - ref[:2])) < 1e-12
        assert abs(plant.dtheta - (ref[2] - ref[3])) < 1e-15
        assert abs(x[4] - ref[4]) < 1e-15
    assert plant.events == []
    plant.step(T_m, T_l, DT)
    ev = plant.events[0]
    assert (ev.kind, ev.flank) == ("impact", flank)
    assert abs(ev.time - t_imp) < 1e-12
    ref = free_flight(x0, T_m, T_l, t_imp)
    assert abs(ev.relative_speed - abs(ref[0] - ref[1])) < 1e-10


def test_zero_friction_free_flight():
    p = PlantParams(b_m=0.0, b_l=0.0)
    x0 = np.array([1.0, -1.0, 0.0, 0.0, 0.0])
    plant = BacklashPlant(p, x0)
    for j in range(1, 9):
        x = plant.step(0.4, -0.1, DT)
        ref = free_flight(x0, 0.4, -0.1, j * DT, p)
        assert np.max(np.abs(x[:2] - ref[:2])) < 1e-12
        assert abs(x[4] - ref[4]) < 1e-15


# ----------------------------------------------------------------------- contact
@pytest.mark.parametrize("flank, T_m, T_l, twist, dw", [
    (1, 2.0, -1.0, 9e-5, 0.1),
    (-1, -3.0, 0.5, -1.5e-4, -0.3),
    (1, 0.5, 0.0, 2.5e-5, 0.0),
])
def test_contact_response_matches_eigen_solution(flank, T_m, T_l, twist, dw):
    th_b = flank * P.alpha
    x0 = np.array([10.0 + dw, 10.0, 0.02 + th_b + twist, 0.02, th_b])
    plant = BacklashPlant(P, x0)
    assert plant.mode_code == flank
    for j in range(1, 41):                     # 10 ms: several shaft periods
        x = plant.step(T_m, T_l, DT)
        ref = contact_solution(x0, T_m, T_l, flank, j * DT)
        assert plant.mode_code == flank, "these cases stay in contact"
        assert np.max(np.abs(x[:2] - ref[:2])) < 1e-9
        assert abs(plant.dtheta - (ref[2] - ref[3]) ) < 1e-13
        assert x[4] == th_b
        assert abs(plant.gear_torque - P.b * s_of(ref)) < 1e-8
    assert plant.events == []


# ------------------------------------------------------------- energy, no input
def test_energy_never_increases_without_input_across_impacts():
    x0 = np.array([40.0, -10.0, 0.0, 0.0, 0.0])
    plant = BacklashPlant(P, x0)
    h = 10e-6
    E = energy(P, plant.state)
    for _ in range(3000):                       # 30 ms sampled every 10 us
        x = plant.step(0.0, 0.0, h)
        E1 = energy(P, x)
        assert E1 <= E * (1 + 1e-13) + 1e-15, (plant.t, E, E1)
        E = E1
    n_imp = sum(e.kind == "impact" for e in plant.events)
    assert n_imp >= 10, "the case must bounce across the gap"
    assert E < 0.5 * energy(P, x0)


# ----------------------------------------------------------------------- grazes
def _graze_state(eps, T_m=-1.0, t_peak=125e-6):
    """Backlash state whose th_b peaks at alpha + eps at t_peak (no twist: th_b = dtheta)."""
    # w_m(t_peak) = 0 under T_m with viscous friction, w_l = 0, T_l = 0
    x = P.b_m / P.J_m * t_peak
    w0 = -T_m / P.J_m * t_peak * _phi1(x) * math.exp(x)
    _, rise = _lin(w0, T_m, P.b_m, P.J_m, t_peak)
    d0 = P.alpha + eps - rise
    return np.array([w0, 0.0, d0, 0.0, d0])


@pytest.mark.parametrize("eps", [1e-9, 1e-12])
def test_graze_inside_one_step_is_found_as_a_pair(eps):
    T_m = -1.0
    x0 = _graze_state(eps, T_m)
    # the dip does not show at the end points of the step
    assert free_flight(x0, T_m, 0.0, 0.0)[4] < P.alpha
    assert free_flight(x0, T_m, 0.0, DT)[4] < P.alpha - 1e-6
    t_peak = 125e-6
    t_imp = brentq(lambda t: free_flight(x0, T_m, 0.0, t)[4] - P.alpha, 0.0, t_peak,
                   xtol=1e-18, rtol=8.9e-16)
    x_imp = free_flight(x0, T_m, 0.0, t_imp)
    x_imp[4] = P.alpha
    assert s_of(x_imp) > 0.0
    # contact phase from the eigen solution; the release where the gear torque vanishes
    t_rel = t_imp + brentq(lambda t: s_of(contact_solution(x_imp, T_m, 0.0, 1, t)),
                           1e-15, 30e-6, xtol=1e-18, rtol=8.9e-16)
    plant = BacklashPlant(P, x0)
    x = plant.step(T_m, 0.0, DT)
    assert plant.mode == "backlash"
    kinds = [(e.kind, e.flank) for e in plant.events]
    assert kinds == [("impact", 1), ("release", 1)]
    assert abs(plant.events[0].time - t_imp) < 1e-12
    assert abs(plant.events[1].time - t_rel) < 1e-12
    assert plant.events[1].time > plant.events[0].time
    # the end state: free flight again from the release state
    x_rel = contact_solution(x_imp, T_m, 0.0, 1, t_rel - t_imp)
    ref = free_flight(x_rel, T_m, 0.0, DT - t_rel)
    assert np.max(np.abs(x[:2] - ref[:2])) < 1e-12
    assert abs(x[4] - ref[4]) < 1e-15
    # no chattering afterwards
    for _ in range(20):
        plant.step(T_m, 0.0, DT)
    assert len(plant.events) == 2


@pytest.mark.parametrize("eps", [-1e-9, -1e-13])
def test_near_miss_gives_no_event(eps):
    T_m = -1.0
    x0 = _graze_state(eps, T_m)
    plant = BacklashPlant(P, x0)
    x = plant.step(T_m, 0.0, DT)
    assert plant.events == [], plant.events
    ref = free_flight(x0, T_m, 0.0, DT)
    assert np.max(np.abs(x[:2] - ref[:2])) < 1e-12
    assert abs(x[4] - ref[4]) < 1e-15


def test_exact_tangency_is_harmless():
    """Peak exactly on the flank: in floating point the state may cross by an ulp of alpha.

    Either no event, or one impact/release pair at distinct times with a negligible
    relative speed; the trajectory is the free flight either way, and nothing follows.
    """
    T_m = -1.0
    x0 = _graze_state(0.0, T_m)
    plant = BacklashPlant(P, x0)
    x = plant.step(T_m, 0.0, DT)
    ev = plant.events
    assert len(ev) in (0, 2), ev
    if ev:
        assert [(e.kind, e.flank) for e in ev] == [("impact", 1), ("release", 1)]
        assert ev[1].time > ev[0].time
        assert abs(ev[0].time - 125e-6) < 1e-9
        assert ev[0].relative_speed < 1e-6
    ref = free_flight(x0, T_m, 0.0, DT)
    assert np.max(np.abs(x[:2] - ref[:2])) < 1e-12
    assert abs(x[4] - ref[4]) < 1e-15
    for _ in range(10):
        plant.step(T_m, 0.0, DT)
    assert len(plant.events) == len(ev)


# --------------------------------------------------- event times on eq. 4 itself
def _events_with_sample_states(T_m, T_l, n, x0=None):
    plant = BacklashPlant(P, x0)
    out = []
    for k in range(n):
        x_k, mode_k, n0 = plant.state, plant.mode_code, len(plant.events)
        plant.step(T_m[k], T_l[k], DT)
        if len(plant.events) > n0:
            out.append((k, x_k, mode_k, plant.events[n0:]))
    return plant, out


def test_event_function_vanishes_at_located_times():
    """For the first event of each sample: |g(t_e)| / |g'(t_e)| < 1e-12 s on the exact eq. 4 solution."""
    T_m, T_l = square_torques(600)
    plant, hits = _events_with_sample_states(T_m, T_l, 600)
    assert len(hits) >= 20
    worst = 0.0
    for k, x_k, mode_k, evs in hits:
        ev = evs[0]
        tau = ev.time - k * DT
        x, xd = exact_event_function(x_k, T_m[k], T_l[k], mode_k, tau)
        if ev.kind == "impact":
            g, gd = x[4] - ev.flank * P.alpha, xd[4]
        else:
            g = s_of(x)
            gd = (xd[0] - xd[1]) + R * (xd[2] - xd[3] - xd[4])
        worst = max(worst, abs(g / gd))
        # and the exact solution changes sign across it (+-1e-12 s)
        xa, _ = exact_event_function(x_k, T_m[k], T_l[k], mode_k, tau - 1e-11)
        xb, _ = exact_event_function(x_k, T_m[k], T_l[k], mode_k, tau + 1e-11)
        if ev.kind == "impact":
            assert (xa[4] - ev.flank * P.alpha) * ev.flank < 0 < (xb[4] - ev.flank * P.alpha) * ev.flank
        else:
            assert s_of(xa) * ev.flank > 0 > s_of(xb) * ev.flank
    assert worst < 1e-12, worst


def test_contact_torque_never_pulls():
    """At every sample and on both sides of every event, the gear torque pushes on its flank."""
    T_m, T_l = pi_recorded_torques(1000)
    plant = BacklashPlant(P)
    n_checked = 0
    for k in range(1000):
        x_k, mode_k = plant.state, plant.mode_code
        n0 = len(plant.events)
        plant.step(T_m[k], T_l[k], DT)
        m = plant.mode_code
        if m == 0:
            assert plant.gear_torque == 0.0
        else:
            assert m * plant.gear_torque >= 0.0
            assert plant.state[4] == m * P.alpha
        mode_before = mode_k
        for i, ev in enumerate(plant.events[n0:]):
            # replay the sample from its start up to just before / just after the event
            tau = ev.time - k * DT
            post = ev.flank if ev.kind == "impact" else 0
            for d, expect_mode, expect_n in ((-1e-9, mode_before, i), (1e-9, post, i + 1)):
                q = BacklashPlant(P, x_k)
                q.step(T_m[k], T_l[k], tau + d)
                assert (len(q.events), q.mode_code) == (expect_n, expect_mode), (ev, d)
                if q.mode_code != 0:
                    assert q.mode_code * q.gear_torque >= 0.0
                    n_checked += 1
            mode_before = post
    assert n_checked >= 20
    kinds = [e.kind for e in plant.events]
    assert kinds.count("impact") >= 10


def test_no_chattering_on_benchmark_sequences():
    for T_m, T_l in (square_torques(800), pi_recorded_torques(1600)):
        plant = BacklashPlant(P)
        per_step = []
        for k in range(len(T_m)):
            n0 = len(plant.events)
            plant.step(T_m[k], T_l[k], DT)
            per_step.append(len(plant.events) - n0)
        ev = plant.events
        assert max(per_step) <= 4
        times = [e.time for e in ev]
        assert all(b > a for a, b in zip(times, times[1:])), "strictly increasing, no pairs at one time"
        # impacts and releases alternate, a release leaves the flank of the last impact
        for a, b in zip(ev, ev[1:]):
            assert a.kind != b.kind
            if b.kind == "release":
                assert b.flank == a.flank


def test_leaving_a_flank_and_coming_back_within_microseconds():
    """On +alpha with the twist pulling the gear off (s < 0) but the motor faster than
    the load: th_b dips below alpha and returns 4.3 us later (the oracle's root finder
    once returned the start itself here)."""
    x0 = np.array([2.28283916, 0.77116887, 0.00863661, 0.0, P.alpha])
    T_m, T_l = -0.7528214964521874, 0.1265471415946578
    assert s_of(x0) < 0.0
    plant = BacklashPlant(P, x0)
    assert plant.mode == "backlash"
    plant.step(T_m, T_l, 1e-4)
    t_imp = brentq(lambda t: free_flight(x0, T_m, T_l, t)[4] - P.alpha, 1e-7, 1e-4,
                   xtol=1e-18, rtol=8.9e-16)
    assert [(e.kind, e.flank) for e in plant.events] == [("impact", 1)]
    assert abs(plant.events[0].time - t_imp) < 1e-12
    assert plant.mode == "positive_contact"


# -------------------------------------------------- off-grid evaluation (Taylor)
def _expm_long(M, t):
    """exp(M t) in long double: balanced, scaled below 1e-3, 20 Taylor terms, squared back
    (an algorithm of its own, 3-4 more digits than scipy's Pade in double)."""
    from scipy.linalg import matrix_balance
    Mb, (d, _) = matrix_balance(M, permute=False, separate=True)
    B = Mb.astype(np.longdouble) * np.longdouble(t)
    s = 0
    while np.abs(B).sum(axis=0).max() > 1e-3:
        B /= 2
        s += 1
    E = np.eye(len(M), dtype=np.longdouble)
    T = np.eye(len(M), dtype=np.longdouble)
    for k in range(1, 20):
        T = T @ B / k
        E = E + T
    for _ in range(s):
        E = E @ E
    d = d.astype(np.longdouble)
    return (d[:, None] * E) / d[None, :]


def test_series_order_grows_with_the_step_and_gives_way_to_expm():
    orders = {}
    for dt in (DT, 1e-3, 0.05):
        plant = BacklashPlant(P)
        plant.step(0.0, 0.0, dt)
        orders[dt] = [plant._steps[dt].order[code] for code in (0, 1, -1)]
    assert all(3 <= a <= b <= 30 for a, b in zip(orders[DT], orders[1e-3])), orders
    assert orders[0.05] == [None, None, None]


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="needs an extended long double")
@pytest.mark.parametrize("dt", [DT, 1e-3])
def test_off_grid_solution_is_as_exact_as_expm(dt):
    """The event search's off-grid rows (Taylor about the nearest grid instant) against a
    long-double reference, per row relative to the terms' magnitude: <= 1e-13 and no
    larger than scipy expm's own error (to 8 ulp)."""
    from backlash_plant.plant import _Segment
    plant = BacklashPlant(P)
    plant.step(0.0, 0.0, dt)
    sd = plant._steps[dt]
    rng = np.random.default_rng(7)
    for code, md in plant._modes.items():
        err_seg = err_expm = 0.0
        for _ in range(40):
            xi = np.array([rng.normal(0, 50), rng.normal(0, 50), rng.normal(0, 2e-3), rng.normal(0, 3),
                           rng.uniform(-P.alpha, P.alpha) if code == 0 else code * P.alpha,
                           rng.uniform(-10, 10), rng.uniform(-10, 10)])
            seg = _Segment(md, sd, xi)
            for t in rng.uniform(0.0, dt, 5):
                R = md.Ev @ expm(md.M * t)
                scale = np.abs(R) @ np.abs(xi)
                ref = (md.Ev.astype(np.longdouble) @ _expm_long(md.M, t)) @ xi.astype(np.longdouble)
                got = np.array(seg.at(float(t), None))
                err_seg = max(err_seg, float(np.max(np.abs(got - ref) / scale)))
                err_expm = max(err_expm, float(np.max(np.abs(R @ xi - ref) / scale)))
        assert err_seg <= 1e-13 and err_seg <= err_expm + 8 * np.finfo(float).eps, (code, err_seg, err_expm)

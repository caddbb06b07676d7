"""BacklashPlant against the independent solve_ivp integrator (oracle.IvpPlant).

Both see the same held torques (smooth, square-wave, and a recorded closed-loop PI
sequence replayed open loop; not white noise, see DECISIONS). At every sample the
speeds agree to 1e-5 rad/s, and both report the same gear events (kind, flank) at
times within 1e-9 s.
"""
import numpy as np
import pytest

import backlash_plant.plant as plant_mod
from backlash_plant import BacklashPlant, PlantParams
from backlash_plant.oracle import IvpPlant, pi_recorded_torques, smooth_torques, square_torques

P = PlantParams()
DT = 250e-6
SPEED_TOL = 1e-5     # rad/s
TIME_TOL = 1e-9      # s


def run_both(T_m, T_l, x0=None, params=P, dt=DT):
    exact, ref = BacklashPlant(params, x0), IvpPlant(params, x0)
    worst = 0.0
    for k in range(len(T_m)):
        a = exact.step(T_m[k], T_l[k], dt)
        b = ref.step(T_m[k], T_l[k], dt)
        worst = max(worst, float(np.max(np.abs(a[:2] - b[:2]))))
        assert worst < SPEED_TOL, (k, a, b)
        assert exact.mode_code == ref.mode_code, k
        assert abs(exact.dtheta - ref.dtheta) < 1e-9
    return exact, ref, worst


def assert_same_events(exact, ref):
    ea, eb = exact.events, ref.events
    assert [(e.kind, e.flank) for e in ea] == [(e.kind, e.flank) for e in eb]
    dt_max = max((abs(a.time - b.time) for a, b in zip(ea, eb)), default=0.0)
    assert dt_max < TIME_TOL, dt_max
    for a, b in zip(ea, eb):
        assert abs(a.relative_speed - b.relative_speed) < SPEED_TOL
    return dt_max


def test_square_wave_torque():
    T_m, T_l = square_torques(600)
    exact, ref, _ = run_both(T_m, T_l)
    assert_same_events(exact, ref)
    assert len(exact.events) >= 40


def test_smooth_torques_with_load():
    T_m, T_l = smooth_torques(600)
    exact, ref, _ = run_both(T_m, T_l)
    assert_same_events(exact, ref)
    assert len(exact.events) >= 40


@pytest.mark.parametrize("window, min_events", [((0, 260), 10), ((300, 420), 10), ((700, 800), 6),
                                                ((800, 920), 0)])
def test_recorded_pi_sequence(window, min_events):
    """Rebound trains after the start and the reversal, light contact at 100 rad/s (where
    the gear torque dips through zero inside single samples: the oracle needs its 5 us
    max_step to see it), and the load step (no event: it stays on the flank)."""
    T_m, T_l = pi_recorded_torques(window[1])
    lead = BacklashPlant(P)
    for k in range(window[0]):
        lead.step(T_m[k], T_l[k], DT)
    exact, ref, _ = run_both(T_m[window[0]:], T_l[window[0]:], x0=lead.state)
    assert_same_events(exact, ref)
    assert len(exact.events) >= min_events


@pytest.mark.parametrize("dt", [1e-3, 5e-3, 20e-3])
def test_long_steps(dt):
    """Steps far longer than the shaft period (the former grid of 16 instants missed
    releases at dt = 20 ms); and the same trajectory as with 250 us steps."""
    seq = [(1.0, 0.0), (-1.0, 0.0), (1.5, -0.5), (0.0, 0.0)]
    n = int(round(0.02 / dt))
    T_m = np.repeat([s[0] for s in seq], n)
    T_l = np.repeat([s[1] for s in seq], n)
    exact, ref, _ = run_both(T_m, T_l, dt=dt)
    assert_same_events(exact, ref)
    assert len(exact.events) >= 10
    fine = BacklashPlant(P)
    m = int(round(dt / DT))
    for k in range(len(T_m)):
        for _ in range(m):
            fine.step(T_m[k], T_l[k], DT)
    assert np.max(np.abs(fine.state[:2] - exact.state[:2])) < 1e-8
    assert [(e.kind, e.flank) for e in fine.events] == [(e.kind, e.flank) for e in exact.events]
    assert max(abs(a.time - b.time) for a, b in zip(fine.events, exact.events)) < 1e-11


def _critical_damping_b(p):
    """Shaft damping that makes the contact oscillation critically damped (double eigenvalue)."""
    from scipy.optimize import brentq

    def disc(b):
        # contact dynamics of [w_m, w_l, dtheta]; oscillatory while the eigenvalues are complex
        A = np.array([[-(p.b_m + b) / p.J_m, b / p.J_m, -p.c / p.J_m],
                      [b / p.J_l, -(p.b_l + b) / p.J_l, p.c / p.J_l],
                      [1.0, -1.0, 0.0]])
        lam = np.linalg.eigvals(A)
        return float(np.max(np.abs(lam.imag))) - 1e-3 * float(np.max(np.abs(lam)))
    return brentq(disc, 1.0, 20.0, xtol=1e-14)


@pytest.mark.parametrize("name", ["no_friction", "soft_wide", "near_critical"])
def test_other_parameters(name):
    if name == "no_friction":
        p = PlantParams(b_m=0.0, b_l=0.0)
    elif name == "soft_wide":
        p = PlantParams(c=2e3, b=0.2, alpha=0.03, J_l=1e-3)
    else:
        p = PlantParams(b=_critical_damping_b(P))
    T_m, T_l = square_torques(300, amplitude=1.5, half_period=60)
    exact, ref, _ = run_both(T_m, T_l, params=p)
    assert_same_events(exact, ref)
    assert len(exact.events) >= 4


def test_fallback_bound_gives_the_same_trajectory(monkeypatch):
    """The norm-based bound used for nearly defective modes is valid (only slower)."""
    monkeypatch.setattr(plant_mod, "_COND_MAX", 0.0)
    T_m, T_l = square_torques(300, half_period=60)
    exact, ref, _ = run_both(T_m, T_l)
    assert all(np.all(m.re == m.re[0]) for m in exact._modes.values()), "fallback in use"
    assert_same_events(exact, ref)
    assert len(exact.events) >= 10

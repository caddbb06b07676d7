"""Closed loop on the paper's benchmark (sec. 5) with the exact plant at 4 kHz.

w_ref = -100 rad/s from k = 0, +100 from k = 300; T_l = -9 N m from k = 800; 0.4 s;
start at rest mid-gap. Gear metrics from the exact event log (benchmark.gear_metrics).

Measured (DAQP; OSQP and explicit identical to < 1e-7 N m):

================  =======  =========  ========  ==========  ==========  ========  =========
config            impacts  max speed  rebounds  re-engage   final |e|   load dip  fallbacks
================  =======  =========  ========  ==========  ==========  ========  =========
paper-tuned       5        0.467      0         1 (0.466)   2e-12       12.3      34
paper-literal     2        6.25       1 (1.03)  0           174         206       117
tuned-hysteresis  4        0.465      0         2 (0.035)   2e-12       0.84      43
================  =======  =========  ========  ==========  ==========  ========  =========

(speeds and errors in rad/s). Fallbacks are backlash steps with |w_l| slightly above
100 rad/s, where the hard row |w_l(k+1)| <= 100 cannot hold (DECISIONS.md).
"""
import numpy as np
import pytest

from backlash_mpc import SwitchedMPC
from backlash_mpc.benchmark import simulate, summary
from backlash_plant import PlantParams

ALPHA = PlantParams().alpha


@pytest.fixture(scope="module")
def runs():
    out = {}
    for cfg in ("paper-tuned", "paper-literal", "tuned-hysteresis"):
        c = SwitchedMPC(cfg)
        r = simulate(c)
        out[cfg] = (r, summary(r), c)
    return out


def _check_common(r, c):
    assert np.all(np.isfinite(r.u)) and np.max(np.abs(r.u)) <= 10.0
    assert c.fallback_count == int(r.fallback.sum())
    # the mode codes follow Fig. 2 on the measured dtheta
    dth = r.x[:-1, 2] - r.x[:-1, 3]
    assert np.all(r.mode[dth >= ALPHA] == 1) and np.all(r.mode[dth <= -ALPHA] == -1)
    assert np.all(np.isin(r.mode[np.abs(dth) < ALPHA], (2, -2)))


def test_paper_tuned_tracks_without_rebounds(runs):
    r, m, c = runs["paper-tuned"]
    _check_common(r, c)
    assert m["final_error"] < 0.5
    assert m["rebounds"] == 0
    assert m["impacts"] >= 2 and m["max_impact_speed"] < 1.0
    # tracks -100 before the reversal and +100 before the load step
    assert abs(r.x[300, 1] + 100.0) < 0.5 and abs(r.x[800, 1] - 100.0) < 0.5
    print("paper-tuned", {k: v for k, v in m.items() if k != "impact_speeds"})


def test_paper_literal_fails_to_track(runs):
    r, m, c = runs["paper-literal"]
    _check_common(r, c)
    assert m["final_error"] > 10.0
    print("paper-literal", {k: v for k, v in m.items() if k != "impact_speeds"})


def test_hysteresis_removes_the_gap_crossing(runs):
    r, m, c = runs["tuned-hysteresis"]
    _check_common(r, c)
    base = runs["paper-tuned"][1]
    assert m["final_error"] < 0.5 and m["rebounds"] == 0 and m["max_impact_speed"] < 1.0
    assert m["traversals"] < base["traversals"]
    assert m["load_dip"] < 0.5 * base["load_dip"]
    print("tuned-hysteresis", {k: v for k, v in m.items() if k != "impact_speeds"})


@pytest.mark.parametrize("solver", ["osqp", "explicit"])
def test_solvers_agree_at_every_closed_loop_step(runs, solver, tmp_path):
    ref = runs["paper-tuned"][0]
    c = SwitchedMPC("paper-tuned", solver=solver, cache_dir=tmp_path)
    r = simulate(c)
    assert np.max(np.abs(r.u - ref.u)) <= 1e-6
    assert np.array_equal(r.fallback, ref.fallback) and np.array_equal(r.mode, ref.mode)

"""Metrics of DECISIONS.md on hand-built event logs and traces with known answers."""
import numpy as np
import pytest

from backlash_tools.metrics import Trace, classify_impacts, compute_metrics, time_in_backlash


def ev(t, kind, flank, v=1.0):
    return {"time": t, "kind": kind, "flank": flank, "relative_speed": v}


def test_impact_classes():
    events = [ev(0.010, "impact", -1, 2.0),      # first engagement from mid-gap
              ev(0.020, "release", -1), ev(0.021, "impact", -1, 3.0),   # rebound (1 ms)
              ev(0.030, "release", -1), ev(0.040, "impact", -1, 0.5),   # re-engagement (10 ms)
              ev(0.050, "release", -1), ev(0.052, "impact", 1, 4.0)]    # traversal
    cls = [c for _, _, c in classify_impacts(events, initial_mode=0)]
    assert cls == ["traversal", "rebound", "reengagement", "traversal"]
    # starting in contact on +alpha, a first impact on +alpha after leaving it is judged by the window
    cls = [c for _, _, c in classify_impacts([ev(0.001, "release", 1), ev(0.004, "impact", 1)], 1)]
    assert cls == ["rebound"]


def test_time_in_backlash_is_exact():
    events = [ev(0.010, "impact", -1), ev(0.020, "release", -1), ev(0.0215, "impact", -1)]
    assert time_in_backlash(events, 0, 0.1) == pytest.approx(0.010 + 0.0015, abs=1e-15)
    assert time_in_backlash([ev(0.05, "release", 1)], 1, 0.1) == pytest.approx(0.05)


def first_order_trace(tau_c=0.01, n=1600, period=250e-6):
    t = np.arange(n + 1) * period
    w_ref = np.where(t < 0.075, -100.0, 100.0)
    w = np.where(t < 0.075, -100 * (1 - np.exp(-t / tau_c)),
                 -100 * (1 - np.exp(-0.075 / tau_c)) + (100 + 100 * (1 - np.exp(-0.075 / tau_c)))
                 * (1 - np.exp(-(t - 0.075) / tau_c)))
    return Trace(t=t, w_m=w, w_l=w, dtheta=0 * t, T_m=np.zeros(n + 1), T_l=np.zeros(n + 1), w_ref=w_ref,
                 events=[], fallback=np.zeros(n, bool), breakpoints=[0.075], period=period, label="fo")


def test_step_metrics_of_a_first_order_response():
    tau_c = 0.01
    m = compute_metrics(first_order_trace(tau_c))
    s0 = m["segments"][0]
    # 10-90 % rise of a first-order lag: tau ln 9; settling to 2 %: tau ln 50 (to one sample)
    assert s0["rise_time"] == pytest.approx(tau_c * np.log(9), abs=2 * 250e-6)
    assert s0["settling_time"] == pytest.approx(tau_c * np.log(50), abs=250e-6)
    assert s0["overshoot_pct"] == 0.0
    iae_expected = 100 * tau_c * (1 - np.exp(-0.075 / tau_c)) + 200 * tau_c   # approx, tails tiny
    assert m["iae"] == pytest.approx(iae_expected, rel=0.02)

"""docs/RESULTS.md's computational-delay section: the MPC with delay compensation keeps the paper's
claims (0 rebounds, impacts < 1 rad/s) with delays 1 and 2 on both paper scenarios, and up to 12
(3 ms) among the longer delays, where the load step within the delay is what breaks them; the
section replaces itself in the page and keeps the others."""
import pytest

from backlash_common.scenario import load_scenario
from backlash_mpc.delay import DelayPredictor
from backlash_tools import delaydoc
from backlash_tools.metrics import compute_metrics
from backlash_tools.sim import make_controller, simulate


def test_delay_section_goal_and_update():
    r = delaydoc.measure()
    for name in delaydoc.SCENARIOS:
        for n in (1, 2):
            m = r[(name, "MPC paper-tuned, compensated", n)]
            assert m["rebounds"] == 0 and m["max_impact_speed"] < 1.0, (name, n)
            assert r[(name, "PI conditional_integration", n)]["rebounds"] > 0
        assert r[(name, "MPC paper-tuned, not compensated", 2)]["rebounds"] > 0
    # the longer delays: the claims up to 12 samples (3 ms, longer than the hog's 2 ms bursts in
    # docs/BENCHMARKS.md) on both scenarios; at 13 the landing after the load step breaks them on both
    assert delaydoc.longest(r) == 12
    for name in delaydoc.SCENARIOS:
        m = r[(name, "MPC paper-tuned, compensated", 13)]
        assert not delaydoc.holds(m) and 0.2 < m["hardest_impact_time"] < 0.21
        assert not delaydoc.holds(r[(name, "MPC paper-tuned, compensated", 16)])
    text = delaydoc.section(r)
    assert f"up to a delay of {delaydoc.longest(r)} samples" in text and "| 16 | 4 |" in text
    assert "At 13 the hardest landing is at 20" in text and "the load step is at 200.00 ms" in text
    assert text.startswith(delaydoc.HEADING) and "**Goal**" in text and ": met;" in text
    page = "# R\n\n## A\n\na\n\n" + delaydoc.HEADING + "\n\nstale-section-text\n\n## B\n\nb\n"
    new = delaydoc.update(page, text)
    assert "stale-section-text" not in new and "## A\n\na" in new and new.rstrip().endswith("## B\n\nb")
    assert new.count(delaydoc.HEADING) == 1
    assert delaydoc.update("# R\n", text).endswith(text.rstrip("\n") + "\n")


class _KnowsTheLoad(DelayPredictor):
    """The same prediction told T_l over the delay (the scenario's samples), not held at T_l(t_k)."""

    def __init__(self, params, tau, delay, T_l):
        super().__init__(params, tau, delay)
        self.T_l, self.k = T_l, 0

    def predict(self, w_m, w_l, dtheta, T_l):
        k, self.k = self.k, self.k + 1
        ring, i, n = list(self._ring), self._i, self.delay
        z = (w_m, w_l, dtheta)
        for j in range(n):               # one sample at a time, each with its own T_l
            one = DelayPredictor.__new__(DelayPredictor)
            one.__dict__.update(self.__dict__, delay=1, _ring=[ring[(i + j) % n]], _i=0)
            z = DelayPredictor.predict(one, *z, self.T_l[min(k + j, len(self.T_l) - 1)])
        return z


@pytest.mark.parametrize("delay", [13, 14])
@pytest.mark.parametrize("name", delaydoc.SCENARIOS)
def test_what_breaks_the_claims_beyond_12_samples_is_the_load_step_within_the_delay(name, delay):
    sc = load_scenario(name)
    ctrl = make_controller(sc, "mpc", control_delay=delay)
    ctrl._predictor = _KnowsTheLoad(ctrl.plant_params, ctrl.tau, delay, sc.load_torque_samples().tolist())
    ctrl.reset(0.0)
    assert delaydoc.holds(compute_metrics(simulate(sc, "mpc", ctrl=ctrl, control_delay=delay).trace()))

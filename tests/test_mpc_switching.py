"""Controller selection, Fig. 2 as read in DECISIONS.md, and the hysteresis option."""
import pytest

from backlash_mpc.config import SwitchingConfig
from backlash_mpc.switching import NB, NC, PB, PC, Switch, paper_rule

A = 8.7e-3


@pytest.mark.parametrize("dtheta, e_l, code", [
    (A, 0.0, PC), (A, 5.0, PC), (A, -5.0, PC), (2 * A, 1.0, PC),      # tie dtheta = +alpha: PC
    (-A, 0.0, NC), (-A, 5.0, NC), (-1.5 * A, -3.0, NC),              # dtheta <= -alpha: NC
    (0.0, 1e-9, NB), (0.99 * A, 3.0, NB), (-0.99 * A, 0.1, NB),      # gap, e_l > 0: brake
    (0.0, 0.0, PB), (0.0, -1e-9, PB), (-0.99 * A, -3.0, PB),         # gap, tie e_l = 0: PB
])
def test_paper_rule(dtheta, e_l, code):
    assert paper_rule(dtheta, e_l, A) == code
    sw = Switch(SwitchingConfig(), A)
    assert sw.select(dtheta, e_l) == code


def test_zero_band_hysteresis_is_the_paper_rule():
    import numpy as np
    rng = np.random.default_rng(0)
    sw = Switch(SwitchingConfig(rule="hysteresis", e_l_hysteresis=0.0), A)
    for _ in range(2000):
        dth = rng.choice([rng.uniform(-2 * A, 2 * A), A, -A, 0.0])
        e = rng.choice([rng.uniform(-3, 3), 0.0])
        assert sw.select(dth, e) == paper_rule(dth, e, A)


def test_hysteresis_keeps_the_flank_inside_the_band():
    sw = Switch(SwitchingConfig(rule="hysteresis", e_l_hysteresis=2.0), A)
    assert sw.select(0.0, 0.5) == NB                 # no history: paper rule
    sw.reset()
    assert sw.select(1.2 * A, 0.3) == PC             # driving flank
    assert sw.select(0.5 * A, 0.3) == PB             # small overshoot: stay on the + flank
    assert sw.select(0.0, 1.99) == PB
    assert sw.select(0.0, 2.0) == PB                 # band edge: not yet
    assert sw.select(0.0, 2.01) == NB                # left the band: brake
    assert sw.select(0.0, -1.0) == NB                # now on the - side: keep it
    assert sw.select(0.0, -2.0) == PB                # e_l <= -h: drive again
    assert sw.select(-1.1 * A, 0.0) == NC
    assert sw.select(-0.5 * A, -1.5) == NB           # last flank negative, inside the band
    assert sw.select(-0.5 * A, -2.5) == PB

"""Choice of the controller, Fig. 2 of the paper as read in DECISIONS.md.

Paper rule (``rule: paper``), from the measured dtheta and e_l = w_l - w_ref:

* dtheta >= +alpha            -> positive contact  (PC, code +1)
* dtheta <= -alpha            -> negative contact  (NC, code -1)
* otherwise (the gap, eq. 17): e_l > 0 -> negative backlash (NB, -2: brake the load),
  else positive backlash (PB, +2).  Ties: dtheta = +alpha is PC; e_l = 0 is PB.

Hysteresis (``rule: hysteresis``, band h = ``e_l_hysteresis``): the contact cases are
unchanged; in the gap the target flank is the one last used (last contact flank or last
backlash target) unless e_l has left the band on the other side: from the positive
flank go to NB only if e_l > h, from the negative flank go to PB only if e_l <= -h.
With no history (after reset) the paper rule applies; with h = 0 it *is* the paper rule.
This removes the needless gap crossing when a tiny overshoot at constant speed and no
load releases the driving flank (DECISIONS.md, "known weakness").
"""
from __future__ import annotations

from .config import SwitchingConfig

PC, NC, PB, NB = +1, -1, +2, -2


def paper_rule(dtheta: float, e_l: float, alpha: float) -> int:
    """Mode code of Fig. 2 (DECISIONS.md reading, ties included)."""
    if dtheta >= alpha:
        return PC
    if dtheta <= -alpha:
        return NC
    return NB if e_l > 0.0 else PB


class Switch:
    """Stateful controller selection (paper rule or e_l hysteresis), see module doc."""

    def __init__(self, config: SwitchingConfig, alpha: float):
        self.config = config
        self.alpha = float(alpha)
        self.h = float(config.e_l_hysteresis) if config.rule == "hysteresis" else 0.0
        self.hysteresis = config.rule == "hysteresis"
        self.flank = 0          # +1 / -1: last flank used (contact or backlash target); 0: none

    def reset(self) -> None:
        self.flank = 0

    def select(self, dtheta: float, e_l: float) -> int:
        a = self.alpha
        if dtheta >= a:
            self.flank = 1
            return PC
        if dtheta <= -a:
            self.flank = -1
            return NC
        if not self.hysteresis or self.flank == 0:
            code = NB if e_l > 0.0 else PB
        elif self.flank > 0:
            code = NB if e_l > self.h else PB
        else:
            code = PB if e_l <= -self.h else NB
        self.flank = 1 if code == PB else -1
        return code

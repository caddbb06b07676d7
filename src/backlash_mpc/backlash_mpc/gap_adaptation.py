"""The switched MPC on the estimated gap (``gap_estimator:`` configurations, docs/DESIGN.md).

The four laws stay those designed for the model's alpha (sec. 4.3; the explicit law too); what
changes is where the measured dtheta is placed relative to them. With ``a_s`` the position of the
flank ``s`` the selected law works on (the estimate of the plant's alpha), the law sees

    dtheta' = dtheta - s (a_s - alpha_model),

so the twist ``s dtheta - a_s`` of a contact model (the affine term ``c alpha`` of sec. 4.3.1) and
the distance to the flank of a backlash model (its target ``x_ref = s f alpha``, sec. 4.3.2, and
the landing set, section 13) are the plant's, whatever its gap. Fig. 2's switching (eq. 17)
compares dtheta with the estimate. Until the estimate is known (``hi - lo <= known_width``):

* contact is chosen beyond the upper bound ``hi``, or when the last sample pushed on the flank
  (GapEstimator.contact) and dtheta is beyond the lower bound; at the first sample, before any
  mean torque is known, the torque is held (a start resting on a flank is not mistaken for the
  gap);
* the safe approach: inside the band [lo, hi] a backlash law sees itself on the flank
  (``a_s = s dtheta``), so it closes at the speed its design lands with (paper-tuned about
  0.47 rad/s, soft-landing v_land) until the teeth touch; outside the band it aims at ``lo``.

With a computational delay the state is predicted N samples ahead (delay.py) in the same shifted
coordinates (the side of the gap dtheta is on), so the predictor's flanks are the estimate too.
"""
from __future__ import annotations

from .gap_estimator import GapEstimator


class GapAdaptation:
    """State of a SwitchedMPC that runs on the estimated gap (module doc)."""

    def __init__(self, mpc):
        cfg = mpc.config.gap_estimator
        self.estimator = GapEstimator(mpc.plant_params, mpc.tau, cfg)
        self.alpha_model = float(mpc.plant_params.alpha)
        # a backlash law far from its flank only needs the direction: keep dtheta' short of the
        # model's other flank, so that a wide gap puts neither the bound x_max dtheta (sec. 4.3.2)
        # nor the other flank's landing rows (section 13) out of reach
        self._far = (1.0 - 1e-3) * self.alpha_model
        self._lead = cfg.approach_lead * self.alpha_model
        self._ring = [0.0] * (mpc.control_delay + 1)
        self._i = 0
        self.applied = 0.0

    def reset(self, u: float) -> None:
        self.estimator.reset()
        self._ring = [u] * len(self._ring)
        self._i = 0
        self.applied = u

    def skip(self, n: int, u: float) -> None:
        """n samples skipped: the plant held ``u`` over their intervals (``SwitchedMPC.skip``)."""
        ring = self._ring
        for _ in range(min(int(n), len(ring))):
            ring[self._i] = u
            self._i = (self._i + 1) % len(ring)
        self.applied = ring[self._i]

    def step(self, mpc, time, w_m, w_l, dtheta, w_ref, T_l) -> float:
        est = self.estimator
        est.update(w_m, w_l, dtheta, self.applied)
        a_m = self.alpha_model
        known = est.known
        a_hat = est.alpha
        lo, hi = est.lo, est.hi
        a_sw = a_hat if known else hi
        pred = mpc._predictor
        if pred is not None:
            # the predictor's flanks at +-a_sw: shift by the side of the gap dtheta is on; a point
            # of the gap stays in the model's gap (its dtheta row does not depend on dtheta there)
            if dtheta >= 0.0:
                dq = dtheta - (a_sw - a_m)
                if dtheta < a_sw and dq < 0.0:
                    dq = 0.0
            else:
                dq = dtheta + (a_sw - a_m)
                if dtheta > -a_sw and dq > 0.0:
                    dq = 0.0
            w_m, w_l, dp = pred.predict(w_m, w_l, dq, T_l)
            dtheta = dp if dq == dtheta else dtheta + (dp - dq)
        e_l = w_l - w_ref
        sw = mpc._switch
        sw.alpha = a_sw
        c = est.contact
        hold = not known and est.samples == 1
        if hold:                          # no mean torque yet: whether the teeth touch is unknown
            code = sw.select(dtheta, e_l)
        elif not known and c != 0 and c * dtheta >= lo and c * dtheta < a_sw:
            code = c
            sw.flank = c
        else:
            code = sw.select(dtheta, e_l)
        s = 1 if code > 0 else -1
        sd = s * dtheta
        if code == 1 or code == -1:
            a_s = a_hat if known or a_hat < sd else sd
        elif known:
            a_s = a_hat
        else:
            a_s = sd + self._lead
            a_s = lo if a_s < lo else hi if a_s > hi else a_s
        dq = dtheta - s * (a_s - a_m)
        if code != 1 and code != -1 and a_s != a_m and s * dq < -self._far:
            dq = -s * self._far
        u_prev = mpc._u
        u, fb = mpc._solve(code, w_m, w_l, dq, w_ref, T_l, u_prev, hold)
        if pred is not None:
            pred.commit(u)
        ring, i = self._ring, self._i
        ring[i] = u
        i += 1
        if i == len(ring):
            i = 0
        self._i = i
        self.applied = ring[i]            # the command of N samples ago acts over the next sample
        mpc._record(code, fb, u, u - u_prev, time)
        return u

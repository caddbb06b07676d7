# The paper's tuning exactly as printed (sec. 4.3), with the readings of DECISIONS.md:
# the decision variable is Delta u; bound (15) of 20 N m is on Delta u at i = 0, 1 (N_c = 1);
# state bounds (16) only at i = 1, so |T_m| <= 10 N m comes from the u_{k-1} bound;
# Q entries not printed are 0; P = Q; weights in SI units, unscaled.
# Known to fail (DECISIONS.md): the backlash controllers barely move dtheta and the
# target dtheta = +-alpha lies on the switching surface, so contact is never reached.
description: paper, sec. 4.3, as printed (SI weights, backlash target on the flank)
contact:
  N: 70
  N_u: 2
  N_c: 1
  Q: {Q22: 1000}
  P_equals_Q: true
  R: 1.0
  x_max: {w_m: 100, e_l: 200, dtheta: 2 alpha, u: 10, w_ref: 100, T_l: 10}
  du_max: 20
  scaling: none
backlash:
  N: 12
  N_u: 2
  N_c: 1
  Q: {Q11: 100, Q22: 100, Q12: -100, Q33: 10}
  P_equals_Q: true
  R: 0.1
  x_max: {w_m: 100, w_l: 100, dtheta: 2 alpha, u: 10, T_l: 10}
  du_max: 20
  scaling: none
  target_factor: 1.0
switching:
  rule: paper

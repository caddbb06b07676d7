# The paper's benchmark (sec. 5, Fig. 3), from rest with the gear mid-gap.
name: paper_fig3
description: >
  w_ref = -100 rad/s from t = 0, +100 rad/s from t1 = 0.075 s; T_l = -9 N m from t2 = 0.2 s.
  Starts at rest with th_b = 0 (mid-gap). 0.4 s, to see the recovery after the load step.
duration: 0.4
initial:
  type: rest
reference:
  - {t: 0.0, value: -100.0}
  - {t: 0.075, value: 100.0}
load_torque:
  - {t: 0.0, value: 0.0}
  - {t: 0.2, value: -9.0}

# The paper's benchmark (sec. 5, Fig. 3), from steady state at -100 rad/s on the -alpha flank.
name: paper_fig3_steady
description: >
  As paper_fig3, but the drive starts in steady state at -100 rad/s resting on the -alpha
  flank, with the controllers' memory (u_{k-1}, integrator) holding the steady torque.
duration: 0.4
initial:
  type: steady
  speed: -100.0
  load_torque: 0.0
  flank: -1
reference:
  - {t: 0.0, value: -100.0}
  - {t: 0.075, value: 100.0}
load_torque:
  - {t: 0.0, value: 0.0}
  - {t: 0.2, value: -9.0}

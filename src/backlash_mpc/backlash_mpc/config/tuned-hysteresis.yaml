# paper-tuned plus hysteresis on e_l in the choice of the backlash controller (Fig. 2):
# in the gap the target flank changes from the one last used only when e_l has crossed
# the band (e_l > +h to brake, e_l <= -h to drive). A small overshoot at 100 rad/s with
# no load then brings the teeth back to the driving flank instead of sending the motor
# across the gap to the braking one just before the load step.
description: paper-tuned with hysteresis on e_l in the backlash flank choice
base: paper-tuned
switching:
  rule: hysteresis
  e_l_hysteresis: 2.0

# Default (DECISIONS.md): the paper's weights applied to variables scaled by their bounds,
# Q -> D^-1 Q D^-1 with D = diag(x_max), R -> R / du_max^2 (= R / 20^2), and the backlash
# target moved just past the flank, dtheta_ref = +-1.05 alpha, so that contact is reached
# with a small closing speed. Everything else as in paper-literal.
description: paper weights on bound-scaled variables, backlash target +-1.05 alpha
base: paper-literal
contact:
  scaling: bounds
backlash:
  scaling: bounds
  target_factor: 1.05

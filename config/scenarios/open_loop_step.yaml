# Open loop: a step of equal pressures from rest at home (the axial vibration of docs/model.md
# number 4, with the paper's viscosity: zeta = 0.46, about 19 % overshoot).
duration: 2.0
description: 30 kPa step on all chambers at t = 0.01 s
pressure:
  - {t: 0.0, value: [0.0, 0.0, 0.0]}
  - {t: 0.01, value: [30000.0, 30000.0, 30000.0]}

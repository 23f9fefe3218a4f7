# A stand-in for a real recording (docs/calibration.md, "A worked example"): the simulated arm is 20 % stiffer
# (E = 420 kPa) and less viscous (eta = 1200 Pa s) than Table 3's, so that `softarm calibrate` on its recording
# has something to find. Open loop: a bending step on chamber 1, then all three chambers.
duration: 0.2
description: calibration example (plant E = 420 kPa, eta = 1200 Pa s)
plant:
  arm.youngs_modulus: 420.0e+3
  arm.viscosity: 1200.0
pressure:
  - {t: 0.0, value: [0.0, 0.0, 0.0]}
  - {t: 0.01, value: [30000.0, 0.0, 0.0]}
  - {t: 0.1, value: [20000.0, 20000.0, 40000.0]}

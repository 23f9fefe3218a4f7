# Robustness of the paper's controller (docs/model.md, "The control law"): the set-point scenario with the
# controller's nominal model at Table 3's values while the simulated arm's E varies by ±20 %, its viscosity by
# ±30 % and its tip mass by ±25 % (uniform, 64 seeded samples; plant.arm.* changes the plant alone).
#   softarm sweep config/sweeps/robustness.yaml --out robustness.csv
#   softarm plot --sweep robustness.csv --out robustness.png
scenario: ../scenarios/setpoint.yaml
description: paper gains, plant E ±20 %, eta ±30 %, tip mass ±25 %
random:
  plant.arm.youngs_modulus: relative(20)
  plant.arm.viscosity: relative(30)
  plant.arm.tip_mass: relative(25)
samples: 64
seed: 2026

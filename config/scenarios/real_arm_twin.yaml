# The real-arm set-point scenario (real_arm_setpoint.yaml: emulated mocap 120 Hz, 0.1 mm / 0.05 deg, 5 ms; regulators
# 30 ms + 5 ms dead time; the hardware gains on feedback: measured) on an arm that is not the model's: the plant's
# stiffness +20 %, viscosity +50 %, tip mass +25 %, unknown to the controller. The twin (docs/model.md, "The twin")
# runs beside the loop, fits the stiffness and the tip mass and hands them to the controller in the holds.
# Run: softarm simulate config/scenarios/real_arm_twin.yaml --summary twin.json (one process), or the whole chain
# with the twin node: softarm bringup config/scenarios/real_arm_twin.yaml --record
# Add a fault to see it named, e.g. faults: [{t: 4.0, kind: leak, chamber: 2, fraction: 0.2}] (sim/faults.py).
duration: 10.0
description: set-point steps on a mismatched arm, the twin learning it (E +20 %, viscosity +50 %, tip mass +25 %)
gains: controller_hardware.yaml
overrides:
  regulator.time_constant: 0.03    # s
  regulator.dead_time: 0.005       # s
  sensor.rate: 120.0               # Hz
  sensor.position_noise: 1.0e-4    # m per axis
  sensor.orientation_noise: 8.7e-4 # rad per axis (0.05 deg)
  sensor.latency: 0.005            # s
  twin.enabled: true
plant: {arm.youngs_modulus: 420.0e+3, arm.viscosity: 2250.0, arm.tip_mass: 0.25}
controller: {}
hil: {emulator: true}             # bringup: the regulator emulator (regulator.* lag and dead time) behind the bridge
trajectory:
  type: setpoints
  start: home
  t0: 0.5
  blend: 0.3
  points:
    - {z: 0.18, hold: 2.5}
    - {z: 0.20, hold: 2.5}
    - {z: 0.19, hold: 2.5}

# Set-point positioning as on a real arm (docs/real-arm.md): the controller sees only what a real arm gives, a
# motion-capture pose stream (120 Hz, 0.1 mm and 0.05 deg of noise, 5 ms late) through the tip estimator, and drives
# regulators with a 30 ms lag and 5 ms of dead time; the hardware gain set (config/controller_hardware.yaml:
# feedback measured, the set-point's force ahead of the regulators). The same steps as setpoint.yaml.
# The regulator.* and sensor.* values are both the emulated arm's and the controller's model of it (what
# `softarm calibrate --regulator` and `softarm register` fit on hardware).
# Run: softarm simulate config/scenarios/real_arm_setpoint.yaml --csv real_arm.csv (one process), or the whole chain:
# softarm bringup config/scenarios/real_arm_setpoint.yaml --record (the regulator emulator behind the bridge)
duration: 8.0
description: set-point steps home -> 0.18 -> 0.20 -> 0.19 m from an emulated mocap stream through lagging regulators
gains: controller_hardware.yaml
overrides:
  regulator.time_constant: 0.03    # s
  regulator.dead_time: 0.005       # s
  sensor.rate: 120.0               # Hz
  sensor.position_noise: 1.0e-4    # m per axis
  sensor.orientation_noise: 8.7e-4 # rad per axis (0.05 deg)
  sensor.latency: 0.005            # s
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

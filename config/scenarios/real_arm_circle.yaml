# The circle of circle.yaml on the emulated real arm (issue 26, acceptance 4): a 120 Hz motion-capture stream with
# 0.1 mm and 0.05 deg noise and 5 ms latency through the tip estimator (controller.feedback: measured), and pressure
# regulators with tau = 30 ms and Td = 5 ms (docs/real-arm.md), under controller.mode: position3d with gains for
# that loop (docs/model.md, "3-D position control"): the feedforward taken ahead by the regulators' lag
# (lead + tau + Td), no lateral proportional gain (through the loop's delay it destabilises the lightly damped
# bending mode), a small lateral derivative and integral, the axial proportional and integral gains.
# Run: softarm simulate config/scenarios/real_arm_circle.yaml --csv real_arm_circle.csv
duration: 13.0
description: 3-D circle through an emulated mocap stream and lagging regulators (position3d)
gains: controller_hardware.yaml
overrides:
  controller.mode: position3d
  controller.position3d.kp: [0.0, 0.0, 0.5]
  controller.position3d.kd: [0.05, 0.05, 0.0]      # s
  controller.position3d.ki: [0.5, 0.5, 1.0]        # 1/s
  controller.position3d.lead: [0.05, 0.05, 0.035]  # s: 0.015 (bending) + tau + Td
  workspace.source: computed
  regulator.time_constant: 0.03    # s
  regulator.dead_time: 0.005       # s
  sensor.rate: 120.0               # Hz
  sensor.position_noise: 1.0e-4    # m per axis
  sensor.orientation_noise: 8.7e-4 # rad per axis (0.05 deg)
  sensor.latency: 0.005            # s
controller: {}
trajectory:
  type: circle
  start: home
  t0: 0.5
  move: 2.0
  center: [0.0, 0.0, 0.21]
  radius: 0.005
  period: 4.0
  cycles: 2
  blend: 1.0

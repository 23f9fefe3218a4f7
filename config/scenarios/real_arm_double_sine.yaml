# Tracking the paper's double sine (Fig. 10-12) as on a real arm (docs/real-arm.md): the emulated mocap stream and
# regulators and the hardware gain set of real_arm_setpoint.yaml. The set-point:
#   z_des = 0.2 + 0.0125 (sin(2 pi t/2 + 3 pi/2) + sin(2 pi t/3 + 3 pi/2))
# preceded by the positioning move from home to (0, 0, 0.175), the sine's lowest point. The sine's
# clock starts at the end of the move and is faded in over `fade` s (minimum-jerk weight) so the
# set-point stays C2; after the fade it is the paper's formula exactly (softarm_ros/trajectory).
duration: 14.5
description: double sine after a 2 s positioning move, from an emulated mocap stream through lagging regulators
gains: controller_hardware.yaml
overrides:
  regulator.time_constant: 0.03    # s
  regulator.dead_time: 0.005       # s
  sensor.rate: 120.0               # Hz
  sensor.position_noise: 1.0e-4    # m per axis
  sensor.orientation_noise: 8.7e-4 # rad per axis (0.05 deg)
  sensor.latency: 0.005            # s
controller: {}
trajectory:
  type: double_sine
  start: home
  t0: 0.5              # s, hold at home first
  move: 2.0            # s, home -> (0, 0, 0.175)
  fade: 1.0            # s, fade-in of the sine

# Tracking a double-frequency sine (paper Fig. 10-12):
#   z_des = 0.2 + 0.0125 (sin(2 pi t/2 + 3 pi/2) + sin(2 pi t/3 + 3 pi/2))
# preceded by the positioning move from home to (0, 0, 0.175), the sine's lowest point. The sine's
# clock starts at the end of the move and is faded in over `fade` s (minimum-jerk weight) so the
# set-point stays C2; after the fade it is the paper's formula exactly (softarm_ros/trajectory).
duration: 14.5
description: double sine after a 2 s positioning move (Fig. 10-12)
controller: {}
trajectory:
  type: double_sine
  start: home
  t0: 0.5              # s, hold at home first
  move: 2.0            # s, home -> (0, 0, 0.175)
  fade: 1.0            # s, fade-in of the sine

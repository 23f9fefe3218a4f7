# A circle in the horizontal plane (issue 26, acceptance 3): radius 5 mm about the axis at z = 0.21 m, period 4 s,
# two cycles, ideal sensing, under the 3-D position controller (controller.mode: position3d: inverse statics of the
# set-point fed forward, task-space PID through the tip Jacobian; docs/model.md, "3-D position control"). The tip
# moves from home to the circle's first point (5, 0, 210) mm (about (72, 39, 39) kPa) in 2 s, then the phase is
# faded in over 1 s, runs two cycles and is faded out (softarm_ros/trajectory, Circle). The set-points are clamped
# to the arm's computed workspace (workspace.source: computed; this circle is inside it: the lateral reach at
# 210 mm is 11.2-13.1 mm).
# Run: softarm simulate config/scenarios/circle.yaml --csv circle.csv
duration: 13.0
description: 3-D circle, radius 5 mm at z = 0.21 m, period 4 s, two cycles (position3d)
overrides:
  controller.mode: position3d
  workspace.source: computed
controller: {}
trajectory:
  type: circle
  start: home
  t0: 0.5              # s, hold at home first
  move: 2.0            # s, home -> the circle's first point
  center: [0.0, 0.0, 0.21]
  radius: 0.005        # m
  axis: [0.0, 0.0, 1.0]
  period: 4.0          # s
  cycles: 2
  blend: 1.0           # s, the phase's rate faded in (and out) from rest

# 3-D set-point steps (issue 26, acceptance 3): the tip is placed off the axis and moved between held points in x,
# y and z under the 3-D position controller (controller.mode: position3d; docs/model.md, "3-D position control").
# Each step is a 0.3 s minimum-jerk blend; x and y default to the axis.
# Run: softarm simulate config/scenarios/waypoints3d.yaml --csv waypoints3d.csv
duration: 10.5
description: 3-D set-point steps off the axis (position3d)
overrides:
  controller.mode: position3d
  workspace.source: computed
controller: {}
trajectory:
  type: setpoints
  start: home
  t0: 0.5
  blend: 0.3
  points:
    - {x: 0.003, y: -0.002, z: 0.195, hold: 2.5}
    - {x: -0.004, y: 0.003, z: 0.205, hold: 2.5}
    - {x: 0.005, z: 0.21, hold: 2.5}
    - {z: 0.20, hold: 2.5}

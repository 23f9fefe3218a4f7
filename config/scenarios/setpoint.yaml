# Set-point positioning (paper Fig. 7-9): the tip steps between held heights along +z.
# The paper's arm (config/arm.yaml) and gains (config/controller.yaml), n_L from the plant, equal
# pressures (eq. 27). Each step is a 0.3 s minimum-jerk blend so that the set-point's velocity and
# acceleration (fed forward by eq. 20) are continuous; use `blend: 0` for the paper's raw steps.
# Run: softarm simulate config/scenarios/setpoint.yaml --csv setpoint.csv
duration: 8.0
description: set-point steps home -> 0.18 -> 0.20 -> 0.19 m (Fig. 7-9)
controller: {}
trajectory:
  type: setpoints
  start: home          # the arm's initial tip position (zero pressure, z = 0.17203 m)
  t0: 0.5              # s, first step
  blend: 0.3           # s, quintic (minimum-jerk) blend of each step
  points:
    - {z: 0.18, hold: 2.5}
    - {z: 0.20, hold: 2.5}
    - {z: 0.19, hold: 2.5}

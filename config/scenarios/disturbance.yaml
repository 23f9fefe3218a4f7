# Disturbance rejection (paper Fig. 13-15): holding z_des = 0.2 m, a 20 N pull along the tip axis
# applied 5 cm off-centre between chambers 2 and 3 (body offset (0.05, 0, 0)): body force (0, 0, 20) N
# and moment (0.05, 0, 0) x (0, 0, 20) = (0, -1, 0) N m, from t = 5 s for 0.5 s.
# Why 0.2 m: a 20 N pull needs the mean pressure to fall by 21.2 kPa; at home (about 0 Pa) there is
# no room below, at 0.2 m (about 36.6 kPa per chamber) there is (docs/model.md).
# Orientation hold (F_z and the tip moment through the 3x3 chamber map) resists the couple as the
# paper's Fig. 15 shows: chamber 1 up, 2 and 3 down. `--set controller.allocation=equal` for eq. 27.
duration: 7.0
description: 20 N / 1 N m tip pulse at 5 s while holding z = 0.2 m (Fig. 13-15)
controller:
  allocation: orientation_hold
trajectory:
  type: setpoints
  start: home
  t0: 0.5
  blend: 1.0
  points:
    - {z: 0.2, hold: 6.5}
disturbance:
  - {t: 5.0, duration: 0.5, force: [0.0, 0.0, 20.0], moment: [0.0, -1.0, 0.0], frame: body}

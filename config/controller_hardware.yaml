# The hardware gain set: the controller for a real arm (docs/real-arm.md), fed a motion-capture pose stream through
# the tip estimator (estimator.*, config/controller.yaml) and driving regulators with a lag and a dead time. Only the
# keys below change; a scenario names it with `gains: controller_hardware.yaml`; its controller section, its
# overrides and --set win. docs/model.md, "Control from a measured pose", gives the argument and the margins;
# test/test_real_arm.py checks them.
#
# Why not the paper's law as it stands: with n_L from the tip (the plant's state, or the estimate from the pose) the
# law cancels the arm's stiffness EA/L0 = 1235 N/m and the loop is a double integrator held by its gains alone.
# Through regulators with tau = 30 ms and Td = 5 ms the cancelled stiffness comes back late: a negative damping of
# about (EA/L0)(tau + Td) = 43 N s/m against the rod's own 3 eta A/L0 = 16 N s/m. Here n_L is the model's at the
# set-point, Td ahead, the lag inverted (force_source: setpoint; control/feedforward.py): the arm keeps its
# stiffness, the feedforward carries the motion, and the law's feedback m_t a is a PID on the tip error
#   F = m_t/c2 [(K c2 + c1) e' + (K c1 + c3) e + K c3 int(e)],  K = k1 + k2 (printed saturation, |sigma| < phi):
# D = 4 N s/m, P = 617 N/m, I = 4200 N/(m s) with the values below: an integral that removes a 10 % stiffness error
# in about EA/L0 / I = 0.3 s. Linearised with the tip mass and the rod's axial stiffness and damping, the lag, the dead
# time and half a sensor period (the latency is predicted out: control/margins.py, python-control), it crosses over
# at 3.5 rad/s with a phase margin of 94 deg, a gain margin of 19 dB and a delay margin of 0.48 s; the paper's law on
# the estimate with the realtime gains keeps 3.4 dB (docs/model.md, "Control from a measured pose"). The sliding
# surface's own weights (c1 = 6, c2 = 1 s, c3 = 1500 1/s) are what realise that PID through eq. 19-20: the law is
# not in sliding mode on hardware, its reaching gain is low.
/**:
  ros__parameters:
    controller:
      feedback: measured
      force_source: setpoint
      k1: 7.0
      k2: 7.0
      c1: 6.0
      c2: 1.0            # s
      c3: 1500.0         # 1/s
      rate: 250.0        # Hz: twice a 120 Hz capture's rate; the regulators cannot follow faster
      max_loop_delay: 0.0
    estimator:
      # beyond hold_after (a dropout) the tip is held where the model put it: extrapolating the noisy velocity of a
      # 120 Hz, 0.1 mm capture over a 100 ms dropout rises the error by 0.42 mm, holding the position by 0.12 mm
      # (softarm bench --case real_arm, docs/validation.md)
      hold_extrapolation: position

# One set-point step through the software hardware-in-the-loop path (issue 6): controller -> regulator
# bridge -> serial line -> `softarm regulator-emulator` (first-order lag tau = 40 ms) -> measured pressures
# -> simulator (simulator.input: pressure_measured), each node its own process on the wall clock.
#
# The HIL gain set. The paper's gains (config/controller.yaml: k1 = k2 = 500) assume ideal actuation: with
# eq. 20's n_L feedback the loop crosses over at ~170 rad/s with a 18 deg phase margin through the 40 ms lag
# alone, so any transport delay above ~3 ms destabilises it (one process, no DDS: 5 ms of delay already gives
# a ~5 mm limit cycle). The graph's loop delay here is tens of ms (DDS hops, bridge cycle, pty; p99 up to ~0.5 s
# on the loaded 2-core machine). Linearised (tip mass + rod axial stiffness EA/L0 and damping 3 eta A/L0, lag
# e^{-sT}/(tau s + 1) on the chamber force), the loop with k1 = k2 = 20 crosses over at 2.0-10.7 rad/s for a
# delay T of 0-150 ms, with a phase margin >= 80 deg and a gain margin >= 9 dB: a bandwidth the lag and the delay
# leave room for (docs/hil.md). c1 = 5, c2 = 0.1 s as the paper; c3 = 0.5/s (paper 1/s): the tip trails a
# step of size D by T_lag ~ 1/w_c + tau + T ~ 0.3 s, the integral keeps D T_lag and leaves an overshoot of about
# (c3/c1) D T_lag that decays at c3/c1; with c3 = 1 that is ~0.5 mm of the 1 mm budget for an 8 mm step, 0.25 here.
# The plant and the controller step at solver.dt = 10 ms, the bridge's 100 Hz regulator cycle (faster states would
# only be held by the regulators, and 1 kHz in six Python processes saturates two cores); in one process the 10 ms
# step changes the lagged, delayed step response by < 0.02 mm (crossover <= 11 rad/s).
duration: 4.5
overrides:
  solver.dt: 0.01      # s
description: one set-point step for the software HIL loop (lag- and delay-tolerant gains)
controller:
  k1: 20.0
  k2: 20.0
  c3: 0.5
trajectory:
  type: setpoints
  start: home          # zero pressure, z = 0.17203 m
  t0: 1.0              # s: a loaded machine may take ~2 s to connect the graph (the simulator waits ~half)
  blend: 0.3           # s, quintic blend
  points:
    - {z: 0.18, hold: 1000.0}

# One set-point step through the software hardware-in-the-loop path (issue 6): controller -> regulator
# bridge -> serial line -> `softarm regulator-emulator` (first-order lag tau = 40 ms) -> measured pressures
# -> simulator (simulator.input: pressure_measured), each node its own process on the wall clock.
#
# The HIL gain set. The paper's gains (config/controller.yaml: k1 = k2 = 500) assume ideal actuation: with
# eq. 20's n_L feedback the loop crosses over at ~170 rad/s with a 18 deg phase margin through the 40 ms lag
# alone, so any transport delay above ~3 ms destabilises it (one process, no DDS: 5 ms of delay already gives
# a 3.6 mm limit cycle). The graph's loop delay here is tens of ms (DDS hops, bridge cycle, pty; p99 ~85 ms on
# the loaded 2-core machine). Linearised (tip mass + rod axial stiffness EA/L0 and damping 3 eta A/L0, lag
# e^{-sT}/(tau s + 1) on the chamber force), the return ratio broken at the actuator has, with k1 = k2 = 20 and
# the paper's surface (c1, c2, c3), its crossover at 2.8-10.7 rad/s for a delay T of 0-100 ms, phase margin
# >= 80 deg and gain margin >= 9 dB there: a bandwidth the lag and delay leave room for (README, HIL section).
# The surface c1 = 5, c2 = 0.1 s, c3 = 1/s is kept: a larger c3 speeds the integral but overshoots more here.
# The plant and the controller step at solver.dt = 5 ms (200 Hz, twice the bridge's 100 Hz regulator cycle:
# faster states would only be held by the regulators' cycle, and 1 kHz in five Python processes saturates two
# cores); one process, the 5 ms step changes the lagged, delayed step response by < 0.01 mm.
duration: 4.0
overrides:
  solver.dt: 0.005     # s
description: one set-point step for the software HIL loop (lag- and delay-tolerant gains)
controller:
  k1: 20.0
  k2: 20.0
trajectory:
  type: setpoints
  start: home          # zero pressure, z = 0.17203 m
  t0: 0.3              # s
  blend: 0.3           # s, quintic blend
  points:
    - {z: 0.18, hold: 1000.0}

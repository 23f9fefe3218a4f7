# The realtime gain set: what `softarm bringup` runs in realtime mode (--gains auto) instead of the paper's gains
# (config/controller.yaml, which stay the default where the loop is synchronous: lockstep, one process). Only the
# keys below change; a scenario's own controller section, its overrides and --set win.
#
# Why: in realtime mode a period whose command comes late or not at all runs on the previous command, an extra
# loop delay of one period or more. Linearised (docs/graph.md, "The loop"; n_L fed back, eq. 20, so the tip
# error obeys e'' = a - a_des) the paper's gains (k1 = k2 = 500) cross over at 1051 rad/s with an 87 deg phase
# margin: a loop delay of 1.5 ms takes all of it, 0.45 ms leaves 30 deg. On two shared cores the graph misses
# periods in bursts (a kick of up to 45 mm in a hold, issue 11). With k1 = k2 = 20 and c3 = 0.5/s (the software
# HIL scenario's set, config/scenarios/hil_setpoint.yaml) the loop crosses over at 92.5 rad/s with 76 deg: a
# delay of 8.3 ms still leaves 30 deg. c1 = 5 and c2 = 0.1 s stay the paper's; the closed loop's fast poles
# are then near -40 and -50 1/s (settled in ~0.1 s after each 0.3 s blend), its slow (integral) pole at -0.1 1/s.
/**:
  ros__parameters:
    controller:
      k1: 20.0
      k2: 20.0
      c3: 0.5            # 1/s
      max_loop_delay: 0.0  # s; 0: derived from these gains (8.3 ms at 1 kHz)

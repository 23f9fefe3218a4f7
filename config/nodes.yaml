# Defaults of the ROS nodes' own parameters (softarm_ros/nodes/, issue 4). Every value is validated
# against softarm_ros/config.py SPECS; scenario files and `--ros-args -p` override them.
/**:
  ros__parameters:
    simulator:
      mode: realtime            # realtime | fast | lockstep
      rate_factor: 1.0          # sim s per wall s (realtime mode)
      input: pressure_cmd       # pressure_cmd | pressure_measured (from the regulator bridge)
      command_timeout: 0.5      # s of sim time the last command is held, then the chambers vent to zero
      lockstep_timeout: 2.0     # s of wall time a lockstep step waits for its command
      answer_wait: 0.001        # s of wall time a realtime step may wait past its due time for the answer to
                                # the state before it (0: never; docs/graph.md, "Realtime pacing")
      initial_pressure: [0.0, 0.0, 0.0]   # Pa gauge
      max_pressure: 100000.0    # Pa gauge; commands above are rejected (over-limit)
      duration: 0.0             # s of sim time, then the simulator exits; 0 = until stopped
      backbone_every: 10        # steps between backbone messages
      diagnostics_period: 0.1   # s of sim time between /diagnostics messages
      wait_for_command: true    # hold S_0 until the first command arrives (the controller is up), then start
      wait_for_subscriber: ""   # node that must be subscribed (all matched) to the simulator topics it takes before the start
      scenario: ""              # scenario file: its disturbance schedule is applied (topic adds to it)
      priority: 0               # SCHED_FIFO priority where permitted (realtime/lockstep mode); 0 = normal scheduling
      # disturbance messages beyond these are rejected and counted (the paper's pulse is 20 N / 1 N m)
      max_disturbance_force: 100.0   # N
      max_disturbance_moment: 10.0   # N m
      max_loop_delay: 0.0       # s the controller's gains tolerate (bringup derives it); 0 = no delay check
      command_period: 0.0       # s between new commands by design (a controller on measured feedback, at
                                # controller.rate; bringup derives it); 0 = a command every step
      status_file: ""           # JSON final status for bringup; empty = none
      command_sources: ""       # nodes whose commands on the input are taken (bringup: controller); empty = any publisher
      run_id: ""                # the run this simulator belongs to (bringup draws one): its controller's must match
    controller_node:
      sync: latest              # latest | exact (lockstep: wait for the set-point of the state's time)
      wait_for_subscriber: ""   # node that must be subscribed (all matched) to the commands before the first one
      priority: 0               # SCHED_FIFO priority where permitted; 0 = normal scheduling
      status_file: ""           # JSON final status for bringup; empty = none
      run_id: ""                # the run this controller belongs to (bringup draws one), said in its /diagnostics
    twin_node:
      save_path: twin_parameters.yaml   # the ~/save service's parameter file (the fitted arm)
      priority: 0               # SCHED_FIFO priority where permitted ; 0 = normal scheduling
      status_file: ""           # JSON summary at shutdown for bringup; empty = none
    trajectory_node:
      scenario: ""              # scenario file whose trajectory section is published
      section: ""               # inline YAML trajectory section when no scenario is given; empty: hold home
      rate: 1000.0              # Hz without sim time; with /clock one set-point per tick
      wait_for_subscriber: ""   # node that must be subscribed (all matched) to the set-point before the first one
      priority: 0               # SCHED_FIFO priority where permitted; 0 = normal scheduling
    bag:                        # reading recordings (softarm info, bag repair, plot, compare, replay): docs/recordings.md
      max_chunk_bytes: 33554432           # 32 MiB decompressed per chunk (ros2 bag writes 768 KiB chunks, this package 1 MiB)
      max_decompressed_bytes: 4294967296  # 4 GiB decompressed in all, per pass through the file

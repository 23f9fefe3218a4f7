# The PID sliding-mode tip controller (paper section 3, eq. 18-21 and 27; docs/model.md
# "The control law in one frame"), as ROS 2 parameters. SI units; pressures are gauge, in Pa.
# The controller's model (tip mass, gravity, chamber areas and offsets, stiffness for the n_L
# estimate) is the nominal arm of config/arm.yaml. Every value is validated (softarm_ros/config.py).
/**:
  ros__parameters:
    controller:
      # extension: the paper's law on the tip height (eq. 18-27, equal pressures); position3d: the 3-D tip, by the
      # inverse statics of the set-point fed forward and a task-space PID through the tip Jacobian dr/dP
      # (docs/model.md, "3-D position control")
      mode: extension
      position3d:
        # per base axis x, y, z: the lateral axes see the slow bending mode (about 8 rad/s with the printed tip
        # inertia, lightly damped), z the axial one (72 rad/s, number 4)
        kp: [2.0, 2.0, 2.0]        # static loop gains
        kd: [0.15, 0.15, 0.3]      # s
        ki: [8.0, 8.0, 8.0]        # 1/s
        # feedforward at r_des + lead v_des + lead2 a_des: the lag of each mode (lead2 ~ 1/omega_n^2)
        lead: [0.015, 0.015, 0.0]      # s
        lead2: [0.016, 0.016, 0.0002]  # s^2
        model_period: 0.05     # s, exact inverse statics of the set-point (chord Newton from the last)
        jacobian_period: 0.5   # s, the tip Jacobian dr/dP refreshed
      # sliding surface sigma = c1 e1 + c2 e2 + c3 int(e1) dt (eq. 19), the paper's gains (section 5.2)
      c1: 5.0
      c2: 0.1            # s
      c3: 1.0            # 1/s
      # reaching law sigma_dot = -k1 sigma - k2 sat(sigma/phi) (eq. 23)
      k1: 500.0
      k2: 500.0
      phi: 10.0
      # "printed": eq. 21 as printed (returns sigma itself inside |sigma| < phi, sgn beyond);
      # "clip": the usual clip(sigma/phi, -1, 1)
      saturation: printed
      rate: 1000.0       # Hz, the controller's own update rate (held between updates)
      # limits applied to every command; the integral is frozen while the axial force is saturated
      p_min: 0.0         # Pa
      p_max: 100000.0    # Pa (1 bar)
      slew_rate: 1.0e+7  # Pa/s per chamber (10 kPa per ms)
      # "equal": the paper's equal pressures (eq. 27); "orientation_hold": F_z and the tip moment
      # (M_x, M_y) allocated together through the 3x3 chamber map, holding the tip axis along +z
      allocation: equal
      # where the tip internal force n_L comes from: "plant" (the simulated state, as the paper),
      # "estimate" (Kelvin-Voigt axial estimate from the measured tip pose and velocity) or "setpoint" (the same
      # estimate at the set-point, taken ahead by the regulators' dead time and lag: regulator.*, the controller's
      # model of them; docs/model.md, "Control from a measured pose")
      force_source: plant
      # what the law is fed: "state" (the tip pose, twist and wrench of the simulated state, as the paper) or
      # "measured" (the tip estimated from a motion-capture pose stream, estimator.*: what a real arm gives)
      feedback: state
      # orientation hold: commanded tip angular acceleration -kp_theta theta - kd_theta omega
      kp_theta: 400.0    # 1/s^2
      kd_theta: 40.0     # 1/s
      # how the axial chamber force F_z is taken from the commanded tip force F_p (eq. 20, 27):
      # "base_z": F_z = F_p,z / (R_L e3)_z, so the tip height follows the law whatever the tilt
      #           (extension mode controls z; lateral errors, which no axial force can correct, are
      #           kept out of the pressures);
      # "tip_axis": F_z = (R_L^T F_p)_z as docs/model.md writes it (identical while the tip is straight,
      #           but a tilted tip then projects the lateral errors into the pressures)
      projection: base_z
      # loop delay these gains tolerate (s); 0: derived from the gains, the delay margin of the linearised
      # loop down to 30 deg of phase margin less half a period (docs/graph.md, "The loop"): the paper's gains
      # cross over at 1051 rad/s with 87 deg, so about 0.45 ms at 1 kHz. Above it the loop check warns.
      max_loop_delay: 0.0
    # The tip estimator of a measured pose stream (softarm_ros/control/tip_estimator.py; docs/model.md, "The tip
    # estimator"): a Kalman filter per axis at each pose's stamp, predicted to the control instant.
    estimator:
      process_noise: 1.0             # m s^-5/2: sqrt of the white jerk's spectral density
      angular_process_noise: 0.5     # rad s^-3/2: sqrt of the white angular acceleration's spectral density
      position_noise: 0.0            # m; 0: the sensor's (sensor.position_noise)
      orientation_noise: 0.0         # rad; 0: the sensor's (sensor.orientation_noise)
      gate: 0.9999                   # chi-square gate, 3 dof: a sample beyond its quantile (21.1) is an outlier
      outlier_restart: 3             # outliers in a row: the motion left the model (a violent move, a recovery
                                     # after a vent), so the track restarts from the newest pose
      hold_after: 0.025              # s (3 periods at 120 Hz): HOLD
      max_horizon: 0.25              # s: STALE beyond it (the law degrades: fed the set-point, the integral held)
      vent_after: 2.0                # s stale: the controller vents (zero command; the node stops commanding and
                                     # the bridge's watchdog vents the regulators)
      # beyond hold_after the prediction carries on with the "acceleration" (the model; its noisy acceleration
      # grows as h^2/2), the "velocity" (acceleration 0) or holds the "position" (docs/model.md, "The tip estimator")
      hold_extrapolation: velocity
      initial_velocity: 0.1          # m/s
      initial_acceleration: 1.0      # m/s^2
      initial_angular_velocity: 1.0  # rad/s
    # The live digital twin (softarm_ros/twin; docs/model.md, "The twin"): the arm's reduced model on the measured
    # pressures beside the arm, its stiffness, viscosity and tip mass fitted while it runs, its faults named.
    twin:
      enabled: false
      adapt: true                # the controller's model takes the fitted stiffness and tip mass once determined
      forgetting: 0.995          # per capture pose: a memory of about 200 poses (1.7 s at 120 Hz)
      window: 0.1                # s: residuals averaged over it
      threshold: 6.0             # standard errors of the window's mean (the sensor's and the fit's own noise)
      update_period: 0.1         # s between two hand-overs of the fitted parameters to the controller
      max_change: 0.02           # relative change of a parameter per hand-over at most (bumpless: 20 % in 1 s)
      stiffness_prior: 0.3       # relative std before any data
      viscosity_prior: 0.5
      tip_mass_prior: 0.5
    # The reachable tip workspace (base frame); set-points outside are clamped to it, counted and warned about
    # (trajectory and controller nodes, the one-process runner; docs/graph.md, "Workspace"). The paper's arm
    # reaches z = 0.1720 m at zero pressure (the lowest without a pull: p_min = 0) and 0.2483 m with 100 kPa in
    # every chamber; 100 kPa in one or two chambers bends the tip 14-16 mm off the axis.
    workspace:
      z_min: 0.165       # m
      z_max: 0.25        # m
      radius: 0.02       # m
      # box: the three limits above only; computed: also the reachable set of the pressure cube [p_min, p_max]^3
      # (softarm workspace; sampled on resolution^3 static solves, cached per arm in ~/.cache/softarm_ros)
      source: box
      resolution: 13

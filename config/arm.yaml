# The pneumatic soft arm of the paper (Table 3) and the solver defaults, as ROS 2 parameters
# shared by every node. SI units throughout; pressures are gauge, in Pa.
# Every value is validated on load (type, finite, range): see softarm_ros/config.py.
/**:
  ros__parameters:
    arm:
      length: 0.17                       # L0, m
      area: 0.6e-3                       # A, m^2
      second_moment: [3.0e-6, 3.0e-6, 6.0e-6]   # J = diag(I11, I22, I33), m^4
      youngs_modulus: 350.0e+3           # E, Pa
      poisson_ratio: 0.48                # nu; G = E / (2 (1 + nu)) = 118.24 kPa
      density: 1100.0                    # rho, kg/m^3
      viscosity: 1500.0                  # eta (shear viscosity), Pa s   (eq. 12)
      chamber_radius: 0.01               # m; A_i = pi r^2 = 3.1416e-4 m^2; 0 = a plain rod
      chamber_offset: 0.03               # d, m (eq. 10)
      tip_mass: 0.2                      # m_t, kg
      # J_t, kg m^2, body frame. The printed value (Table 3) is kept because the paper's runs
      # used it, but it means a 0.7 m radius of gyration for 0.2 kg, which no real end
      # effector has (g m^2 would give 1e-4 kg m^2); it slows the arm's bending response.
      tip_inertia: [0.1, 0.1, 0.2]
      gravity: [0.0, 0.0, 9.81]          # G, m/s^2, base frame: the arm hangs along +z (paper)
    solver:
      n_nodes: 20        # N, spatial steps; the backbone has N + 1 nodes (s = 0 .. L0)
      dt: 0.001          # time step, s
      alpha: -0.2        # BDF-alpha (eq. 28), in [-0.5, 0]: -0.5 trapezoidal, 0 BDF2
      tolerance: 1.0e-8  # shooting residual norm (N and N m) at which a step has converged
      max_iterations: 30 # Newton iterations per solve before the retry with sub-steps
      shooting: auto     # auto: single shooting, multiple shooting when that fails (lambda*L > 8) or cannot
                         # work (lambda*L > 20, docs/model.md "Conditioning"); multiple: always multiple shooting
      startup_steps: 4   # after the initial condition, steps taken in dt/4 sub-steps, the first implicit
                         # Euler (an input jump at t = 0+ breaks BDF-alpha's rest history); 0: plain eq. 28
      startup_jump: 2000.0 # Pa; a held pressure that changes by more is a jump (restart); smaller changes (a
                         # controller's command held for a period) are taken plainly (docs/model.md)
    regulator:           # the chambers' regulators (docs/model.md, "The regulators and the sensor"); 0 = ideal
      time_constant: 0.0 # tau, s: dp/dt = (p_cmd(t - Td) - p) / tau
      dead_time: 0.0     # Td, s, rounded to whole solver steps
      noise: 0.0         # Pa, std of the white noise on the measured pressures
      resolution: 0.0    # Pa, quantisation of the applied pressures
      seed: 0            # of the measurement noise
    sensor:              # the emulated motion capture (docs/model.md, "The regulators and the sensor")
      rate: 0.0          # Hz; 0 = a sample every step
      position_noise: 0.0     # m, std per axis
      orientation_noise: 0.0  # rad, std per axis of the error's rotation vector
      latency: 0.0       # s: a pose true at t arrives at t + latency, stamped t
      seed: 0            # of the noise
      world_to_base: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # the base in the capture frame: x, y, z, qx, qy, qz, qw
      marker_offset: [0.0, 0.0, 0.0]  # m, the rigid body's origin in the tip section's frame
      frame_id: mocap    # the capture frame's name
    simulate:
      wall_time_warning: 600.0  # s; `softarm simulate` warns (with its estimate) when a run will take longer

# "A peer's cantilever" (docs/model.md): the same method (BDF-alpha + shooting) published as C++ for a
# steel rod; used to compare speed. L = 0.5 m, radius 1 mm, E = 200 GPa, G = 80 GPa (nu = 0.25),
# rho = 8000 kg/m^3, gravity 9.81 m/s^2 along -x, N = 40, dt = 2 ms, alpha = -0.2, no damping,
# no pressure chambers. Initial condition: the static shape under a 20 g tip weight, removed at t = 0+;
# simulate 25 s (softarm bench --case cantilever).
/**:
  ros__parameters:
    arm:
      length: 0.5
      area: 3.14159265358979e-6            # pi r^2
      second_moment: [7.85398163397448e-13, 7.85398163397448e-13, 1.5707963267949e-12]  # pi r^4 / 4, / 2
      youngs_modulus: 200.0e+9
      poisson_ratio: 0.25
      density: 8000.0
      viscosity: 0.0
      chamber_radius: 0.0
      chamber_offset: 0.0
      tip_mass: 0.0
      tip_inertia: [0.0, 0.0, 0.0]
      gravity: [-9.81, 0.0, 0.0]
    solver:
      n_nodes: 40
      dt: 0.002
      alpha: -0.2
      tolerance: 1.0e-10
      max_iterations: 30
    bench:
      tip_weight: 0.02                      # kg, removed at t = 0+
      duration: 25.0                        # s
      # The peer's C++ build, measured beside this engine (docs/benchmarks.md, "The peer's cantilever figures"):
      peer_rtf_plain: 32.0                  # its real-time factor at N = 40, dt = 2 ms, plain build
      peer_rtf_over_optimised: 63.5         # the same, its optimised build
      peer_static_error_n40: 0.6145e-3      # m: its static tip at N = 40 off the converged one (first order)

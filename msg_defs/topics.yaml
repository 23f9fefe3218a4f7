# The topic contract: the one source of truth for every topic softarm_ros publishes or subscribes.
# Read by the nodes, the one-process runner, the recorder, replay and the tests (softarm_ros/contract.py).
# Names are defaults (remappable as usual). QoS: reliability reliable|best_effort, history keep_last|keep_all,
# durability volatile|transient_local. Units SI; pressures Pa gauge.
frames:
  base: softarm_base
  tip: softarm_tip
topics:
  tip_pose:
    name: /softarm/tip_pose
    type: geometry_msgs/msg/PoseStamped
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: m (position), unit quaternion x y z w (orientation of the tip section)
    frame: softarm_base
    description: tip position r(L) and orientation R(L)
  tip_twist:
    name: /softarm/tip_twist
    type: geometry_msgs/msg/TwistStamped
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: m/s (linear R q), rad/s (angular R omega)
    frame: softarm_base
    description: tip velocity, both vectors in the base frame
  tip_wrench:
    name: /softarm/tip_wrench
    type: geometry_msgs/msg/WrenchStamped
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: N (force), N m (torque)
    frame: softarm_base
    description: internal wrench at the tip n(L), m(L) (the rod pulling on the tip mass), base frame
  backbone:
    name: /softarm/backbone
    type: geometry_msgs/msg/PoseArray
    qos: {reliability: reliable, history: keep_last, depth: 5, durability: volatile}
    units: m, unit quaternions
    frame: softarm_base
    description: N + 1 section poses from base to tip
  markers:
    name: /softarm/markers
    type: visualization_msgs/msg/MarkerArray
    qos: {reliability: reliable, history: keep_last, depth: 5, durability: volatile}
    units: m; colours RGBA in [0, 1] (chamber sectors blue at 0 Pa to red at the simulator's max_pressure)
    frame: softarm_base
    description: the arm for RViz/Foxglove at the backbone's rate (namespaces backbone, sections, setpoint, tip_frame; a DELETEALL first)
  pressure_cmd:
    name: /softarm/pressure_cmd
    type: std_msgs/msg/Float64MultiArray
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: Pa (gauge), 3 values, layout dimension labelled "chamber"
    frame: ""
    description: commanded chamber pressures P1, P2, P3
  pressure_measured:
    name: /softarm/pressure_measured
    type: std_msgs/msg/Float64MultiArray
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: Pa (gauge), 3 values, layout dimension labelled "chamber"
    frame: ""
    description: chamber pressures measured by the regulators (bridge) or the emulator
  mocap_pose:
    name: /softarm/mocap/pose
    # best effort, as capture drivers publish (vrpn_mocap: sensor-data QoS): a best-effort subscription matches a
    # reliable publisher too (mocap4r2's), a reliable one would not match a best-effort driver (docs/real-arm.md)
    type: geometry_msgs/msg/PoseStamped
    qos: {reliability: best_effort, history: keep_last, depth: 10, durability: volatile}
    units: m (position), unit quaternion x y z w (orientation of the marker)
    frame: mocap
    description: >-
      the tip's marker pose in the capture frame (sensor.frame_id), stamped with the time it was true: the emulated
      motion capture's at sensor.rate, or a capture driver's remapped here; the controller's input on
      controller.feedback measured (docs/model.md, "The regulators and the sensor"; docs/real-arm.md)
  tip_estimate:
    name: /softarm/tip_estimate
    type: geometry_msgs/msg/PoseStamped
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: m (position), unit quaternion x y z w (orientation of the tip section)
    frame: softarm_base
    description: >-
      controller.feedback measured: the tip pose the controller estimated from the pose stream at each update,
      predicted to the control instant it is stamped with (docs/model.md, "The tip estimator")
  tip_estimate_twist:
    name: /softarm/tip_estimate_twist
    type: geometry_msgs/msg/TwistStamped
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: m/s (linear), rad/s (angular)
    frame: softarm_base
    description: >-
      controller.feedback measured: the tip velocity and angular velocity estimated at each update, both in the
      base frame, stamped with the control instant
  setpoint:
    name: /softarm/setpoint
    type: trajectory_msgs/msg/MultiDOFJointTrajectory
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: m, m/s, m/s^2 (one point; transforms[0], velocities[0], accelerations[0])
    frame: softarm_base
    description: desired tip position, velocity and acceleration
  disturbance:
    name: /softarm/disturbance
    type: geometry_msgs/msg/WrenchStamped
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: N, N m
    frame: softarm_base
    description: external tip wrench; header.frame_id softarm_base (base frame) or softarm_tip (body frame)
  controller_state:
    name: /softarm/controller_state
    type: std_msgs/msg/Float64MultiArray
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: SI; layout labels name each value
    frame: ""
    description: controller internals for plotting (sigma, e1, e2, F_z, saturation flags), labelled in the layout
  clock:
    name: /clock
    type: rosgraph_msgs/msg/Clock
    qos: {reliability: best_effort, history: keep_last, depth: 1, durability: volatile}
    units: s
    frame: ""
    description: simulation time published by the simulator
  twin_residual:
    name: /softarm/twin/residual
    type: std_msgs/msg/Float64MultiArray
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: SI (t s, forces N, lateral m, youngs_modulus Pa, tip_mass kg); layout labels name each value
    frame: softarm_base
    description: >-
      the twin's residual at each capture pose it modelled (the measured pose against the reduced model on the
      measured pressures, docs/model.md "The twin"): t, the axial force residual and its std, the lateral residual
      (x, y) and its std, the fitted E and tip mass, the number of faults named
  twin_parameters:
    name: /softarm/twin/parameters
    type: std_msgs/msg/Float64MultiArray
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: SI (t s, youngs_modulus Pa, tip_mass kg); layout labels name each value
    frame: ""
    description: >-
      the arm the twin hands to the controller (twin.adapt): once its fit is determined, in a hold, every
      twin.update_period, each value at most twin.max_change from the last one sent; the controller's model takes
      it bumplessly (docs/model.md "The twin")
  diagnostics:
    name: /diagnostics
    type: diagnostic_msgs/msg/DiagnosticArray
    qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
    units: see each key
    frame: ""
    description: solver iterations, residual, step time, real-time factor, rejected inputs; bridge link state
  estop:
    name: /softarm/estop
    type: std_msgs/msg/Bool
    qos: {reliability: reliable, history: keep_last, depth: 1, durability: transient_local}
    units: "true = emergency stop asserted"
    frame: ""
    description: >-
      latched emergency stop, honoured by every node that commands or simulates pressure (docs/graph.md, Estop):
      the regulator bridge vents and refuses commands while asserted, until its reset service; the controller
      commands zero pressure and holds its integral; the simulator vents the chambers (applies zero pressure);
      publishing false releases it and the controller and simulator resume

"""ROS 2 nodes: thin wrappers over the library (simulator, controller, trajectory, recorder, replay, bridge)."""

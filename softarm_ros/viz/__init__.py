"""Drawing the arm: RViz/Foxglove markers from the engine's state, and matplotlib shape figures (no ROS)."""

from .markers import DEFAULT_PRESSURE_SCALE, ArmGeometry, Marker, arm_markers, pressure_color

__all__ = ["DEFAULT_PRESSURE_SCALE", "ArmGeometry", "Marker", "arm_markers", "pressure_color"]

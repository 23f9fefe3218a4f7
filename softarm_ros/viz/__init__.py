"""Drawing the arm: RViz/Foxglove markers from the engine's state, and matplotlib shape figures (no ROS)."""

from .markers import ArmGeometry, Marker, arm_markers, pressure_color, workspace_marker

__all__ = ["ArmGeometry", "Marker", "arm_markers", "pressure_color", "workspace_marker"]

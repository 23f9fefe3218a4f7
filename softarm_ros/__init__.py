"""softarm_ros: a dynamic Cosserat-rod model and position control of a pneumatic soft arm, for ROS 2.

The library core (``model``, ``control``, ``trajectory``, ``bag``, ``sim``, ``hil``) imports no ROS;
``nodes`` holds the thin ROS 2 wrappers.
"""

__version__ = "0.1.0"

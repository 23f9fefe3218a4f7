"""The live digital twin: the arm's reduced model beside the arm, its parameters adapted, its faults named
(docs/model.md, "The twin"). No ROS here: the one-process loop (sim/runner.py), the twin node and the offline
``softarm twin`` run the same :class:`~.core.Twin`.
"""

from .core import NamedFault, Twin, TwinSettings

__all__ = ["NamedFault", "Twin", "TwinSettings"]

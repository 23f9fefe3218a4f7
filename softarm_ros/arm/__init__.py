"""The arm itself, the ground floor of the package: its parameters and their derived physics (``params``), its
rotations (``rotations``) and the C header of the rotations and the tip measurement that the model's and the
controller's kernels include (``rotations.h``). It imports no other module of the package (docs/architecture.md).
"""

from .params import ArmParameters

__all__ = ["ArmParameters"]

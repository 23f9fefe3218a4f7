"""The rod engine (no ROS): the paper's dynamic Cosserat model of the pneumatic arm.

Organised by concept: ``params`` (rod and solver settings, eq. 12 and 28), ``kernel`` / ``_kernel.c``
(the spatial ODE, tip conditions and Newton shooting), ``rod`` (statics, BDF-alpha dynamics,
retries), ``state`` (what a solve returns), ``energy`` (mechanical energy); rotations are ``softarm_ros.rotations``.
"""

from .energy import mechanical_energy
from .params import BDFAlpha, RodParameters, SolverSettings
from .rod import CONDITIONING_LIMIT, CosseratArm
from .state import Diagnostics, RodState, StepResult, Wrench

__all__ = [
    "CONDITIONING_LIMIT",
    "BDFAlpha",
    "CosseratArm",
    "Diagnostics",
    "RodParameters",
    "RodState",
    "SolverSettings",
    "StepResult",
    "Wrench",
    "mechanical_energy",
]

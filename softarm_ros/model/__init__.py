"""The rod engine (no ROS): the paper's dynamic Cosserat model of the pneumatic arm.

Organised by concept: ``params`` (conditioning and solver settings, eq. 28; the arm's parameters, eq. 10 and
12, are ``softarm_ros.arm``'s), ``kernel`` / ``_kernel.c``
(the spatial ODE, tip conditions and Newton shooting), ``rod`` (statics, BDF-alpha dynamics,
retries), ``state`` (what a solve returns), ``energy`` (mechanical energy); rotations are ``softarm_ros.arm.rotations``.
"""

from .energy import mechanical_energy
from .params import BDFAlpha, SolverSettings
from .rod import CONDITIONING_LIMIT, CosseratArm
from .state import Diagnostics, RodState, StepResult, Wrench

__all__ = [
    "CONDITIONING_LIMIT",
    "BDFAlpha",
    "CosseratArm",
    "Diagnostics",
    "RodState",
    "SolverSettings",
    "StepResult",
    "Wrench",
    "mechanical_energy",
]

"""The solver's view of the arm and its settings: the conditioning of a step (docs/model.md, "Conditioning"),
the BDF-alpha coefficients (eq. 28) and the solver settings (``solver.*``).

The arm's parameters and their derived physics (eq. 10, 12) are :class:`softarm_ros.arm.ArmParameters`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..arm import ArmParameters
from ..modes import Shooting

__all__ = ["BDFAlpha", "SolverSettings", "conditioning", "lambda_L", "worst_family"]


def conditioning(arm: ArmParameters, c0: float) -> dict[str, float]:
    """lambda * L of the arm's step BVP for every wave family (docs/model.md, "Conditioning").

    Solutions of the step's boundary value problem grow along s like exp(lambda s). The
    non-dispersive families, lambda = c0 sqrt(rho X / (K + c0 V)) for a stiffness K, viscosity V and
    inertia rho X: shear (GA, eta A; rho A), extension (EA, 3 eta A; rho A), rotary inertia against
    bending (E I, 3 eta I; rho I) and torsion (G I33, eta I33; rho I33). Bending is dispersive (fourth
    order in s): lambda_b = (c0^2 rho A / (E I + c0 3 eta I))^(1/4), with the smaller of I11, I22; it
    grows only as dt^(-1/2) but is the largest family of a stiff, undamped rod. c0 = 0 (statics): 0.
    """
    names = ("shear", "extension", "rotary", "torsion", "bending")
    if c0 <= 0.0:
        return dict.fromkeys(names, 0.0)
    Kl, Kt = arm.stiffness
    Vl, Vt = arm.damping
    rhoA = arm.mass_per_length
    rhoJ = arm.inertia_per_length
    L = arm.length

    def wave(K: float, V: float, inertia: float) -> float:
        return float(c0 * np.sqrt(inertia / (K + c0 * V)) * L) if inertia > 0.0 else 0.0

    b = int(np.argmin(Kt[:2]))  # the softer bending direction
    bend = (c0 * c0 * rhoA / (Kt[b] + c0 * Vt[b])) ** 0.25 * L if Kt[b] + c0 * Vt[b] > 0.0 else 0.0
    return {
        "shear": max(wave(Kl[0], Vl[0], rhoA), wave(Kl[1], Vl[1], rhoA)),
        "extension": wave(Kl[2], Vl[2], rhoA),
        "rotary": max(wave(Kt[0], Vt[0], rhoJ[0]), wave(Kt[1], Vt[1], rhoJ[1])),
        "torsion": wave(Kt[2], Vt[2], rhoJ[2]),
        "bending": float(bend),
    }


def worst_family(arm: ArmParameters, c0: float) -> tuple[float, str]:
    """The largest lambda * L over the wave families (``conditioning``) and its family."""
    fam = conditioning(arm, c0)
    name = max(fam, key=fam.__getitem__)
    return fam[name], name


def lambda_L(arm: ArmParameters, c0: float) -> float:
    """The conditioning exponent max(lambda) * L over every family (``conditioning``)."""
    return worst_family(arm, c0)[0]


@dataclass(frozen=True)
class BDFAlpha:
    """BDF-alpha coefficients (eq. 28): y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1)."""

    c0: float
    c1: float
    c2: float
    d1: float

    @classmethod
    def of(cls, dt: float, alpha: float) -> BDFAlpha:
        """Coefficients for step dt and alpha in [-0.5, 0]."""
        return cls(
            c0=(1.5 + alpha) / (dt * (1.0 + alpha)),
            c1=-2.0 / dt,
            c2=(0.5 + alpha) / (dt * (1.0 + alpha)),
            d1=alpha / (1.0 + alpha),
        )


@dataclass(frozen=True)
class SolverSettings:
    """Discretisation and shooting settings (``solver.*``; defaults and ranges: config/arm.yaml, config.SPECS).

    Build one with ``config.settings(SolverSettings, params)``.
    """

    GROUP: ClassVar[str] = "solver"

    n_nodes: int  # N spatial steps
    dt: float
    alpha: float
    tolerance: float
    max_iterations: int
    shooting: Shooting  # AUTO, or MULTIPLE (multishoot.py)
    startup_steps: int  # steps after reset()/restart() taken in sub-steps (rod.py, START_SUBSTEPS)
    startup_jump: float  # Pa: a held pressure changing by more is a jump (rod.py, _is_jump)

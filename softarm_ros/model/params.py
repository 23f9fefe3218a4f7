"""Rod parameters (Table 3 by default) and solver settings, built from validated config values."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..modes import Shooting

__all__ = ["BDFAlpha", "RodParameters", "SolverSettings"]


@dataclass(frozen=True)
class RodParameters:
    """A Kelvin-Voigt Cosserat rod with (optionally) three pressure chambers and a tip mass."""

    length: float  # L0, m
    area: float  # A, m^2
    second_moment: np.ndarray  # (I11, I22, I33), m^4
    youngs_modulus: float  # E, Pa
    poisson_ratio: float  # nu
    density: float  # rho, kg/m^3
    viscosity: float  # eta, Pa s
    chamber_radius: float  # m (0: no chambers)
    chamber_offset: float  # d, m
    tip_mass: float  # m_t, kg
    tip_inertia: np.ndarray  # J_t, kg m^2, body frame
    gravity: np.ndarray  # G, m/s^2, base frame

    @classmethod
    def from_config(cls, p: Mapping[str, Any]) -> RodParameters:
        """Build from validated flat parameters (``arm.*`` keys of config/arm.yaml)."""
        return cls(
            length=float(p["arm.length"]),
            area=float(p["arm.area"]),
            second_moment=np.array(p["arm.second_moment"], dtype=float),
            youngs_modulus=float(p["arm.youngs_modulus"]),
            poisson_ratio=float(p["arm.poisson_ratio"]),
            density=float(p["arm.density"]),
            viscosity=float(p["arm.viscosity"]),
            chamber_radius=float(p["arm.chamber_radius"]),
            chamber_offset=float(p["arm.chamber_offset"]),
            tip_mass=float(p["arm.tip_mass"]),
            tip_inertia=np.array(p["arm.tip_inertia"], dtype=float),
            gravity=np.array(p["arm.gravity"], dtype=float),
        )

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu))."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def chamber_area(self) -> float:
        """A_i = pi r^2 (each chamber), m^2."""
        return float(np.pi * self.chamber_radius**2)

    @property
    def chamber_positions(self) -> np.ndarray:
        """Chamber centres p_1..p_3 (rows), body frame (eq. 10)."""
        d = self.chamber_offset
        return np.array([[-d, 0.0, 0.0], [d / 2, np.sqrt(3) * d / 2, 0.0], [d / 2, -np.sqrt(3) * d / 2, 0.0]])

    @property
    def stiffness(self) -> tuple[np.ndarray, np.ndarray]:
        """K_l = diag(GA, GA, EA), K_theta = diag(E I11, E I22, G I33) (eq. 12)."""
        E, G, A, I = self.youngs_modulus, self.shear_modulus, self.area, self.second_moment
        return np.array([G * A, G * A, E * A]), np.array([E * I[0], E * I[1], G * I[2]])

    @property
    def damping(self) -> tuple[np.ndarray, np.ndarray]:
        """V_l = diag(eta A, eta A, 3 eta A), V_theta = diag(3 eta I11, 3 eta I22, eta I33) (eq. 12)."""
        eta, A, I = self.viscosity, self.area, self.second_moment
        return np.array([eta * A, eta * A, 3 * eta * A]), np.array([3 * eta * I[0], 3 * eta * I[1], eta * I[2]])

    def conditioning(self, c0: float) -> dict[str, float]:
        """lambda * L of one step's BVP for every wave family (docs/model.md, "Conditioning").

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
        Kl, Kt = self.stiffness
        Vl, Vt = self.damping
        rhoA = self.density * self.area
        rhoJ = self.density * self.second_moment
        L = self.length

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

    def worst_family(self, c0: float) -> tuple[float, str]:
        """The largest lambda * L over the wave families (``conditioning``) and its family."""
        fam = self.conditioning(c0)
        name = max(fam, key=fam.__getitem__)
        return fam[name], name

    def lambda_L(self, c0: float) -> float:
        """The conditioning exponent max(lambda) * L over every family (``conditioning``)."""
        return self.worst_family(c0)[0]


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
    """Discretisation and shooting settings (``solver.*``)."""

    n_nodes: int = 20  # N spatial steps
    dt: float = 1e-3
    alpha: float = -0.2
    tolerance: float = 1e-8
    max_iterations: int = 30
    shooting: Shooting = Shooting.AUTO  # or MULTIPLE (multishoot.py)
    startup_steps: int = 4  # steps after reset()/restart() taken in sub-steps (rod.py, START_SUBSTEPS)
    startup_jump: float = 2000.0  # Pa: a held pressure changing by more is a jump (rod.py, _is_jump)

    @classmethod
    def from_config(cls, p: Mapping[str, Any]) -> SolverSettings:
        """Build from validated flat parameters (``solver.*`` keys)."""
        return cls(
            n_nodes=int(p["solver.n_nodes"]),
            dt=float(p["solver.dt"]),
            alpha=float(p["solver.alpha"]),
            tolerance=float(p["solver.tolerance"]),
            max_iterations=int(p["solver.max_iterations"]),
            shooting=Shooting(str(p.get("solver.shooting", "auto"))),
            startup_steps=int(p.get("solver.startup_steps", 4)),
            startup_jump=float(p.get("solver.startup_jump", 2000.0)),
        )

"""Rod parameters (Table 3 by default) and solver settings, built from validated config values."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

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

    def lambda_L(self, c0: float) -> float:
        """Conditioning exponent max(lambda) * L of one step's BVP (MODEL-NOTES, Conditioning).

        lambda = c0 sqrt(rho A / (K + c0 V)) per wave family: shear/torsion (G, eta) and
        extension/bending (E, 3 eta).
        """
        if c0 <= 0.0:
            return 0.0
        rho, eta = self.density, self.viscosity
        lam_shear = c0 * np.sqrt(rho / (self.shear_modulus + c0 * eta))
        lam_ext = c0 * np.sqrt(rho / (self.youngs_modulus + 3.0 * c0 * eta))
        return float(max(lam_shear, lam_ext) * self.length)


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
    shooting: str = "auto"  # "auto" or "multiple" (multishoot.py)
    startup_steps: int = 4  # steps after reset()/restart() taken in sub-steps (rod.py, START_SUBSTEPS)

    @classmethod
    def from_config(cls, p: Mapping[str, Any]) -> SolverSettings:
        """Build from validated flat parameters (``solver.*`` keys)."""
        return cls(
            n_nodes=int(p["solver.n_nodes"]),
            dt=float(p["solver.dt"]),
            alpha=float(p["solver.alpha"]),
            tolerance=float(p["solver.tolerance"]),
            max_iterations=int(p["solver.max_iterations"]),
            shooting=str(p.get("solver.shooting", "auto")),
            startup_steps=int(p.get("solver.startup_steps", 4)),
        )

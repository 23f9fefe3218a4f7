"""The arm's parameters (Table 3 by default, ``arm.*`` of config/arm.yaml) and the physics derived from them.

The one place where the chamber geometry (eq. 10), the chamber area, the Kelvin-Voigt stiffness and damping
(eq. 12) and the masses per length are computed: the model, the controller, the allocation and the estimator read
them from here (docs/model.md). Build one at the edge with ``config.settings(ArmParameters, params)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

__all__ = ["ArmParameters"]


@dataclass(frozen=True)
class ArmParameters:
    """A Kelvin-Voigt Cosserat rod with (optionally) three pressure chambers and a tip mass (``arm.*``)."""

    GROUP: ClassVar[str] = "arm"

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

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)), Pa (eq. 12)."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def chamber_area(self) -> float:
        """A_i = pi r^2 of each chamber, m^2 (eq. 5: F_i = P_i A_i)."""
        return float(math.pi * self.chamber_radius**2)

    @property
    def chamber_areas(self) -> np.ndarray:
        """(A_1, A_2, A_3), m^2: the three equal chambers."""
        return np.full(3, self.chamber_area)

    @property
    def chamber_positions(self) -> np.ndarray:
        """Chamber centres p_1..p_3 (rows), body frame, m (eq. 10)."""
        d = self.chamber_offset
        s3 = math.sqrt(3.0) / 2.0
        return np.array([[-d, 0.0, 0.0], [0.5 * d, s3 * d, 0.0], [0.5 * d, -s3 * d, 0.0]])

    @property
    def linear_stiffness(self) -> np.ndarray:
        """K_l = diag(GA, GA, EA), N (eq. 12)."""
        G, A = self.shear_modulus, self.area
        return np.array([G * A, G * A, self.youngs_modulus * A])

    @property
    def angular_stiffness(self) -> np.ndarray:
        """K_theta = diag(E I11, E I22, G I33), N m^2 (eq. 12)."""
        E, I = self.youngs_modulus, self.second_moment
        return np.array([E * I[0], E * I[1], self.shear_modulus * I[2]])

    @property
    def linear_damping(self) -> np.ndarray:
        """V_l = diag(eta A, eta A, 3 eta A), N s (eq. 12)."""
        eta, A = self.viscosity, self.area
        return np.array([eta * A, eta * A, 3.0 * eta * A])

    @property
    def angular_damping(self) -> np.ndarray:
        """V_theta = diag(3 eta I11, 3 eta I22, eta I33), N m^2 s (eq. 12)."""
        eta, I = self.viscosity, self.second_moment
        return np.array([3.0 * eta * I[0], 3.0 * eta * I[1], eta * I[2]])

    @property
    def stiffness(self) -> tuple[np.ndarray, np.ndarray]:
        """(K_l, K_theta) of eq. 12."""
        return self.linear_stiffness, self.angular_stiffness

    @property
    def damping(self) -> tuple[np.ndarray, np.ndarray]:
        """(V_l, V_theta) of eq. 12."""
        return self.linear_damping, self.angular_damping

    @property
    def axial_stiffness(self) -> float:
        """EA = K_l[2], N."""
        return float(self.linear_stiffness[2])

    @property
    def axial_damping(self) -> float:
        """3 eta A = V_l[2], N s."""
        return float(self.linear_damping[2])

    @property
    def mass_per_length(self) -> float:
        """rho A, kg/m."""
        return float(self.density * self.area)

    @property
    def inertia_per_length(self) -> np.ndarray:
        """rho J = rho diag(I11, I22, I33), kg m."""
        return self.density * self.second_moment

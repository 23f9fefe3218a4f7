"""A model-based estimate of the tip internal wrench n_L, m_L from what a real arm measures.

A real arm gives the tip pose and twist (a tracker) and the pressures, not the rod's internal force.
The estimate integrates the Kelvin-Voigt law (eq. 11-12) along the arm under a constant-curvature,
quasi-static assumption (docs/model.md, "The control law in one frame": n_L must be estimated on
hardware):

- axial force. Along a straight arm n(s) = n_L + ρA g_a (L0 − s) − ρA ∫_s^L0 q̇ ds with the axial
  velocity growing linearly to the tip, so ∫ n ds = EA(ℓ − L0) + 3ηA ℓ̇ gives
  N = [EA(ℓ − L0) + 3ηA ℓ̇]/L0 − ρA L0 g_a/2 + ρA L0 a_a/3,
  with ℓ the arc length (from the chord |r_L| and the tilt θ: ℓ = |r_L| (θ/2)/sin(θ/2)), g_a the
  gravity along the chord and a_a the tip acceleration along the axis (the set-point's, which the
  loop tracks). This is exact for a straight arm at rest (docs/model.md number 3).
- tip moment. Constant curvature u = log(R_L)/L0 (body frame), u̇ ≈ ω_L/L0, so
  m_L ≈ R_L (K_θ u + V_θ u̇).
n_L is returned along the tip axis (R_L e3 N): the lateral components do not enter the axial
command. Pressures are accepted for interface symmetry but not needed by this estimate.
The estimate is computed by the controller kernel (``_smc.c``, ``smc_estimate``); this class holds
its constants.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..arm import ArmParameters
from ..config import settings
from ._native import ESTIMATE, Params, address, vec

__all__ = ["TipWrenchEstimator"]


class TipWrenchEstimator:
    """Quasi-static Kelvin-Voigt estimate of n_L and m_L (base frame) from tip pose and twist."""

    def __init__(self, arm: ArmParameters) -> None:
        """The estimate's constants from the arm: L0, eq. 12's axial stiffness and damping, K_theta, V_theta, rho A
        and gravity (all derived by ``ArmParameters``)."""
        self.L0 = arm.length
        self.EA, self.VA = arm.axial_stiffness, arm.axial_damping  # K_l[2], V_l[2] (eq. 12)
        self.K_theta = arm.angular_stiffness
        self.V_theta = arm.angular_damping
        self.rhoA = arm.mass_per_length
        self.gravity = np.asarray(arm.gravity, dtype=float)
        self.native = Params()
        self.fill(self.native)
        self._address = address(self.native)

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> TipWrenchEstimator:
        """Build from validated flat parameters (the nominal ``arm.*``)."""
        return cls(settings(ArmParameters, params))

    def fill(self, P: Params) -> None:
        """Write the estimate's constants into the kernel's parameter structure."""
        P.L0, P.EA, P.VA, P.rhoA = self.L0, self.EA, self.VA, self.rhoA
        P.K_theta[:], P.V_theta[:], P.gravity[:] = (
            list(map(float, x)) for x in (self.K_theta, self.V_theta, self.gravity)
        )

    def estimate(
        self,
        position: np.ndarray,
        rotation: np.ndarray,
        velocity: np.ndarray,
        angular_velocity: np.ndarray,
        acceleration: np.ndarray | None = None,
        pressure: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return (n_L, m_L) in the base frame."""
        r, R, v, w = vec(position), vec(rotation, 9), vec(velocity), vec(angular_velocity)
        n_L, m_L = np.empty(3), np.empty(3)
        ESTIMATE(self._address, r, R, v, w, None if acceleration is None else vec(acceleration), n_L, m_L)
        return n_L, m_L

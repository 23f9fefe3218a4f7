"""Mechanical energy of a rod state (kinetic + elastic + gravity), for conservation checks."""

from __future__ import annotations

import numpy as np

from ..arm import ArmParameters
from .state import RodState

__all__ = ["mechanical_energy"]


def _trapz(f: np.ndarray, s: np.ndarray) -> float:
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(s)))


def mechanical_energy(params: ArmParameters, state: RodState) -> dict[str, float]:
    """Return kinetic, elastic and gravitational energy (J) and their sum (no pressure work)."""
    rho, rhoA, I = params.density, params.mass_per_length, params.second_moment
    Kl, Kt = params.stiffness
    q, w = state.q, state.w
    ke_line = 0.5 * rhoA * np.sum(q * q, axis=1) + 0.5 * rho * np.sum(I * w * w, axis=1)
    kinetic = _trapz(ke_line, state.s)
    kinetic += 0.5 * params.tip_mass * float(q[-1] @ q[-1]) + 0.5 * float(np.sum(params.tip_inertia * w[-1] ** 2))
    dv = state.v - np.array([0.0, 0.0, 1.0])
    el_line = 0.5 * np.sum(Kl * dv * dv, axis=1) + 0.5 * np.sum(Kt * state.u * state.u, axis=1)
    elastic = _trapz(el_line, state.s)
    G = params.gravity
    gravity = -_trapz(rhoA * (state.r @ G), state.s) - params.tip_mass * float(state.r[-1] @ G)
    return {"kinetic": kinetic, "elastic": elastic, "gravity": gravity, "total": kinetic + elastic + gravity}

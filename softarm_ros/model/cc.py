"""The constant-curvature (CC) baseline the paper compares with (Table 2), ROS-free.

The arc parameters come from the three chamber lengths, in the manner of Webster & Jones' review
(arc length s, curvature kappa, bending plane phi from the tendon/chamber lengths) and Jones & Walker's
kinematics (the transform of a circular arc). Each chamber's length follows from its pressure by the
same linear material law as the Cosserat model (eq. 11-12, docs/model.md "number 2"): for a weightless
arm under chamber pressure alone the Cosserat statics has, in the body frame, the constant force
``(0, 0, sum F_i)`` and moment ``M_b = sum p_i x F_i e3``, so

    v = (0, 0, lambda),  lambda = 1 + sum F_i / (E A),     u = K_theta^-1 M_b

and a fibre at body offset p (a chamber centre) stretches by ``lambda + (u x p)_z``. The chamber lengths
are ``l_i = L0 (lambda + (u x p_i)_z)``; the CC kinematics turns them back into one circular arc. The
shape is set by the pressures alone: gravity, the tip mass and any tip wrench are ignored (the CC
model's known weakness), so for a weightless arm it is the arc of docs/model.md "number 2" exactly.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arm import ArmParameters
from ..arm.rotations import quaternion_xyzw
from ..config import settings
from .params import SolverSettings
from .state import Diagnostics, RodState, StepResult

__all__ = ["ArcParameters", "ConstantCurvatureArm", "arc_from_lengths", "arc_pose", "chamber_lengths"]


@dataclass(frozen=True)
class ArcParameters:
    """One circular arc: arc length s (m), curvature kappa (1/m, per deformed length), bending plane phi (rad).

    phi is the direction in the base x-y plane towards which the tip moves; the arc bends about the
    axis (-sin phi, cos phi, 0).
    """

    s: float
    kappa: float
    phi: float


def chamber_lengths(params: ArmParameters, pressure: npt.ArrayLike) -> np.ndarray:
    """Chamber lengths l_i (m) from the pressures by the Cosserat model's linear law (module docstring)."""
    P = np.asarray(pressure, dtype=float)
    F = P * params.chamber_area  # F_i = P_i A_i (eq. 5)
    _, K_theta = params.stiffness
    lam = 1.0 + F.sum() / params.axial_stiffness  # eq. 11, v_3 - 1 = n_3 / (E A)
    e3 = np.array([0.0, 0.0, 1.0])
    M_b = sum(F[i] * np.cross(p, e3) for i, p in enumerate(params.chamber_positions))  # tip moment (eq. 10)
    u = M_b / K_theta  # eq. 11: u = K_theta^-1 m (body frame), constant along s
    return np.array([params.length * (lam + np.cross(u, p)[2]) for p in params.chamber_positions])


def arc_from_lengths(lengths: npt.ArrayLike, positions: np.ndarray) -> ArcParameters:
    """Arc parameters from the chamber lengths (Webster & Jones, three actuators at radius d, 120 deg apart).

    With chamber i at body offset d (cos t_i, sin t_i), a circular arc of length s, curvature kappa
    bending towards phi gives l_i = s (1 - kappa d cos(t_i - phi)). For three chambers 120 deg apart
    this inverts exactly: s is the mean length, and sum_i l_i (cos t_i, sin t_i) = -(3/2) s kappa d
    (cos phi, sin phi). (Webster & Jones' closed form with square roots is the same for their layout.)
    """
    l = np.asarray(lengths, dtype=float)
    P = np.asarray(positions, dtype=float)[:, :2]
    d = float(np.mean(np.linalg.norm(P, axis=1)))
    s = float(l.mean())
    c = (l[:, None] * P).sum(axis=0) / d  # sum l_i (cos t_i, sin t_i) * 1
    kd = -c / (1.5 * s * d)  # kappa (cos phi, sin phi)
    kappa = float(np.hypot(kd[0], kd[1]))
    phi = float(np.arctan2(kd[1], kd[0])) if kappa > 0.0 else 0.0
    return ArcParameters(s=s, kappa=kappa, phi=phi)


def arc_pose(arc: ArcParameters, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation at ``fraction`` of the arc (Jones & Walker's arc transform), base frame."""
    sigma = arc.s * fraction
    theta = arc.kappa * sigma  # bending angle
    c, s = np.cos(arc.phi), np.sin(arc.phi)
    if arc.kappa * arc.s < 1e-12:
        lateral, axial = 0.5 * arc.kappa * sigma**2, sigma
    else:
        lateral, axial = (1.0 - np.cos(theta)) / arc.kappa, np.sin(theta) / arc.kappa
    r = np.array([lateral * c, lateral * s, axial])
    # rotation by theta about k = (-sin phi, cos phi, 0) (Rodrigues)
    k = np.array([-s, c, 0.0])
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R = np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)
    return r, R


class ConstantCurvatureArm:
    """The CC model with the interface of :class:`CosseratArm.statics` (same result type, residual 0)."""

    def __init__(self, params: ArmParameters, solver: SolverSettings | None = None) -> None:
        self.params = params
        self.solver = solver or settings(SolverSettings, {})  # the package defaults

    @classmethod
    def from_config(cls, p: Mapping[str, Any]) -> ConstantCurvatureArm:
        """Build from validated flat parameters (``softarm_ros.config``)."""
        return cls(settings(ArmParameters, p), settings(SolverSettings, p))

    def arc(self, pressure: Sequence[float]) -> ArcParameters:
        """The arc for the chamber pressures (Pa gauge)."""
        P = np.asarray(pressure, dtype=float)
        if P.shape != (3,) or not np.all(np.isfinite(P)):
            raise ValueError(f"pressure must be 3 finite values (Pa), got {pressure!r}")
        return arc_from_lengths(chamber_lengths(self.params, P), self.params.chamber_positions)

    def statics(self, pressure: Sequence[float], tip_wrench: Any = None) -> StepResult:
        """The arc's backbone at the solver's N + 1 nodes; ``tip_wrench`` is ignored (the CC model has no loads).

        The internal force and moment are those of the weightless arm (constant in the body frame); velocities 0.
        """
        t0 = time.perf_counter()
        p = self.params
        N = self.solver.n_nodes
        arc = self.arc(pressure)
        s_ref = np.linspace(0.0, p.length, N + 1)
        r = np.empty((N + 1, 3))
        R = np.empty((N + 1, 3, 3))
        for k in range(N + 1):
            r[k], R[k] = arc_pose(arc, k / N)
        F = np.asarray(pressure, dtype=float) * p.chamber_area
        e3 = np.array([0.0, 0.0, 1.0])
        n_b = np.array([0.0, 0.0, F.sum()])
        m_b = sum(F[i] * np.cross(pi, e3) for i, pi in enumerate(p.chamber_positions))
        lam = arc.s / p.length
        u_b = arc.kappa * lam * np.array([-np.sin(arc.phi), np.cos(arc.phi), 0.0])  # per reference length
        state = RodState.from_fields(
            t=0.0,
            s=s_ref,
            r=r,
            R=R,
            n=np.einsum("kij,j->ki", R, n_b),
            m=np.einsum("kij,j->ki", R, m_b),
            q=np.zeros((N + 1, 3)),
            w=np.zeros((N + 1, 3)),
            v=np.tile([0.0, 0.0, lam], (N + 1, 1)),
            u=np.tile(u_b, (N + 1, 1)),
        )
        diag = Diagnostics(
            converged=True,
            iterations=0,
            residual=0.0,
            wall_time=time.perf_counter() - t0,
            lambda_L=0.0,
            message="constant curvature (closed form)",
        )
        return StepResult(state=state, diagnostics=diag, pressure=np.array(pressure, dtype=float))

    def tip_quaternion(self, pressure: Sequence[float]) -> np.ndarray:
        """The tip rotation as [x, y, z, w]."""
        _, R = arc_pose(self.arc(pressure), 1.0)
        return quaternion_xyzw(R)

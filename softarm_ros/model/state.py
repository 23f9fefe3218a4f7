"""What a solve returns: the rod state at every node, the tip quantities and solver diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rotations import quaternion_xyzw

__all__ = ["Diagnostics", "RodState", "StepResult", "Wrench"]


@dataclass(frozen=True)
class Wrench:
    """An external tip wrench: force (N) and moment (N m), given in the base or the body (tip) frame."""

    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str = "base"  # "base" or "body"

    def __post_init__(self) -> None:
        if self.frame not in ("base", "body"):
            raise ValueError(f"wrench frame must be 'base' or 'body', got {self.frame!r}")


@dataclass
class RodState:
    """The full state at the N + 1 nodes s_0 = 0 ... s_N = L0.

    r, n, m are in the base frame; v, u, q, w (omega) in the body frame (MODEL-NOTES, Conventions).
    """

    t: float
    s: np.ndarray  # (N+1,)
    r: np.ndarray  # (N+1, 3) position, m
    R: np.ndarray  # (N+1, 3, 3) section rotation (columns d1, d2, d3)
    n: np.ndarray  # (N+1, 3) internal force, N, base frame
    m: np.ndarray  # (N+1, 3) internal moment, N m, base frame
    q: np.ndarray  # (N+1, 3) linear velocity, m/s, body frame
    w: np.ndarray  # (N+1, 3) angular velocity omega, rad/s, body frame
    v: np.ndarray  # (N+1, 3) linear strain, body frame
    u: np.ndarray  # (N+1, 3) angular strain (curvature), 1/m, body frame

    @property
    def tip_position(self) -> np.ndarray:
        """r(L), base frame, m."""
        return self.r[-1]

    @property
    def tip_rotation(self) -> np.ndarray:
        """R(L)."""
        return self.R[-1]

    @property
    def tip_quaternion(self) -> np.ndarray:
        """R(L) as a unit quaternion [x, y, z, w]."""
        return quaternion_xyzw(self.R[-1])

    @property
    def tip_velocity(self) -> np.ndarray:
        """Tip linear velocity R(L) q(L), base frame, m/s."""
        return self.R[-1] @ self.q[-1]

    @property
    def tip_angular_velocity(self) -> np.ndarray:
        """Tip angular velocity R(L) omega(L), base frame, rad/s."""
        return self.R[-1] @ self.w[-1]

    @property
    def tip_force(self) -> np.ndarray:
        """Internal force n(L), base frame, N (the rod pulling on the tip mass)."""
        return self.n[-1]

    @property
    def tip_moment(self) -> np.ndarray:
        """Internal moment m(L), base frame, N m."""
        return self.m[-1]


@dataclass
class Diagnostics:
    """How a solve went."""

    converged: bool
    iterations: int  # Newton iterations (all attempts)
    residual: float  # final shooting residual norm (N, N m)
    wall_time: float  # s
    lambda_L: float  # conditioning exponent: max over wave families of lambda * L (MODEL-NOTES)
    evaluations: int = 0  # base-to-tip integrations
    substeps: int = 1  # 1 unless a retry split the step
    jacobians: int = 0  # finite-difference Jacobians computed
    message: str = ""


@dataclass
class StepResult:
    """One solve: the state, the inputs it was solved for, and diagnostics."""

    state: RodState
    diagnostics: Diagnostics
    pressure: np.ndarray = field(default_factory=lambda: np.zeros(3))  # Pa gauge, the applied inputs

    @property
    def t(self) -> float:
        """Simulation time, s."""
        return self.state.t

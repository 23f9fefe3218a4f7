"""What a solve returns: the rod state at every node, the tip quantities and solver diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..modes import Frame, Method
from .kernel import NODE_DTYPE, NODE_FIELDS, NS, NY, STAGE_FIELDS, TIP

_R_POS, _R_ROT, _N, _M, _Q, _W = (NODE_FIELDS[k] for k in ("r", "R", "n", "m", "q", "w"))
_V, _U = STAGE_FIELDS["v"], STAGE_FIELDS["u"]
# A node row as the controller's fused update reads it from a state (control/_smc.c, update_state), passed to it
# with the rows: (row length, offset of r, R, n, m, q, omega)
NODE_LAYOUT = (NY, _R_POS.start, _R_ROT.start, _N.start, _M.start, _Q.start, _W.start)


__all__ = ["NODE_LAYOUT", "Diagnostics", "RodState", "StepResult", "Wrench"]


@dataclass(frozen=True)
class Wrench:
    """An external tip wrench: force (N) and moment (N m), given in the base or the body (tip) frame."""

    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: Frame | str = Frame.BASE  # or BODY; "base" / "body" are taken and turned into Frame

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "frame", Frame(self.frame))
        except ValueError:
            raise ValueError(f"wrench frame must be 'base' or 'body', got {self.frame!r}") from None


class RodState:
    """The full state at the N + 1 nodes s_0 = 0 ... s_N = L0.

    r, n, m are in the base frame; v, u, q, w (omega) in the body frame (docs/model.md, Conventions).
    The values are the kernel's rows, ``Y`` ((N+1) x 24, fields of kernel.NODE_DTYPE: r, R, n, m, q, w)
    and ``S`` ((N+1) x 12, fields of kernel.STAGE_DTYPE: v, u, q, w); the attributes are named views
    into them (the layout is checked against the C kernel at load).
    """

    __slots__ = ("t", "s", "Y", "S")

    def __init__(self, t: float, s: np.ndarray, Y: np.ndarray, S: np.ndarray) -> None:
        self.t = t
        self.s = s  # (N+1,) reference arc length, m
        self.Y = Y
        self.S = S

    @classmethod
    def from_fields(
        cls,
        t: float,
        s: np.ndarray,
        r: np.ndarray,
        R: np.ndarray,
        n: np.ndarray,
        m: np.ndarray,
        q: np.ndarray,
        w: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
    ) -> RodState:
        """A state from its named per-node arrays (for models other than the kernel's, e.g. model/cc.py)."""
        rows = len(s)
        Y = np.zeros((rows, NY))
        S = np.zeros((rows, NS))
        Y[:, _R_POS], Y[:, _R_ROT], Y[:, _N], Y[:, _M] = r, np.reshape(R, (rows, 9)), n, m
        Y[:, _Q], Y[:, _W] = q, w
        S[:, _V], S[:, _U], S[:, STAGE_FIELDS["q"]], S[:, STAGE_FIELDS["w"]] = v, u, q, w
        return cls(t, s, Y, S)

    @property
    def r(self) -> np.ndarray:
        """(N+1, 3) position, m, base frame."""
        return self.Y[:, _R_POS]

    @property
    def R(self) -> np.ndarray:
        """(N+1, 3, 3) section rotation (columns d1, d2, d3)."""
        return self.Y[:, _R_ROT].reshape(-1, 3, 3)

    @property
    def n(self) -> np.ndarray:
        """(N+1, 3) internal force, N, base frame."""
        return self.Y[:, _N]

    @property
    def m(self) -> np.ndarray:
        """(N+1, 3) internal moment, N m, base frame."""
        return self.Y[:, _M]

    @property
    def q(self) -> np.ndarray:
        """(N+1, 3) linear velocity, m/s, body frame."""
        return self.Y[:, _Q]

    @property
    def w(self) -> np.ndarray:
        """(N+1, 3) angular velocity omega, rad/s, body frame."""
        return self.Y[:, _W]

    @property
    def v(self) -> np.ndarray:
        """(N+1, 3) linear strain, body frame."""
        return self.S[:, _V]

    @property
    def u(self) -> np.ndarray:
        """(N+1, 3) angular strain (curvature), 1/m, body frame."""
        return self.S[:, _U]

    @property
    def nodes(self) -> np.ndarray:
        """The node states as a structured (N+1,) array of kernel.NODE_DTYPE (a view)."""
        return self.Y.view(NODE_DTYPE)[:, 0]

    @property
    def tip_position(self) -> np.ndarray:
        """r(L), base frame, m."""
        return self.Y[-1, _R_POS]

    @property
    def tip_rotation(self) -> np.ndarray:
        """R(L)."""
        return self.Y[-1, _R_ROT].reshape(3, 3)

    def tip_values(self) -> np.ndarray:
        """The tip's quaternion [x, y, z, w] of R(L), velocity R(L) q(L) and angular velocity R(L) omega(L) (base
        frame): 10 new values from one compiled call (``arm_tip`` of arm/rotations.h, through model/_kernel.c).

        The one computation of the tip pose's quaternion and twist: the properties below, the one-process
        runner's measurement and the simulator's messages, so every loop feeds the controller the same bits.
        """
        out = np.empty(10)
        TIP(self.Y, out)
        return out

    @property
    def tip_quaternion(self) -> np.ndarray:
        """R(L) as a unit quaternion [x, y, z, w] (w >= 0)."""
        return self.tip_values()[:4]

    @property
    def tip_velocity(self) -> np.ndarray:
        """Tip linear velocity R(L) q(L), base frame, m/s."""
        return self.tip_values()[4:7]

    @property
    def tip_angular_velocity(self) -> np.ndarray:
        """Tip angular velocity R(L) omega(L), base frame, rad/s."""
        return self.tip_values()[7:]

    @property
    def tip_force(self) -> np.ndarray:
        """Internal force n(L), base frame, N (the rod pulling on the tip mass)."""
        return self.Y[-1, _N]

    @property
    def tip_moment(self) -> np.ndarray:
        """Internal moment m(L), base frame, N m."""
        return self.Y[-1, _M]


@dataclass(slots=True)
class Diagnostics:
    """How a solve went."""

    converged: bool
    iterations: int  # Newton iterations (all attempts)
    residual: float  # final shooting residual norm (N, N m)
    wall_time: float  # s
    lambda_L: float  # conditioning exponent: max over wave families of lambda * L (docs/model.md, Conditioning)
    evaluations: int = 0  # base-to-tip integrations
    substeps: int = 1  # 1 unless a retry split the step
    jacobians: int = 0  # finite-difference Jacobians computed
    message: str = ""
    lambda_family: str = ""  # the wave family of lambda_L: shear, extension, rotary, torsion or bending
    method: Method = Method.SINGLE  # the shooting method that solved the step


@dataclass(slots=True)
class StepResult:
    """One solve: the state, the inputs it was solved for, and diagnostics."""

    state: RodState
    diagnostics: Diagnostics
    pressure: np.ndarray = field(default_factory=lambda: np.zeros(3))  # Pa gauge, the applied inputs

    @property
    def t(self) -> float:
        """Simulation time, s."""
        return self.state.t

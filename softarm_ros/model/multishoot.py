"""Multiple shooting: the robust solver for steps single shooting cannot resolve.

docs/model.md, "Conditioning": each step's boundary value problem has solutions
growing like exp(lambda s) along the rod; single shooting on n(0), m(0) must resolve exp(lambda L),
which for the soft arm at low viscosity or small dt exceeds what double precision holds (lambda L > 20).
Splitting the rod into M segments at nodes b_0 = 0 < b_1 < ... < b_M = N, with the full state
(r, R, n, m, q, omega) at each inner b_j as unknowns, leaves exp(lambda L / M) per segment. The
unknowns are g = (n(0), m(0)) and 18 per inner node (r, a rotation increment, n, m, q, omega); the
equations are continuity at every inner node (r, R^T R, n, m, q, omega) and the tip conditions
(eq. 17 with the disturbance, docs/model.md "Boundary conditions"). Each segment is integrated by the
same C kernel (Heun with the Lie-group R update) as single shooting, so a converged multiple-shooting
solution is the single-shooting solution (the same discrete equations), only reached stably.

The Jacobian is block bidiagonal (a perturbation of one segment's start changes that segment's end
only); it is built by finite differences segment by segment, reused while Newton converges fast
(chord iterations, across steps too) and refreshed when it slows down. The Newton iteration runs in
the C kernel (``sa_multiple``); this class owns its buffers, one set per number of segments.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

from .kernel import NY, MultiStruct, RodStruct, SolveInfo, multiple

__all__ = ["MAX_LAMBDA_DS", "SEGMENT_LAMBDA", "MultipleShooting", "segments_for"]

SEGMENT_LAMBDA = 6.0  # target lambda * (segment length): exp(6) ~ 400 amplification per segment
# Beyond lambda * ds of this the spatial grid does not resolve the step's boundary layer, whatever the
# shooting method: Heun's factor for the decaying family, 1 - z + z^2/2, is 0.63 at z = 1.5 where exp(-z)
# is 0.22, and exceeds one beyond z = 2 (the measurement: docs/engine.md, "The boundary-layer limit").
MAX_LAMBDA_DS = 1.5


def segments_for(lambda_L: float, n_nodes: int) -> int:
    """The number of segments that keeps lambda * (segment length) near SEGMENT_LAMBDA (at most N)."""
    return int(min(n_nodes, max(2, math.ceil(lambda_L / SEGMENT_LAMBDA))))


class MultipleShooting:
    """Newton on all segment starts at once (compiled); keeps its Jacobian between calls while it stays good."""

    def __init__(self, n_nodes: int, length: float) -> None:
        self.N = n_nodes
        self.L = length
        self._work: dict[int, tuple[MultiStruct, list[np.ndarray]]] = {}  # per number of segments M
        self._c0: float | None = None
        self.info = SolveInfo()  # residual: the tip's (N and N m); evaluations: segment integrations

    def invalidate(self) -> None:
        """Force a fresh Jacobian at the next solve."""
        for struct, _ in self._work.values():
            struct.jac_ok = 0

    def _buffers(self, b: np.ndarray) -> MultiStruct:
        M = len(b) - 1
        if M not in self._work:
            n = 6 + 18 * (M - 1)
            arrays: list[np.ndarray] = [
                np.ascontiguousarray(b, dtype=np.int32),
                np.zeros((M, NY)),
                np.zeros((M, NY)),
                np.zeros(n),
                np.zeros((n, n)),
                np.zeros(n * n + 3 * n + 2 * M * NY),
            ]
            struct = MultiStruct()
            struct.M, struct.n = M, n
            struct.b = arrays[0].ctypes.data_as(ctypes.POINTER(ctypes.c_int))
            for name, a in zip(("starts", "ends", "F", "J", "tmp"), arrays[1:]):
                setattr(struct, name, a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
            self._work[M] = (struct, arrays)
        return self._work[M][0]

    def solve(
        self,
        rod: RodStruct,
        hist: np.ndarray,
        g: np.ndarray,
        guess: np.ndarray,
        segments: int,
        tol: float,
        maxit: int,
        Y: np.ndarray,
        S: np.ndarray,
    ) -> int:
        """Solve the step from g = (n(0), m(0)) and node states ``guess`` ((N+1) x 24, e.g. the last step).

        On return g holds n(0), m(0), Y and S the state (as single shooting fills them). Returns 0 when
        the tip residual and every continuity residual are within tol, 1 at the iteration limit, 2 when
        Newton stalls, 3 on a non-finite integration, 4 on a converged state with stretch v3 <= 0.
        """
        b = np.unique(np.round(np.linspace(0, self.N, segments + 1)).astype(int))
        work = self._buffers(b)
        if self._c0 != rod.c0:  # a Jacobian belongs to one step size
            self.invalidate()
            self._c0 = rod.c0
        work.tol, work.maxit = tol, maxit
        status = multiple(rod, hist, g, guess, work, Y, S)
        ctypes.memmove(ctypes.byref(self.info), ctypes.byref(work.info), ctypes.sizeof(SolveInfo))
        return status

"""Multiple shooting: the robust solver for steps single shooting cannot resolve.

MODEL-NOTES, "Conditioning of the shooting problem": each step's boundary value problem has solutions
growing like exp(lambda s) along the rod; single shooting on n(0), m(0) must resolve exp(lambda L),
which for the soft arm at low viscosity or small dt exceeds what double precision holds (lambda L > 20).
Splitting the rod into M segments at nodes b_0 = 0 < b_1 < ... < b_M = N, with the full state
(r, R, n, m, q, omega) at each inner b_j as unknowns, leaves exp(lambda L / M) per segment. The
unknowns are g = (n(0), m(0)) and 18 per inner node (r, a rotation increment, n, m, q, omega); the
equations are continuity at every inner node (r, R^T R, n, m, q, omega) and the tip conditions
(eq. 17 with the disturbance, MODEL-NOTES "Boundary conditions"). Each segment is integrated by the
same C kernel (Heun with the Lie-group R update) as single shooting, so a converged multiple-shooting
solution is the single-shooting solution (the same discrete equations), only reached stably.

The Jacobian is block bidiagonal (a perturbation of one segment's start changes that segment's end
only); it is built by finite differences segment by segment, reused while Newton converges fast
(chord iterations) and refreshed when it slows down.
"""

from __future__ import annotations

import math

import numpy as np

from .kernel import NY, RodStruct, SolveInfo, integrate_range, min_stretch

__all__ = ["MAX_LAMBDA_DS", "SEGMENT_LAMBDA", "MultipleShooting", "segments_for"]

SEGMENT_LAMBDA = 6.0  # target lambda * (segment length): exp(6) ~ 400 amplification per segment
# Beyond lambda * ds of this the spatial grid does not resolve the step's boundary layer, whatever the
# shooting method: Heun's factor for the decaying family, 1 - z + z^2/2, is 0.63 at z = 1.5 where exp(-z)
# is 0.22, and exceeds one beyond z = 2. Measured on MODEL-NOTES number 5 at N = 20: dt = 25 us
# (lambda*ds = 1.85) puts a spurious 1 m/s spike into the tip velocity in the first 0.3 ms that N = 40
# (0.93) and dt = 50 us (1.3) do not show.
MAX_LAMBDA_DS = 1.5


def segments_for(lambda_L: float, n_nodes: int) -> int:
    """The number of segments that keeps lambda * (segment length) near SEGMENT_LAMBDA (at most N)."""
    return int(min(n_nodes, max(2, math.ceil(lambda_L / SEGMENT_LAMBDA))))


def _hat(p: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _expso3(p: np.ndarray) -> np.ndarray:
    """Rodrigues' formula."""
    th = float(np.linalg.norm(p))
    K = _hat(p)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / th**2) * (K @ K)


def _perturb(y: np.ndarray, d: np.ndarray) -> np.ndarray:
    """A state y (24) moved by the 18 increments d: r + dr, R exp(dphi^), (n, m, q, w) + d."""
    out = y.copy()
    out[0:3] += d[0:3]
    out[3:12] = (y[3:12].reshape(3, 3) @ _expso3(d[3:6])).ravel()
    out[12:24] += d[6:18]
    return out


def _mismatch(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Continuity residual (18) between a segment's start and the previous segment's end."""
    A = end[3:12].reshape(3, 3).T @ start[3:12].reshape(3, 3)  # = I when the frames agree
    rot = 0.5 * np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    return np.concatenate([start[0:3] - end[0:3], rot, start[12:24] - end[12:24]])


class MultipleShooting:
    """Newton on all segment starts at once; keeps its Jacobian between calls while it stays good."""

    def __init__(self, n_nodes: int, length: float) -> None:
        self.N = n_nodes
        self.L = length
        self._J: np.ndarray | None = None
        self._key: tuple[int, float] | None = None
        # finite-difference scales of the 18 segment unknowns and of g
        self._scale18 = np.array([length] * 3 + [1.0] * 3 + [1.0] * 3 + [length] * 3 + [1.0] * 6)
        self._scale6 = np.array([1.0] * 3 + [length] * 3)
        self.info = SolveInfo()  # residual: the tip's (N and N m); evaluations: segment integrations

    def invalidate(self) -> None:
        """Force a fresh Jacobian at the next solve."""
        self._J = None

    @staticmethod
    def _base(g: np.ndarray) -> np.ndarray:
        y = np.zeros(NY)
        y[3] = y[7] = y[11] = 1.0  # R(0) = I; r = q = w = 0 at the base (eq. 16)
        y[12:18] = g
        return y

    def solve(self, rod: RodStruct, hist: np.ndarray, g: np.ndarray, guess: np.ndarray, segments: int,
              tol: float, maxit: int, Y: np.ndarray, S: np.ndarray) -> int:
        """Solve the step from g = (n(0), m(0)) and node states ``guess`` ((N+1) x 24, e.g. the last step).

        On return g holds n(0), m(0), Y and S the state (as single shooting fills them). Returns 0 when
        the tip residual and every continuity residual are within tol, 1 at the iteration limit, 2 when
        Newton stalls, 3 on a non-finite integration, 4 on a converged state with stretch v3 <= 0.
        """
        N = self.N
        b = np.unique(np.round(np.linspace(0, N, segments + 1)).astype(int))
        M = len(b) - 1
        if self._key != (M, rod.c0):
            self._J, self._key = None, (M, rod.c0)
        starts = [self._base(g)] + [np.array(guess[k], dtype=float) for k in b[1:-1]]
        n_unknown = 6 + 18 * (M - 1)
        counts = {"integrations": 0, "jacobians": 0}

        def segment(j: int, y0: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
            counts["integrations"] += 1
            return integrate_range(rod, hist, y0, int(b[j]), int(b[j + 1]))

        def residual(starts: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray], bool]:
            F = np.empty(n_unknown)
            ends = []
            for j in range(M):
                end, res, ok = segment(j, starts[j])
                if not ok:
                    return F, ends, False
                ends.append(end)
                F[18 * j: 18 * j + 18] = _mismatch(starts[j + 1], end) if j < M - 1 else 0.0
                if j == M - 1:
                    F[18 * j: 18 * j + 6] = res
            return F, ends, True

        def jacobian(starts: list[np.ndarray], ends: list[np.ndarray], F: np.ndarray) -> np.ndarray:
            counts["jacobians"] += 1
            J = np.zeros((n_unknown, n_unknown))
            for j in range(M):  # unknowns of segment j's start: columns c0j .. c0j + width
                width = 6 if j == 0 else 18
                col0 = 0 if j == 0 else 6 + 18 * (j - 1)
                row_next = 18 * j  # the equations segment j's end enters (continuity j, or the tip)
                nrow = 18 if j < M - 1 else 6
                for c in range(width):
                    if j == 0:
                        gg = starts[0][12:18].copy()
                        h = 1e-7 * (abs(gg[c]) + 1e-2 * self._scale6[c])
                        gg[c] += h
                        yp = self._base(gg)
                    else:
                        d = np.zeros(18)
                        val = abs(starts[j][c if c < 3 else c + 6]) if (c < 3 or c >= 6) else 0.0
                        h = 1e-7 * (val + 1e-2 * self._scale18[c])
                        d[c] = h
                        yp = _perturb(starts[j], d)
                        # its own continuity equation (against the previous end)
                        J[18 * (j - 1): 18 * j, col0 + c] = (_mismatch(yp, ends[j - 1]) - F[18 * (j - 1): 18 * j]) / h
                    end, res, ok = segment(j, yp)
                    if not ok:
                        raise FloatingPointError
                    new = _mismatch(starts[j + 1], end) if j < M - 1 else res
                    J[row_next: row_next + nrow, col0 + c] = (new - F[row_next: row_next + nrow]) / h
            return J

        def update(starts: list[np.ndarray], dx: np.ndarray, lam: float) -> list[np.ndarray]:
            out = [self._base(starts[0][12:18] + lam * dx[0:6])]
            for j in range(1, M):
                out.append(_perturb(starts[j], lam * dx[6 + 18 * (j - 1): 6 + 18 * j]))
            return out

        def converged(F: np.ndarray) -> bool:
            tip = F[18 * (M - 1): 18 * (M - 1) + 6]
            return bool(np.linalg.norm(tip) <= tol and np.abs(F[: 18 * (M - 1)]).max(initial=0.0) <= tol)

        status, it = 1, 0
        F, ends, ok = residual(starts)
        if not ok:
            status = 3
        else:
            f = float(np.linalg.norm(F))
            fresh = False
            while not converged(F):
                if it >= maxit:
                    status = 1
                    break
                try:
                    if self._J is None:
                        self._J = jacobian(starts, ends, F)
                        fresh = True
                    dx = np.linalg.solve(self._J, -F)
                except (np.linalg.LinAlgError, FloatingPointError):
                    if fresh:
                        status = 3
                        break
                    self._J = None
                    continue
                lam, accepted = 1.0, False
                for _ in range(12):  # Armijo backtracking on |F|
                    trial = update(starts, dx, lam)
                    Fn, ends_n, ok = residual(trial)
                    fn = float(np.linalg.norm(Fn)) if ok and np.all(np.isfinite(Fn)) else math.inf
                    if fn <= (1.0 - 1e-4 * lam) * f:
                        accepted = True
                        break
                    lam *= 0.5
                it += 1
                if not accepted:
                    if fresh:
                        status = 2
                        break
                    self._J = None  # stale Jacobian: refresh and retry
                    continue
                slow = fn > 0.3 * f
                starts, ends, F, f = trial, ends_n, Fn, fn
                fresh = False
                if slow:
                    self._J = None
            else:
                status = 0
        info = self.info
        info.jacobians, info.evaluations, info.min_stretch, info.stretch_row = counts["jacobians"], counts[
            "integrations"], math.nan, 0
        info.overflows = int(status == 3)
        if status == 3 and it == 0:
            info.iterations, info.residual = 0, math.inf
            return 3
        for j in range(M):  # the state of the last accepted iterate, as single shooting reports it
            integrate_range(rod, hist, starts[j], int(b[j]), int(b[j + 1]), Y, S)
        g[:] = starts[0][12:18]
        tip = F[18 * (M - 1): 18 * (M - 1) + 6]
        info.iterations, info.residual = it, float(np.linalg.norm(tip))
        info.min_stretch, info.stretch_row = min_stretch(S)
        if status == 0 and not info.min_stretch > 0.0:
            status = 4  # converged outside the model (stretch v3 <= 0), as sa_solve reports it
        return status

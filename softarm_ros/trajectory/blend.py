"""Quintic (minimum-jerk) blends: the smoothing every set-point generator is built from.

A quintic polynomial is the lowest-order polynomial that meets position, velocity and acceleration
at both ends of a segment, so a chain of them is continuous in all three (C2). The rest-to-rest
case is the minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵.
"""

from __future__ import annotations

import numpy as np

__all__ = ["QuinticSegment", "smoothstep5"]


def smoothstep5(tau: float) -> tuple[float, float, float]:
    """Return s, ds/dτ, d²s/dτ² of the minimum-jerk step s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, clamped to [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


class QuinticSegment:
    """A 3-D quintic on [t0, t0 + T] meeting given position, velocity, acceleration at both ends."""

    def __init__(
        self,
        t0: float,
        duration: float,
        p0: np.ndarray,
        v0: np.ndarray,
        a0: np.ndarray,
        p1: np.ndarray,
        v1: np.ndarray,
        a1: np.ndarray,
    ) -> None:
        if not duration > 0.0:
            raise ValueError(f"quintic segment needs a positive duration, got {duration}")
        self.t0 = float(t0)
        self.duration = float(duration)
        T = self.duration
        p0, v0, a0, p1, v1, a1 = (np.asarray(x, dtype=float).reshape(3) for x in (p0, v0, a0, p1, v1, a1))
        # Coefficients of p(τ) = Σ c_j τ^j with τ = t - t0 (standard closed form of the quintic Hermite).
        dp = p1 - p0
        c0, c1, c2 = p0, v0, 0.5 * a0
        c3 = (20.0 * dp - (8.0 * v1 + 12.0 * v0) * T - (3.0 * a0 - a1) * T**2) / (2.0 * T**3)
        c4 = (-30.0 * dp + (14.0 * v1 + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1) * T**2) / (2.0 * T**4)
        c5 = (12.0 * dp - 6.0 * (v1 + v0) * T + (a1 - a0) * T**2) / (2.0 * T**5)
        self._c = np.stack([c0, c1, c2, c3, c4, c5])  # (6, 3)
        self._cols = [tuple(float(x) for x in self._c[:, i]) for i in range(3)]  # per axis, for sample()

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return position, velocity, acceleration at t (clamped to the segment).

        Evaluated per axis in Python floats, which round exactly as numpy's element-wise operations on
        the (6, 3) coefficients would, at a fraction of their call cost.
        """
        tau = min(max(t - self.t0, 0.0), self.duration)
        p, v, a = [], [], []
        for c0, c1, c2, c3, c4, c5 in self._cols:
            p.append(c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))))
            v.append(c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5))))
            a.append(2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5)))
        return np.array(p), np.array(v), np.array(a)

"""Pressure allocation: from the commanded tip force F_z (and tip moment) to three chamber pressures.

The tip load of the chambers (eq. 5), in the tip (body) frame, is linear in the pressures:
F_z = Σ A_i P_i, M = Σ p_i × (A_i P_i e3), i.e. M_x = Σ A_i p_iy P_i, M_y = −Σ A_i p_ix P_i.
:class:`ChamberMap` holds that 3×3 map (F_z, M_x, M_y) ← (P1, P2, P3).

Both modes respect a per-chamber box [lo_i, hi_i] (the pressure limits intersected with what the
slew rate allows this period) and say when they cannot meet the command. The axial force has
priority (it is the position loop): first the pressures closest to equal that produce F_z inside the
box, then the largest step s ∈ [0, 1] from there towards the commanded moment that stays inside it
(s < 1: the moment is not met, and ``moment_fraction`` says how far it got).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Allocation", "ChamberMap", "chamber_positions"]


def chamber_positions(offset: float) -> np.ndarray:
    """Return the chamber centres p_1..p_3 of eq. 10 (rows, body frame, m)."""
    d = float(offset)
    s3 = math.sqrt(3.0) / 2.0
    return np.array([[-d, 0.0, 0.0], [0.5 * d, s3 * d, 0.0], [0.5 * d, -s3 * d, 0.0]])


@dataclass(frozen=True)
class Allocation:
    """Chamber pressures and how well they meet the command."""

    pressure: np.ndarray  # (3,) Pa gauge, inside the box
    fz: float  # axial force they produce, N
    moment: np.ndarray  # (2,) M_x, M_y they produce (body frame), N m
    fz_met: bool  # the commanded F_z is produced (to 1e-9 relative)
    moment_fraction: float  # share of the way from the force-only pressures to the commanded moment (1 = met)


class ChamberMap:
    """The chamber map B: (F_z, M_x, M_y) = B P, with its inverse (eq. 5 and 10)."""

    def __init__(self, areas: np.ndarray, positions: np.ndarray) -> None:
        self.areas = np.asarray(areas, dtype=float).reshape(3)
        self.positions = np.asarray(positions, dtype=float).reshape(3, 3)
        p = self.positions
        self._area_sum = float(self.areas.sum())
        self.B = np.vstack([self.areas, self.areas * p[:, 1], -self.areas * p[:, 0]])
        self.has_moment = abs(np.linalg.det(self.B)) > 1e-300 and float(np.max(np.abs(p[:, :2]))) > 0.0
        self.B_inv = np.linalg.inv(self.B) if self.has_moment else None

    def wrench(self, pressure: np.ndarray) -> np.ndarray:
        """Return (F_z, M_x, M_y) of the given pressures."""
        return self.B @ np.asarray(pressure, dtype=float)

    def _fill(self, fz: float, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, bool]:
        """Pressures as equal as the box allows with Σ A_i P_i = fz (P_i = clip(c, lo_i, hi_i))."""
        a = self.areas
        c = fz / self._area_sum
        if lo[0] <= c <= hi[0] and lo[1] <= c <= hi[1] and lo[2] <= c <= hi[2]:
            return np.full(3, c), True  # the usual case: equal pressures fit
        f_lo, f_hi = float(a @ lo), float(a @ hi)
        if fz <= f_lo:
            return lo.copy(), fz >= f_lo - 1e-9 * max(1.0, abs(fz))
        if fz >= f_hi:
            return hi.copy(), fz <= f_hi + 1e-9 * max(1.0, abs(fz))
        # g(c) = Σ A_i clip(c, lo_i, hi_i) is piecewise linear and nondecreasing: find its segment.
        knots = np.unique(np.concatenate([lo, hi]))
        g = np.array([float(a @ np.clip(c, lo, hi)) for c in knots])
        j = int(np.searchsorted(g, fz, side="left"))
        j = min(max(j, 1), len(knots) - 1)
        c0, c1, g0, g1 = knots[j - 1], knots[j], g[j - 1], g[j]
        c = c1 if g1 == g0 else c0 + (fz - g0) * (c1 - c0) / (g1 - g0)
        return np.clip(c, lo, hi), True

    def equal(self, fz: float, lo: np.ndarray, hi: np.ndarray) -> Allocation:
        """The paper's equal pressures P_i = F_z / (3 A_i) (eq. 27), clipped into the box."""
        p, met = self._fill(float(fz), lo, hi)
        w = self.wrench(p)
        return Allocation(p, float(w[0]), w[1:].copy(), met, 1.0)

    def with_moment(self, fz: float, moment_xy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Allocation:
        """Solve (F_z, M_x, M_y) ← P with F_z first and the moment scaled down to fit the box."""
        p_f, met = self._fill(float(fz), lo, hi)
        mxy = np.asarray(moment_xy, dtype=float).reshape(2)
        if self.B_inv is None or not np.any(mxy):
            w = self.wrench(p_f)
            return Allocation(p_f, float(w[0]), w[1:].copy(), met, 1.0 if not np.any(mxy) else 0.0)
        # The force-only pressures may already carry a moment (a slew box around unequal pressures):
        # move from there towards the commanded moment, with zero net force (Σ A_i p_m,i = 0).
        m_f = self.wrench(p_f)[1:]
        p_m = self.B_inv @ np.array([0.0, mxy[0] - m_f[0], mxy[1] - m_f[1]])
        s = 1.0
        for i in range(3):
            if p_m[i] > 0.0:
                s = min(s, (hi[i] - p_f[i]) / p_m[i])
            elif p_m[i] < 0.0:
                s = min(s, (lo[i] - p_f[i]) / p_m[i])
        s = max(0.0, s)
        p = np.clip(p_f + s * p_m, lo, hi)  # the clip only removes round-off
        w = self.wrench(p)
        return Allocation(p, float(w[0]), w[1:].copy(), met, float(s))

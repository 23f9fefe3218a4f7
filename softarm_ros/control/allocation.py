"""Pressure allocation: from the commanded tip force F_z (and tip moment) to three chamber pressures.

The tip load of the chambers (eq. 5), in the tip (body) frame, is linear in the pressures:
F_z = Σ A_i P_i, M = Σ p_i × (A_i P_i e3), i.e. M_x = Σ A_i p_iy P_i, M_y = −Σ A_i p_ix P_i.
:class:`ChamberMap` holds that 3×3 map (F_z, M_x, M_y) ← (P1, P2, P3).

Both modes respect a per-chamber box [lo_i, hi_i] (the pressure limits intersected with what the
slew rate allows this period) and say when they cannot meet the command. The axial force has
priority (it is the position loop): first the pressures closest to equal that produce F_z inside the
box, then the largest step s ∈ [0, 1] from there towards the commanded moment that stays inside it
(s < 1: the moment is not met, and ``moment_fraction`` says how far it got). Both are computed by
the controller kernel (``_smc.c``: ``smc_allocate_equal``, ``smc_allocate_moment``); this class holds
the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arm import ArmParameters
from ._native import ALLOCATE_EQUAL, ALLOCATE_MOMENT, Params, address, vec

__all__ = ["Allocation", "ChamberMap"]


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
        self.native = Params()
        self.fill(self.native)
        self._address = address(self.native)

    @classmethod
    def of(cls, arm: ArmParameters) -> ChamberMap:
        """The map of an arm's three chambers.

        Parameters
        ----------
        arm : the chamber areas A_i and centres p_i (eq. 10) of ``ArmParameters``.

        Returns
        -------
        The chamber map.
        """
        return cls(arm.chamber_areas, arm.chamber_positions)

    def wrench(self, pressure: np.ndarray) -> np.ndarray:
        """Return (F_z, M_x, M_y) of the given pressures."""
        return self.B @ np.asarray(pressure, dtype=float)

    def fill(self, P: Params) -> None:
        """Write the map into the kernel's parameter structure."""
        P.areas[:] = list(map(float, self.areas))
        P.area_sum = self._area_sum
        P.B[:] = list(map(float, self.B.reshape(9)))
        P.B_inv[:] = [0.0] * 9 if self.B_inv is None else list(map(float, self.B_inv.reshape(9)))
        P.has_moment = int(self.B_inv is not None)

    def equal(self, fz: float, lo: np.ndarray, hi: np.ndarray) -> Allocation:
        """The paper's equal pressures P_i = F_z / (3 A_i) (eq. 27), clipped into the box."""
        lo, hi, p, w = vec(lo), vec(hi), np.empty(3), np.empty(3)
        met = ALLOCATE_EQUAL(self._address, float(fz), lo, hi, p, w)
        return Allocation(p, float(w[0]), w[1:].copy(), bool(met), 1.0)

    def with_moment(self, fz: float, moment_xy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Allocation:
        """Solve (F_z, M_x, M_y) ← P with F_z first and the moment scaled down to fit the box."""
        mxy, lo, hi, p, w = vec(moment_xy, 2), vec(lo), vec(hi), np.empty(3), np.empty(3)
        met, fraction = ALLOCATE_MOMENT(self._address, float(fz), mxy, lo, hi, p, w)
        return Allocation(p, float(w[0]), w[1:].copy(), bool(met), float(fraction))

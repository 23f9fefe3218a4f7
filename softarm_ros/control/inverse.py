"""Inverse statics (no ROS): the three chamber pressures whose static tip is at a given point (docs/model.md,
"Inverse statics").

The forward map is the static Cosserat model, P -> r_L(P) (eq. 2, 7, 11-12 with the tip conditions of docs/model.md
"Boundary conditions", c0 = 0). The inverse is the bounded least-squares problem

    min_P |r_L(P) - r_target|^2,   p_min <= P_i <= p_max

solved by scipy's trust-region reflective method on the pressures scaled to [0, 1], with the model's Jacobian
dr_L/dP by forward differences (three static solves). Three pressures and three coordinates: inside the workspace
the minimum is zero (the target reached); outside it the minimiser's tip is the nearest reachable point (locally:
a start from the nearest of a coarse grid of the pressure cube makes it the global one in practice).

The model comes in as anything with ``statics(pressure)`` returning a result whose ``state.tip_position`` is the
tip (``CosseratArm``, ``ConstantCurvatureArm``), or a plain function P -> r_L; the controller never imports the
model (docs/architecture.md, "Layers").
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..errors import ConfigError

__all__ = ["TOLERANCE", "InverseResult", "TipMap", "jacobian", "solve", "tip_map"]

#: a target counts as reached when the static tip of the answer is this close (m; docs/model.md, "Inverse statics")
TOLERANCE = 1e-7
#: forward-difference step of the Jacobian, as a fraction of the pressure range (100 Pa of 100 kPa)
FD_STEP = 1e-3
#: points per axis of the coarse pressure grid a cold start picks its start from
START_GRID = 4
#: chord-Newton iterations of a warm start before the bounded least squares takes over
NEWTON_ITERATIONS = 6

TipMap = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class InverseResult:
    """An inverse-statics answer: pressures (Pa), their static tip (m, base frame), its distance to the target."""

    pressures: np.ndarray
    tip: np.ndarray
    target: np.ndarray
    residual_m: float
    reachable: bool
    evaluations: int

    @property
    def nearest(self) -> np.ndarray:
        """The nearest reachable point found: the tip of the answer (the target itself when reachable)."""
        return self.tip

    def as_dict(self) -> dict[str, Any]:
        """The JSON form of ``softarm inverse --json``."""
        return {
            "reachable": self.reachable,
            "pressures": self.pressures.tolist(),
            "tip": self.tip.tolist(),
            "target": self.target.tolist(),
            "residual_m": self.residual_m,
            "nearest": self.tip.tolist(),
            "evaluations": self.evaluations,
        }


def tip_map(model: Any) -> TipMap:
    """The forward map P -> r_L of a static model (``statics(P).state.tip_position``) or of a function."""
    statics = getattr(model, "statics", None)
    if statics is None:
        if not callable(model):
            raise TypeError(f"expected a static model (with statics()) or a function, got {type(model).__name__}")
        return model

    def forward(p: np.ndarray) -> np.ndarray:
        return np.array(statics([float(x) for x in p]).state.tip_position, dtype=float)

    return forward


def jacobian(forward: TipMap, pressure: Sequence[float], step: float, tip: np.ndarray | None = None) -> np.ndarray:
    """dr_L/dP (m/Pa, 3 x 3) by forward differences of ``step`` Pa (backward where P + step is out of range is
    the caller's business: the step's sign is kept)."""
    p = np.asarray(pressure, dtype=float)
    r0 = forward(p) if tip is None else tip
    J = np.empty((3, 3))
    for i in range(3):
        q = p.copy()
        q[i] += step
        J[:, i] = (forward(q) - r0) / step
    return J


def _newton(
    tip_of: Callable[[np.ndarray], np.ndarray], x: np.ndarray, r: np.ndarray, tolerance: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The fast path from a warm start: Newton's chord method (the Jacobian of the start, kept) on the scaled
    pressures, each iterate kept in the cube; the answer once its tip is within 1e-3 ``tolerance``, else None."""
    f = tip_of(x) - r
    J = np.empty((3, 3))
    for i in range(3):
        q = x.copy()
        step = FD_STEP if q[i] + FD_STEP <= 1.0 else -FD_STEP
        q[i] += step
        J[:, i] = (tip_of(q) - r - f) / step
    try:
        lu = np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return None
    for _ in range(NEWTON_ITERATIONS):
        if float(np.linalg.norm(f)) <= 1e-3 * tolerance:
            return x, f + r
        x = np.clip(x - lu @ f, 0.0, 1.0)
        f = tip_of(x) - r
    return (x, f + r) if float(np.linalg.norm(f)) <= 1e-3 * tolerance else None


def _check(target: Sequence[float] | np.ndarray, bounds: tuple[float, float]) -> tuple[np.ndarray, float, float]:
    r = np.asarray(target, dtype=float).reshape(-1)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise ConfigError(f"inverse statics: the target must be 3 finite numbers x y z (m), got {list(r)}")
    lo, hi = float(bounds[0]), float(bounds[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ConfigError(
            f"inverse statics: the pressure bounds (controller.p_min, controller.p_max) = [{lo:g}, {hi:g}] Pa must be "
            "finite with p_min < p_max"
        )
    return r, lo, hi


def solve(
    target: Sequence[float] | np.ndarray,
    model: Any,
    bounds: tuple[float, float] = (0.0, 100e3),
    warm_start: Sequence[float] | np.ndarray | None = None,
    tolerance: float = TOLERANCE,
) -> InverseResult:
    """The pressures in [p_min, p_max]^3 whose static tip is nearest ``target`` (m, base frame).

    Parameters
    ----------
    target : the tip position wanted, m, base frame.
    model : a static model (``CosseratArm``, ``ConstantCurvatureArm``) or a function P -> r_L.
    bounds : (p_min, p_max), Pa gauge (``controller.p_min``, ``controller.p_max``).
    warm_start : pressures to start from (the last answer); None: the nearest of a coarse grid of the cube.
    tolerance : the distance (m) under which the target counts as reached.

    Returns
    -------
    :class:`InverseResult`; unreachable targets are not an error (``reachable`` False, ``tip`` the nearest point).
    """
    r, lo, hi = _check(target, bounds)
    forward = tip_map(model)
    span = hi - lo
    count = 0

    def tip_of(x: np.ndarray) -> np.ndarray:
        nonlocal count
        count += 1
        return forward(lo + span * np.clip(x, 0.0, 1.0))

    if warm_start is not None:
        done = _newton(tip_of, np.clip((np.asarray(warm_start, dtype=float) - lo) / span, 0.0, 1.0), r, tolerance)
        if done is not None:
            pressures = lo + span * done[0]
            return InverseResult(pressures, done[1], r, float(np.linalg.norm(done[1] - r)), True, count)
    if warm_start is None:
        grid = np.linspace(0.0, 1.0, START_GRID)
        starts = [np.array(c) for c in itertools.product(grid, repeat=3)]
        x0 = min(starts, key=lambda x: float(np.sum((tip_of(x) - r) ** 2)))
    else:  # a warm start the fast path could not finish (a target outside, or on the boundary)
        x0 = np.clip((np.asarray(warm_start, dtype=float) - lo) / span, 0.0, 1.0)
    h = FD_STEP

    def fun(x: np.ndarray) -> np.ndarray:
        return tip_of(x) - r

    def jac(x: np.ndarray) -> np.ndarray:
        # step inward from the upper face, so that every evaluation stays inside the cube
        J = np.empty((3, 3))
        f0 = tip_of(x)
        for i in range(3):
            q = x.copy()
            step = h if q[i] + h <= 1.0 else -h
            q[i] += step
            J[:, i] = (tip_of(q) - f0) / step
        return J

    fit = least_squares(
        fun, x0, jac=jac, bounds=(0.0, 1.0), method="trf", xtol=1e-12, ftol=1e-15, gtol=1e-15, max_nfev=100
    )
    x = np.clip(fit.x, 0.0, 1.0)
    x[x < 1e-12], x[x > 1.0 - 1e-12] = 0.0, 1.0  # on a face: exactly the bound (100 kPa, not 99999.99999999999)
    pressures = lo + span * x
    tip = forward(pressures)
    residual = float(np.linalg.norm(tip - r))
    return InverseResult(pressures, tip, r, residual, residual <= tolerance, count + 1)

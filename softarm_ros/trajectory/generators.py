"""Tip set-point generators: set-point sequences, the paper's double sine, waypoint files.

Every generator is C2 in time (position, velocity and acceleration continuous) and returns all
three at any t (:class:`SetPoint`), because the control law (eq. 20) feeds r̈_des forward and
differentiates nothing. Times are simulation seconds from the start of the run.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import ScenarioError
from .blend import QuinticSegment, smoothstep5

__all__ = ["Circle", "DoubleSine", "SetPoint", "SetpointSequence", "Trajectory", "Waypoints"]

_ZERO = np.zeros(3)


class SetPoint(NamedTuple):
    """Desired tip position (m), velocity (m/s) and acceleration (m/s²), base frame.

    A named tuple: immutable, and cheap to build, as the closed loop builds one a period while the set-point moves
    (docs/benchmarks.md, "Set-point construction")."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class Trajectory:
    """Base class: a set-point as a function of time."""

    #: time (s) after which the set-point is constant, or inf
    end_time: float = math.inf

    def sample(self, t: float) -> SetPoint:
        """Return the set-point at time t."""
        raise NotImplementedError

    def events(self) -> list[tuple[float, float]]:
        """Return (start, end) of each commanded move, for the acceptance metrics and plots."""
        return []


def _held_point(position: np.ndarray) -> SetPoint:
    """A set-point at rest at ``position`` whose arrays are read-only (so it can be returned many times)."""
    arrays = [np.array(position, dtype=float), np.zeros(3), np.zeros(3)]
    for a in arrays:
        a.setflags(write=False)
    return SetPoint(*arrays)


def _vec3(value: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{what}: expected 3 finite numbers [x, y, z], got {value!r}")
    return arr


class SetpointSequence(Trajectory):
    """Steps between held set-points, each smoothed by a quintic (minimum-jerk) blend.

    Step i starts at ``T_i = t0 + Σ_{j<i} hold_j``; the set-point moves from the previous point to
    ``points[i]`` during ``[T_i, T_i + blend]`` and rests there until ``T_i + hold_i``.
    ``blend = 0`` gives raw steps (position discontinuous, velocity and acceleration zero), the
    paper's Fig. 7 input.
    """

    def __init__(
        self,
        start: np.ndarray,
        points: Sequence[np.ndarray],
        holds: Sequence[float],
        blend: float = 0.3,
        t0: float = 0.0,
    ) -> None:
        if len(points) != len(holds) or not points:
            raise ScenarioError("trajectory.points: need at least one point, each with a hold time")
        if blend < 0.0 or t0 < 0.0:
            raise ScenarioError(f"trajectory: blend ({blend}) and t0 ({t0}) must be >= 0")
        self.start = _vec3(start, "trajectory.start")
        self.points = [_vec3(p, f"trajectory.points[{i}]") for i, p in enumerate(points)]
        self.holds = [float(h) for h in holds]
        for i, h in enumerate(self.holds):
            if not (math.isfinite(h) and h > 0.0 and h >= blend):
                raise ScenarioError(f"trajectory.points[{i}].hold = {h!r}: must be finite and >= blend ({blend} s)")
        self.blend = float(blend)
        self.t0 = float(t0)
        self.step_times = [self.t0 + sum(self.holds[:i]) for i in range(len(self.points))]
        self.end_time = self.step_times[-1] + self.blend
        zero = _ZERO
        self._segments = []
        prev = self.start
        for ts, p in zip(self.step_times, self.points):
            seg = QuinticSegment(ts, self.blend, prev, zero, zero, p, zero, zero) if self.blend > 0 else None
            self._segments.append((ts, prev, p, seg))
            prev = p
        self._start_point = _held_point(self.start)
        self._held = [_held_point(p) for p in self.points]

    def sample(self, t: float) -> SetPoint:
        """Return the set-point at time t (a held point is one shared, read-only SetPoint)."""
        held = self._start_point
        for (ts, _p_from, _p_to, seg), point in zip(self._segments, self._held):
            if t < ts:
                break
            if seg is not None and t < ts + self.blend:
                return SetPoint(*seg.sample(t))
            held = point
        return held

    def events(self) -> list[tuple[float, float]]:
        """Return (step start, hold end) of every step."""
        return [(ts, ts + h) for ts, h in zip(self.step_times, self.holds)]


class DoubleSine(Trajectory):
    """The paper's tracking input (section 5.2), preceded by the positioning move from home.

    z_ds(τ) = z0 + a (sin(2πτ/T1 + 3π/2) + sin(2πτ/T2 + 3π/2)), z0 = 0.2, a = 0.0125, T1 = 2, T2 = 3.

    How the two are joined: from ``t0`` the set-point moves rest-to-rest (minimum jerk, duration
    ``move``) from home to (0, 0, z0 − 2a) = (0, 0, 0.175), the double sine's lowest point. There
    z_ds has zero velocity but a non-zero acceleration a(ω1² + ω2²) = 0.178 m/s², so a plain
    concatenation would jump in acceleration (and a quintic that matched it over a 3 mm move would
    swing far outside the range). Instead the sine's clock τ starts at the end of the move and is
    faded in with a minimum-jerk weight b(τ) over ``fade`` seconds:
    z(τ) = z_start + b(τ)(z_ds(τ) − z_start). Since z_ds ≥ z_start, the faded set-point stays between
    the lowest point and the paper's curve, is C2 everywhere, and equals the paper's formula exactly
    for τ ≥ fade.
    """

    def __init__(
        self,
        home: np.ndarray,
        t0: float = 0.0,
        move: float = 2.0,
        fade: float = 1.0,
        z0: float = 0.2,
        amplitude: float = 0.0125,
        periods: tuple[float, float] = (2.0, 3.0),
        xy: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        if not (move > 0 and fade >= 0 and t0 >= 0):
            raise ScenarioError(f"trajectory: need move > 0, fade >= 0, t0 >= 0 (got {move}, {fade}, {t0})")
        if not all(p > 0 for p in periods) or len(periods) != 2:
            raise ScenarioError(f"trajectory.periods = {periods!r}: two positive periods (s)")
        self.home = _vec3(home, "trajectory.start")
        self.t0, self.move, self.fade = float(t0), float(move), float(fade)
        self.z0, self.amplitude = float(z0), float(amplitude)
        self.omegas = (2.0 * math.pi / periods[0], 2.0 * math.pi / periods[1])
        self.low = np.array([xy[0], xy[1], self.z0 - 2.0 * self.amplitude])
        self._low = tuple(map(float, self.low))  # as Python floats for sample() (numpy scalars cost more, same bits)
        self.sine_start = self.t0 + self.move  # τ = 0 of the double sine
        self._move = QuinticSegment(self.t0, self.move, self.home, _ZERO, _ZERO, self.low, _ZERO, _ZERO)

    def paper_z(self, tau: float) -> tuple[float, float, float]:
        """Return z_ds, ż_ds, z̈_ds of the paper's formula at its own time τ."""
        z, dz, ddz = self.z0, 0.0, 0.0
        for w in self.omegas:
            ph = w * tau + 1.5 * math.pi
            sin_ph = math.sin(ph)  # (once: z and z'' both take it)
            z += self.amplitude * sin_ph
            dz += self.amplitude * w * math.cos(ph)
            ddz -= self.amplitude * w * w * sin_ph
        return z, dz, ddz

    def sample(self, t: float) -> SetPoint:
        """Return the set-point at time t."""
        if t < self.sine_start:
            return SetPoint(*self._move.sample(t))  # (new arrays: nothing to copy)
        tau = t - self.sine_start
        z, dz, ddz = self.paper_z(tau)
        x_low, y_low, z_low = self._low
        if self.fade > 0.0 and tau < self.fade:
            b, db, ddb = smoothstep5(tau / self.fade)
            db, ddb = db / self.fade, ddb / self.fade**2
            d = z - z_low
            z, dz, ddz = z_low + b * d, db * d + b * dz, ddb * d + 2.0 * db * dz + b * ddz
        pos = np.array([x_low, y_low, z])
        return SetPoint(pos, np.array([0.0, 0.0, dz]), np.array([0.0, 0.0, ddz]))

    def events(self) -> list[tuple[float, float]]:
        """Return the positioning move and the tracking phase."""
        return [(self.t0, self.sine_start), (self.sine_start, math.inf)]


class Waypoints(Trajectory):
    """Waypoints (t, x, y, z) joined by quintic Hermite segments: C2, through every waypoint.

    Knot velocities and accelerations come from a cubic spline through the waypoints with zero
    end velocities (scipy's ``CubicSpline``, clamped); the first and last knot get zero velocity
    and acceleration, so the set-point starts and ends at rest and holds the end points outside
    the file's time range.
    """

    def __init__(self, times: Sequence[float], positions: Sequence[np.ndarray]) -> None:
        from scipy.interpolate import CubicSpline

        t = np.asarray(times, dtype=float)
        p = np.asarray(positions, dtype=float)
        if t.ndim != 1 or len(t) < 2 or p.shape != (len(t), 3):
            raise ScenarioError("trajectory waypoints: need at least two rows of t, x, y, z")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ScenarioError("trajectory waypoints: every value must be a finite number")
        if np.any(np.diff(t) <= 0.0) or t[0] < 0.0:
            raise ScenarioError("trajectory waypoints: times must start at >= 0 and strictly increase")
        self.times, self.positions = t, p
        if len(t) == 2:
            vel = np.zeros_like(p)
            acc = np.zeros_like(p)
        else:
            spline = CubicSpline(t, p, axis=0, bc_type="clamped")
            vel, acc = spline(t, 1), spline(t, 2)
            vel[0] = vel[-1] = 0.0
            acc[0] = acc[-1] = 0.0
        self._segments = [
            QuinticSegment(t[i], t[i + 1] - t[i], p[i], vel[i], acc[i], p[i + 1], vel[i + 1], acc[i + 1])
            for i in range(len(t) - 1)
        ]
        self.end_time = float(t[-1])

    @classmethod
    def from_csv(cls, path: str | Path, start: np.ndarray | None = None) -> Waypoints:
        """Read ``t,x,y,z`` rows (a header line is allowed); ``start`` prepends a waypoint at t = 0."""
        path = Path(path)
        rows: list[list[float]] = []
        try:
            with path.open(encoding="utf-8", newline="") as fh:
                for lineno, row in enumerate(csv.reader(fh), start=1):
                    if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                        continue
                    try:
                        values = [float(x) for x in row]
                    except ValueError:
                        if not rows and lineno == 1:
                            continue  # header
                        raise ScenarioError(f"{path}:{lineno}: expected numbers t,x,y,z, got {row!r}") from None
                    if len(values) != 4:
                        raise ScenarioError(f"{path}:{lineno}: expected 4 columns t,x,y,z, got {len(values)}")
                    rows.append(values)
        except OSError as exc:
            raise ScenarioError(f"trajectory.file: cannot read {path} ({exc.strerror})") from None
        arr = np.asarray(rows, dtype=float).reshape(-1, 4)
        times, positions = list(arr[:, 0]), list(arr[:, 1:])
        if start is not None:
            if not times or times[0] <= 0.0:
                raise ScenarioError(f"{path}: with a start point the first waypoint time must be > 0")
            times.insert(0, 0.0)
            positions.insert(0, _vec3(start, "trajectory.start"))
        return cls(times, positions)

    def sample(self, t: float) -> SetPoint:
        """Return the set-point at time t (end points held outside the waypoint times)."""
        if t <= self.times[0]:
            return SetPoint(self.positions[0].copy(), np.zeros(3), np.zeros(3))
        if t >= self.times[-1]:
            return SetPoint(self.positions[-1].copy(), np.zeros(3), np.zeros(3))
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        p, v, a = self._segments[i].sample(t)
        return SetPoint(p, v, a)

    def events(self) -> list[tuple[float, float]]:
        """Return the waypoint intervals."""
        return [(float(a), float(b)) for a, b in zip(self.times[:-1], self.times[1:])]


def _ramp_integral(u: float) -> float:
    """The integral over [0, u] of the minimum-jerk step s (u in [0, 1]): 5u^4/2 - 3u^5 + u^6."""
    return u**4 * (2.5 + u * (-3.0 + u))


def _circle_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, e1, e2): the unit axis and a right-handed basis of the plane normal to it; e1 is base x projected on the
    plane (base y where the axis is along x), so that axis +z gives e1 = x, e2 = y."""
    n = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ n) * n
    e1 /= np.linalg.norm(e1)
    return n, e1, np.cross(n, e1)


class Circle(Trajectory):
    """A circle about ``axis`` through ``center`` of ``radius``, ``cycles`` times at ``period``, from rest to rest.

    From ``t0`` the set-point moves rest-to-rest (minimum jerk, ``move`` s) from the start to the circle's first
    point c + R e1; then the phase phi(tau) runs: its rate is faded in over ``blend`` s by the minimum-jerk step s,
    phi' = omega s(tau / b), held at omega = 2 pi / period, and faded out the same way, so that the whole path is C2
    and phi reaches exactly cycles 2 pi (the fades add omega b / 2 each: the constant part lasts
    cycles period - b). Closed forms, with u(phi) = cos phi e1 + sin phi e2 and u' = -sin phi e1 + cos phi e2:

        r = c + R u,   v = R phi' u',   a = R phi'' u' - R phi'^2 u
    """

    def __init__(
        self,
        start: np.ndarray,
        center: Sequence[float] | np.ndarray,
        radius: float,
        period: float,
        cycles: float = 1.0,
        axis: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
        t0: float = 0.0,
        move: float = 2.0,
        blend: float = 1.0,
    ) -> None:
        self.start = _vec3(start, "trajectory.start")
        self.center = _vec3(center, "trajectory.center")
        ax = _vec3(axis, "trajectory.axis")
        if not np.linalg.norm(ax) > 0.0:
            raise ScenarioError(f"trajectory.axis = {list(axis)}: must not be zero")
        if not (radius > 0 and period > 0 and cycles > 0 and move > 0 and blend >= 0 and t0 >= 0):
            raise ScenarioError(
                "trajectory: circle needs radius, period, cycles, move > 0 and blend, t0 >= 0 "
                f"(got {radius}, {period}, {cycles}, {move}, {blend}, {t0})"
            )
        if blend > cycles * period:
            raise ScenarioError(f"trajectory.blend = {blend}: at most cycles * period = {cycles * period} s")
        self.radius, self.period, self.cycles = float(radius), float(period), float(cycles)
        self.t0, self.move, self.blend = float(t0), float(move), float(blend)
        self.axis, self.e1, self.e2 = _circle_basis(ax)
        self._axes = [(float(self.center[i]), float(self.e1[i]), float(self.e2[i])) for i in range(3)]
        self.omega = 2.0 * math.pi / self.period
        self.circle_start = self.t0 + self.move
        self.steady = self.cycles * self.period - self.blend  # at full rate, between the fades
        self.circle_end = self.circle_start + self.blend + self.steady + self.blend
        self.end_time = self.circle_end
        first = self.center + self.radius * self.e1
        self._move = QuinticSegment(self.t0, self.move, self.start, _ZERO, _ZERO, first, _ZERO, _ZERO)
        self._first = _held_point(first)
        self._last = _held_point(self.point(self.cycles * 2.0 * math.pi)[0])

    def phase(self, tau: float) -> tuple[float, float, float]:
        """phi, phi', phi'' at time tau since the circle's start (the fades' closed forms)."""
        w, b = self.omega, self.blend
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if b > 0.0 and tau < b:
            u = tau / b
            s, ds, _ = smoothstep5(u)
            return w * b * _ramp_integral(u), w * s, w * ds / b
        if tau < b + self.steady:
            return w * b / 2.0 + w * (tau - b), w, 0.0
        total = self.cycles * 2.0 * math.pi
        rest = self.circle_end - self.circle_start - tau  # time left to the end
        if rest <= 0.0:
            return total, 0.0, 0.0
        u = rest / b
        s, ds, _ = smoothstep5(u)
        return total - w * b * _ramp_integral(u), w * s, -w * ds / b

    def point(self, phi: float, dphi: float = 0.0, ddphi: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration on the circle at phase phi and its rates (per axis in Python floats,
        as QuinticSegment.sample: the loop builds one a period)."""
        c, s = math.cos(phi), math.sin(phi)
        R = self.radius
        rv, ra1, ra2 = R * dphi, R * ddphi, R * dphi * dphi
        p, v, a = [], [], []
        for c0, e1, e2 in self._axes:
            u, du = c * e1 + s * e2, -s * e1 + c * e2
            p.append(c0 + R * u)
            v.append(rv * du)
            a.append(ra1 * du - ra2 * u)
        return np.array(p), np.array(v), np.array(a)

    def sample(self, t: float) -> SetPoint:
        """Return the set-point at time t."""
        if t < self.circle_start:
            return SetPoint(*self._move.sample(t)) if t > self.t0 else SetPoint(*self._move.sample(self.t0))
        if t >= self.circle_end:
            return self._last
        return SetPoint(*self.point(*self.phase(t - self.circle_start)))

    def events(self) -> list[tuple[float, float]]:
        """Return the positioning move, the blend-in, the circles at full rate and the blend-out."""
        a = self.circle_start
        return [
            (self.t0, a),
            (a, a + self.blend),
            (a + self.blend, a + self.blend + self.steady),
            (a + self.blend + self.steady, self.circle_end),
        ]

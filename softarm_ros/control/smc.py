"""The paper's PID sliding-mode tip controller (section 3; MODEL-NOTES "The control law in one frame").

Per update, in the base frame:

    e1 = r_L − r_des,  e2 = ṙ_L − ṙ_des                                   (eq. 18)
    σ = c1 e1 + c2 e2 + c3 ∫ e1 dt                                         (eq. 19)
    a = r̈_des + (1/c2)(−k1 σ − k2 sat(σ/φ) − c1 e2 − c3 e1)              (eq. 20, 23, 25)
    F_p = n_L − m_t G − F_known + m_t a                                    (eq. 20, 26)
    F_z = (R_Lᵀ F_p)_z,  P_i = F_z / (3 A_i)                              (eq. 27, "equal")

so that σ̇ = −k1 σ − k2 sat(σ/φ) (eq. 23). ``sat`` is eq. 21 as printed by default (σ itself for
|σ| < φ, sgn(σ) beyond: MODEL-NOTES errata) or ``clip(σ/φ, −1, 1)``. In ``orientation_hold`` the
tip moment that keeps the tip axis along +z is commanded too, the model's tip moment m_L fed forward:

    M = J_t(−k_pθ θ − k_dθ ω) + R_Lᵀ m_L + ω × J_t ω     (body frame, from the tip's moment balance)

and (F_z, M_x, M_y) is allocated through the 3×3 chamber map (allocation.py). Every command is
clipped to [p_min, p_max] and to the slew rate; the integral is frozen while the axial force is
saturated (anti-windup); a non-finite computation holds the last good command and is counted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError
from .allocation import Allocation, ChamberMap, chamber_positions
from .estimator import TipWrenchEstimator
from .rotations import rotation_vector

__all__ = ["ControllerSettings", "ControlOutput", "SlidingModeController", "TipMeasurement"]


@dataclass(frozen=True)
class ControllerSettings:
    """The controller's gains, limits and modes (``controller.*`` parameters)."""

    c1: float = 5.0
    c2: float = 0.1
    c3: float = 1.0
    k1: float = 500.0
    k2: float = 500.0
    phi: float = 10.0
    saturation: str = "printed"
    rate: float = 1000.0
    p_min: float = 0.0
    p_max: float = 100e3
    slew_rate: float = 1e7
    allocation: str = "equal"
    force_source: str = "plant"
    kp_theta: float = 400.0
    kd_theta: float = 40.0
    projection: str = "base_z"

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> ControllerSettings:
        """Build from validated flat parameters (``controller.c1`` ...); missing keys keep the defaults."""
        kwargs = {name: params[f"controller.{name}"] for name in cls.__dataclass_fields__
                  if f"controller.{name}" in params}
        settings = cls(**kwargs)
        if not settings.p_min < settings.p_max:
            raise ConfigError(f"controller.p_min = {settings.p_min:g} must be below controller.p_max = "
                              f"{settings.p_max:g} (Pa)")
        return settings


@dataclass
class TipMeasurement:
    """What the controller sees of the arm at one instant (base frame, SI)."""

    t: float
    position: np.ndarray  # r_L, m
    rotation: np.ndarray  # R_L (3x3)
    velocity: np.ndarray  # ṙ_L, m/s
    angular_velocity: np.ndarray  # R_L ω_L, rad/s
    force: np.ndarray | None = None  # n_L (plant state or a sensor), N
    moment: np.ndarray | None = None  # m_L, N m
    pressure: np.ndarray | None = None  # measured chamber pressures, Pa


@dataclass
class ControlOutput:
    """One controller update: the command and the internals for logging and plots."""

    t: float
    pressure: np.ndarray  # (3,) commanded chamber pressures, Pa, always inside [p_min, p_max]
    e1: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(3))
    integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))  # F_p, base frame
    fz_cmd: float = 0.0  # (R_Lᵀ F_p)_z, N
    fz: float = 0.0  # axial force of the allocated pressures, N
    moment_cmd: np.ndarray = field(default_factory=lambda: np.zeros(2))  # M_x, M_y body, N m
    moment_fraction: float = 1.0
    saturated: bool = False  # the axial force could not be met (limits or slew): integral frozen
    nonfinite: int = 0  # non-finite computations so far (each held the last good command)
    updated: bool = True  # False when the command was held (not this controller's period)


_MIN_AXIS_Z = 0.2  # cos(78 deg): below it the tip axis is too tilted to set the height by the axial force


def _sat_printed(x: np.ndarray, phi: float) -> np.ndarray:
    """Eq. 21 as printed: σ itself where |σ| < φ, sgn(σ) elsewhere (MODEL-NOTES errata)."""
    return np.where(np.abs(x) < phi, x, np.sign(x))


def _sat_clip(x: np.ndarray, phi: float) -> np.ndarray:
    """The continuous boundary-layer saturation clip(σ/φ, −1, 1)."""
    return np.clip(x / phi, -1.0, 1.0)


class SlidingModeController:
    """PID sliding-mode position control of the tip (extension mode), at its own rate."""

    def __init__(self, settings: ControllerSettings, params: Mapping[str, Any]) -> None:
        self.settings = settings
        s = settings
        self.period = 1.0 / s.rate
        self.tip_mass = float(params["arm.tip_mass"])
        self.tip_inertia = np.asarray(params["arm.tip_inertia"], dtype=float)
        self.gravity = np.asarray(params["arm.gravity"], dtype=float)
        area = math.pi * float(params["arm.chamber_radius"]) ** 2
        if area <= 0.0:
            raise ConfigError("controller: arm.chamber_radius is 0 (a plain rod has no chambers to control)")
        self.chambers = ChamberMap(np.full(3, area), chamber_positions(float(params["arm.chamber_offset"])))
        if s.allocation == "orientation_hold" and not self.chambers.has_moment:
            raise ConfigError("controller.allocation = orientation_hold needs arm.chamber_offset > 0")
        self._sat = _sat_printed if s.saturation == "printed" else _sat_clip
        self.estimator = TipWrenchEstimator(params) if s.force_source == "estimate" else None
        self.known_force = np.zeros(3)  # F_known: a measured external tip force (base frame), if any
        self.known_moment = np.zeros(3)
        self.reset()

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> SlidingModeController:
        """Build from flat validated parameters (``controller.*`` and the nominal ``arm.*``)."""
        return cls(ControllerSettings.from_config(params), params)

    def reset(self, pressure: np.ndarray | None = None) -> None:
        """Forget the integral and the schedule; hold ``pressure`` (default p_min) until the first update."""
        s = self.settings
        p0 = np.zeros(3) if pressure is None else np.asarray(pressure, dtype=float)
        if not np.all(np.isfinite(p0)):
            p0 = np.zeros(3)
        self.integral = np.zeros(3)
        self.nonfinite = 0
        self.updates = 0
        self._t_first: float | None = None
        self._t_last: float | None = None
        self.last = ControlOutput(t=-math.inf, pressure=np.clip(p0, s.p_min, s.p_max), updated=False)

    def due(self, t: float) -> bool:
        """Whether t is on the controller's own period (the first call always is)."""
        if self._t_first is None:
            return True
        return t >= self._t_first + self.updates * self.period - 1e-9 * self.period

    def hold(self, t: float, pressure: np.ndarray | None = None) -> ControlOutput:
        """Command ``pressure`` (default zero) at t without an update: the integral is held, not integrated over
        the hold, and the next update slews from ``pressure`` (the estop; docs/graph.md)."""
        p = np.zeros(3) if pressure is None else np.asarray(pressure, dtype=float)
        self._t_last = t
        if self._t_first is not None:
            self.updates = int(math.floor((t - self._t_first) / self.period + 1e-9)) + 1
        self.last = ControlOutput(**{**self.last.__dict__, "t": t, "pressure": p.copy(), "updated": False,
                                     "integral": self.integral.copy()})
        return self.last

    def update(self, meas: TipMeasurement, r_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray) -> ControlOutput:
        """Return the command at meas.t: a new one on the controller's period, else the held one."""
        if not self.due(meas.t):
            held = self.last
            return ControlOutput(**{**held.__dict__, "updated": False, "t": meas.t})
        if self._t_first is None:
            self._t_first = meas.t
        # next period index after this update (skips periods shorter than the caller's step)
        self.updates = int(math.floor((meas.t - self._t_first) / self.period + 1e-9)) + 1
        try:
            out = self._compute(meas, r_des, v_des, a_des)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError, ZeroDivisionError):
            out = None
        if out is None or not np.all(np.isfinite(out.pressure)):
            self.nonfinite += 1
            held = self.last
            out = ControlOutput(**{**held.__dict__, "t": meas.t, "nonfinite": self.nonfinite, "updated": True})
            self.last = out
            return out
        self.last = out
        return out

    def _compute(self, meas: TipMeasurement, r_des: np.ndarray, v_des: np.ndarray,
                 a_des: np.ndarray) -> ControlOutput | None:
        s = self.settings
        r, R = np.asarray(meas.position, float), np.asarray(meas.rotation, float)
        v, w = np.asarray(meas.velocity, float), np.asarray(meas.angular_velocity, float)
        r_des, v_des, a_des = (np.asarray(x, float) for x in (r_des, v_des, a_des))
        if self.estimator is not None:
            n_L, m_L = self.estimator.estimate(r, R, v, w, a_des, meas.pressure)
        elif meas.force is None:
            return None  # force_source = plant but the measurement carries no n_L: hold
        else:
            n_L = np.asarray(meas.force, float)
            m_L = np.zeros(3) if meas.moment is None else np.asarray(meas.moment, float)
        # Non-finite inputs propagate into F_p (every input enters it), checked once below.

        dt = 0.0 if self._t_last is None else max(0.0, meas.t - self._t_last)
        e1 = r - r_des  # eq. 18
        e2 = v - v_des
        integral = self.integral + e1 * dt
        sigma = s.c1 * e1 + s.c2 * e2 + s.c3 * integral  # eq. 19
        accel = a_des + (-s.k1 * sigma - s.k2 * self._sat(sigma, s.phi) - s.c1 * e2 - s.c3 * e1) / s.c2  # eq. 20/25
        F_p = n_L - self.tip_mass * self.gravity - self.known_force + self.tip_mass * accel  # eq. 20/26
        if s.projection == "tip_axis":
            fz_cmd = float(R[:, 2] @ F_p)  # (R_Lᵀ F_p)_z, MODEL-NOTES' form
        else:  # "base_z": the axial force whose z-component is F_p,z (tip height exact whatever the tilt)
            fz_cmd = float(F_p[2]) / max(float(R[2, 2]), _MIN_AXIS_Z)
        if not (math.isfinite(fz_cmd) and math.isfinite(float(sigma.sum())) and math.isfinite(float(F_p.sum()))):
            return None

        # the box this period: limits ∩ slew
        prev = self.last.pressure
        step = s.slew_rate * (self.period if self._t_last is None else max(dt, 1e-12))
        lo = np.maximum(s.p_min, prev - step)
        hi = np.minimum(s.p_max, prev + step)
        if s.allocation == "orientation_hold":
            w_b = R.T @ w
            theta = rotation_vector(R)  # tilt of the tip from the base axis, body = base for R's own axis
            J = self.tip_inertia
            m_cmd = J * (-s.kp_theta * theta - s.kd_theta * w_b) + R.T @ (m_L - self.known_moment) \
                + np.cross(w_b, J * w_b)
            m_xy = m_cmd[:2]
            if not math.isfinite(float(m_xy.sum())):
                return None
            alloc: Allocation = self.chambers.with_moment(fz_cmd, m_xy, lo, hi)
        else:
            m_xy = np.zeros(2)
            alloc = self.chambers.equal(fz_cmd, lo, hi)
        pressure = np.clip(alloc.pressure, s.p_min, s.p_max)
        if not math.isfinite(float(pressure.sum())):
            return None

        saturated = not alloc.fz_met
        if not saturated:  # anti-windup: the integral only advances while the axial force is met
            self.integral = integral
        self._t_last = meas.t
        return ControlOutput(
            t=meas.t, pressure=pressure, e1=e1, e2=e2, sigma=sigma, integral=self.integral.copy(),
            accel_cmd=accel, force_cmd=F_p, fz_cmd=fz_cmd, fz=alloc.fz, moment_cmd=np.asarray(m_xy, float),
            moment_fraction=alloc.moment_fraction, saturated=saturated, nonfinite=self.nonfinite, updated=True,
        )

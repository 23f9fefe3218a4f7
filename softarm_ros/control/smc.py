"""The paper's PID sliding-mode tip controller (section 3; docs/model.md "The control law in one frame").

Per update, in the base frame:

    e1 = r_L − r_des,  e2 = ṙ_L − ṙ_des                                   (eq. 18)
    σ = c1 e1 + c2 e2 + c3 ∫ e1 dt                                         (eq. 19)
    a = r̈_des + (1/c2)(−k1 σ − k2 sat(σ/φ) − c1 e2 − c3 e1)              (eq. 20, 23, 25)
    F_p = n_L − m_t G − F_known + m_t a                                    (eq. 20, 26)
    F_z = (R_Lᵀ F_p)_z,  P_i = F_z / (3 A_i)                              (eq. 27, "equal")

so that σ̇ = −k1 σ − k2 sat(σ/φ) (eq. 23). ``sat`` is eq. 21 as printed by default (σ itself for
|σ| < φ, sgn(σ) beyond: docs/model.md errata) or ``clip(σ/φ, −1, 1)``. In ``orientation_hold`` the
tip moment that keeps the tip axis along +z is commanded too, the model's tip moment m_L fed forward:

    M = J_t(−k_pθ θ − k_dθ ω) + R_Lᵀ m_L + ω × J_t ω     (body frame, from the tip's moment balance)

and (F_z, M_x, M_y) is allocated through the 3×3 chamber map (allocation.py). Every command is
clipped to [p_min, p_max] and to the slew rate; the integral is frozen while the axial force is
saturated (anti-windup); a non-finite computation holds the last good command and is counted.

The update itself is computed by the controller kernel (``_smc.c``, ``smc_update``, compiled at
install): this module is its face (settings, the update schedule, the hold on failure, the output
object). docs/closed-loop-speed.md says why, with the measurements.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings
from ..errors import ConfigError
from ._native import IO, IO_FIELD, SATURATE, TIP, UPDATE, UPDATE_STATE, Params, address, io_buffer
from .allocation import ChamberMap
from .estimator import TipWrenchEstimator
from .feedforward import SetpointFeedforward

__all__ = ["ControllerSettings", "ControlOutput", "Position3DSettings", "SlidingModeController", "TipMeasurement"]


@dataclass(frozen=True)
class Position3DSettings:
    """The task-space gains and the model's refresh periods (``controller.position3d.*``)."""

    GROUP: ClassVar[str] = "controller.position3d"

    kp: np.ndarray  # 1, per base axis x, y, z: static loop gains
    kd: np.ndarray  # s
    ki: np.ndarray  # 1/s
    lead: np.ndarray  # s: the feedforward taken at r_des + lead v_des + lead2 a_des (per axis)
    lead2: np.ndarray  # s^2
    model_period: float  # s between exact inverse-statics refreshes of the feedforward
    jacobian_period: float  # s between Jacobian refreshes


@dataclass(frozen=True)
class ControllerSettings:
    """The controller's gains, limits and modes (``controller.*``; defaults, ranges and meanings:
    config/controller.yaml, config.SPECS). Build one with :meth:`from_config`."""

    GROUP: ClassVar[str] = "controller"

    c1: float
    c2: float
    c3: float
    k1: float
    k2: float
    phi: float
    saturation: str  # "printed" (eq. 21 as printed) or "clip"
    rate: float
    p_min: float
    p_max: float
    slew_rate: float
    allocation: str  # "equal" (eq. 27) or "orientation_hold"
    force_source: str  # "plant", "estimate" or "setpoint"
    feedback: str  # "state" or "measured"
    kp_theta: float
    kd_theta: float
    projection: str  # "base_z" or "tip_axis"
    max_loop_delay: float  # s; 0: derived from the gains (loopcheck.tolerated_delay)
    mode: str  # "extension" (the paper's law, eq. 18-27) or "position3d" (control/position3d.py)
    position3d: Position3DSettings  # controller.position3d.*: the gains of mode position3d

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> ControllerSettings:
        """Build from validated flat parameters; a missing key takes the package default (config/controller.yaml).

        Parameters
        ----------
        params : flat validated parameters (``controller.c1`` ...).

        Returns
        -------
        The settings. Raises ConfigError unless p_min < p_max.
        """
        s = config.settings(cls, params)
        if not s.p_min < s.p_max:
            raise ConfigError(f"controller.p_min = {s.p_min:g} must be below controller.p_max = {s.p_max:g} (Pa)")
        return s

    @property
    def reset_pressure(self) -> float:
        """The reset command per chamber, clip(0, p_min, p_max), Pa: where a closed loop starts."""
        return min(max(0.0, self.p_min), self.p_max)


@dataclass(slots=True)
class TipMeasurement:
    """What the controller sees of the arm at one instant (base frame, SI)."""

    t: float
    position: np.ndarray  # r_L, m
    rotation: np.ndarray | None  # R_L (3x3); None: built from ``quaternion`` (by the controller's kernel)
    velocity: np.ndarray  # ṙ_L, m/s
    angular_velocity: np.ndarray  # R_L ω_L, rad/s
    force: np.ndarray | None = None  # n_L (plant state or a sensor), N
    moment: np.ndarray | None = None  # m_L, N m
    pressure: np.ndarray | None = None  # measured chamber pressures, Pa
    quaternion: np.ndarray | None = None  # R_L as [x, y, z, w] (used when rotation is None)


_OUT0 = IO_FIELD["pressure"].start  # the outputs: pressure ... saturated, the end of the IO structure
_N_OUT = IO_FIELD["saturated"].stop - _OUT0


def _out(name: str) -> slice:
    f = IO_FIELD[name]
    return slice(f.start - _OUT0, f.stop - _OUT0)


_P, _E1, _E2, _SIGMA, _INT, _ACC, _FORCE, _MOM = (
    _out(n) for n in ("pressure", "e1", "e2", "sigma", "integral_out", "accel", "force", "moment_cmd")
)
_FZ_CMD, _FZ, _FRACTION, _SAT = (_out(n).start for n in ("fz_cmd", "fz", "moment_fraction", "saturated"))


def _field(index: slice | int, doc: str, kind: type | None = None) -> Any:
    """A read-only field of :class:`ControlOutput`: a view of ``data`` (or one value as ``kind``)."""
    if kind is None:
        return property(lambda self: self.data[index], doc=doc)
    return property(lambda self: kind(self.data[index]), doc=doc)


class ControlOutput:
    """One controller update: the command and the internals for logging and plots.

    The values live in one array (``data``, the kernel's outputs); the fields are views of it.
    """

    __slots__ = ("t", "data", "nonfinite", "updated")

    def __init__(self, t: float, data: np.ndarray, nonfinite: int = 0, updated: bool = True) -> None:
        self.t = t
        self.data = data
        self.nonfinite = nonfinite  # non-finite computations so far (each held the last good command)
        self.updated = updated  # False when the command was held (not this controller's period)

    @classmethod
    def holding(cls, pressure: np.ndarray, t: float = -math.inf) -> ControlOutput:
        """An output that commands ``pressure`` and nothing else (before the first update)."""
        data = np.zeros(_N_OUT)
        data[_P] = pressure
        data[_FRACTION] = 1.0
        return cls(t, data, 0, False)

    def held(self, t: float, updated: bool, nonfinite: int | None = None) -> ControlOutput:
        """The same command at t (values shared: outputs are not modified after they are made)."""
        return ControlOutput(t, self.data, self.nonfinite if nonfinite is None else nonfinite, updated)

    pressure = _field(_P, "(3,) commanded chamber pressures, Pa, always inside [p_min, p_max]")
    e1 = _field(_E1, "position error r_L − r_des (eq. 18), m")
    e2 = _field(_E2, "velocity error (eq. 18), m/s")
    sigma = _field(_SIGMA, "sliding variable (eq. 19)")
    integral = _field(_INT, "∫ e1 dt after this update, m s")
    accel_cmd = _field(_ACC, "commanded tip acceleration (eq. 20/25), m/s²")
    force_cmd = _field(_FORCE, "F_p, base frame (eq. 20/26), N")
    fz_cmd = _field(_FZ_CMD, "(R_Lᵀ F_p)_z, or F_p,z / (R_L e3)_z with projection base_z, N", float)
    fz = _field(_FZ, "axial force of the allocated pressures, N", float)
    moment_cmd = _field(_MOM, "M_x, M_y body, N m (zero with equal pressures)")
    moment_fraction = _field(_FRACTION, "share of the way to the commanded moment (1 = met)", float)
    saturated = _field(_SAT, "the axial force could not be met (limits or slew): integral frozen", bool)


def _saturate(x: np.ndarray, phi: float, clip: bool) -> np.ndarray:
    x = np.array(x, dtype=float).reshape(-1)
    out = np.empty_like(x)
    SATURATE(int(clip), float(phi), x, out)
    return out


def _sat_printed(x: np.ndarray, phi: float) -> np.ndarray:
    """Eq. 21 as printed: σ itself where |σ| < φ, sgn(σ) elsewhere (docs/model.md errata)."""
    return _saturate(x, phi, False)


def _sat_clip(x: np.ndarray, phi: float) -> np.ndarray:
    """The continuous boundary-layer saturation clip(σ/φ, −1, 1)."""
    return _saturate(x, phi, True)


_HAS_T_LAST, _T_LAST = IO_FIELD["has_t_last"].start, IO_FIELD["t_last"].start
_STATE_INT, _PREV, _KF, _KM = IO_FIELD["integral"], IO_FIELD["prev"], IO_FIELD["known_force"], IO_FIELD["known_moment"]
_OUTS = slice(_OUT0, _OUT0 + _N_OUT)
_ZERO3 = np.zeros(3)
_CAUGHT = (ValueError, TypeError, FloatingPointError, ZeroDivisionError)


class SlidingModeController:
    """PID sliding-mode position control of the tip (extension mode), at its own rate."""

    def __init__(
        self, settings: ControllerSettings, arm: ArmParameters, regulator: RegulatorSettings | None = None
    ) -> None:
        """The controller of ``settings`` for the nominal ``arm``.

        Parameters
        ----------
        settings : gains, limits and modes.
        arm : the nominal arm (tip mass and inertia, gravity, chambers, and the estimator's stiffness); build it
            from flat parameters at the edge (:meth:`from_config`).
        regulator : the controller's model of the regulators, used by ``force_source: setpoint`` (its lag and dead
            time are compensated: feedforward.py); None: ideal regulators.
        """
        self.settings = settings
        self.arm = arm
        self.regulator = regulator
        s = settings
        self.period = 1.0 / s.rate
        self.tip_mass = arm.tip_mass
        self.tip_inertia = np.asarray(arm.tip_inertia, dtype=float)
        self.gravity = np.asarray(arm.gravity, dtype=float)
        if arm.chamber_area <= 0.0:
            raise ConfigError("controller: arm.chamber_radius is 0 (a plain rod has no chambers to control)")
        self.chambers = ChamberMap.of(arm)
        if s.allocation == "orientation_hold" and not self.chambers.has_moment:
            raise ConfigError("controller.allocation = orientation_hold needs arm.chamber_offset > 0")
        self.estimator = TipWrenchEstimator(arm) if s.force_source == "estimate" else None
        self.feedforward: SetpointFeedforward | None = None
        if s.force_source == "setpoint":
            ideal = RegulatorSettings(0.0, 0.0, 0.0, 0.0, 0)
            self.feedforward = SetpointFeedforward(arm, regulator or ideal, self.period)
        self.native = P = Params()
        if self.estimator is not None:
            self.estimator.fill(P)
        self.chambers.fill(P)
        for name in ("c1", "c2", "c3", "k1", "k2", "phi", "p_min", "p_max", "slew_rate", "kp_theta", "kd_theta"):
            setattr(P, name, float(getattr(s, name)))
        P.period, P.tip_mass = self.period, self.tip_mass
        P.tip_inertia[:], P.gravity[:] = list(map(float, self.tip_inertia)), list(map(float, self.gravity))
        P.sat_clip = int(s.saturation != "printed")
        P.orientation_hold = int(s.allocation == "orientation_hold")
        P.tip_axis = int(s.projection == "tip_axis")
        P.estimate = int(self.estimator is not None)
        self._io = IO()
        self._buf = io_buffer(self._io)  # the IO structure's values: inputs, state, outputs
        self._p_address, self._io_address = address(P), address(self._io)
        self.reset()

    @classmethod
    def from_config(cls, params: Mapping[str, Any]) -> SlidingModeController:
        """Build from flat validated parameters (``controller.*`` and the nominal ``arm.*``)."""
        return cls(
            ControllerSettings.from_config(params),
            config.settings(ArmParameters, params),
            config.settings(RegulatorSettings, params),
        )

    # The controller's state lives in the kernel's IO structure; these properties read and set it.
    @property
    def integral(self) -> np.ndarray:
        """∫ e1 dt (frozen while the axial force is saturated), m s."""
        return self._buf[_STATE_INT].copy()

    @integral.setter
    def integral(self, value: np.ndarray) -> None:
        self._buf[_STATE_INT] = value

    @property
    def _t_last(self) -> float | None:
        return float(self._buf[_T_LAST]) if self._buf[_HAS_T_LAST] else None

    @_t_last.setter
    def _t_last(self, value: float | None) -> None:
        self._buf[_HAS_T_LAST], self._buf[_T_LAST] = (0.0, 0.0) if value is None else (1.0, float(value))

    @property
    def last(self) -> ControlOutput:
        """The last command issued (held between updates)."""
        return self._last

    @last.setter
    def last(self, value: ControlOutput) -> None:
        self._last = value
        self._buf[_PREV] = value.pressure

    @property
    def known_force(self) -> np.ndarray:
        """F_known: a measured external tip force (base frame, N), if any (a view: may be set in place)."""
        return self._buf[_KF]

    @known_force.setter
    def known_force(self, value: np.ndarray) -> None:
        self._buf[_KF] = value

    @property
    def known_moment(self) -> np.ndarray:
        """A measured external tip moment (base frame, N m) (a view: may be set in place)."""
        return self._buf[_KM]

    @known_moment.setter
    def known_moment(self, value: np.ndarray) -> None:
        self._buf[_KM] = value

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
        self._t_last = None
        self.last = ControlOutput.holding(np.clip(p0, s.p_min, s.p_max))

    def retuned(self, settings: ControllerSettings, arm: ArmParameters | None = None) -> SlidingModeController:
        """Return a controller with new ``settings`` (gains, limits, modes; ``arm`` as for the constructor, default
        this controller's) that
        carries this one's run state: the integral, the non-finite count, the schedule, the last command and the
        known tip wrench. A new rate restarts the schedule on the new period at the last update."""
        new = SlidingModeController(settings, self.arm if arm is None else arm, self.regulator)
        new.integral = self.integral
        new.nonfinite = self.nonfinite
        new.updates = self.updates
        new._t_first = self._t_first
        new._t_last = self._t_last
        new.last = self.last
        new.known_force = self.known_force
        new.known_moment = self.known_moment
        if new.settings.rate != self.settings.rate and new._t_first is not None:
            new._t_first, new.updates = new._t_last, 1
        return new

    def handed_over(
        self, arm: ArmParameters, r_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray
    ) -> SlidingModeController:
        """:meth:`retuned` onto a new model of the arm (the twin's fit, docs/model.md "The twin"), bumpless: the
        integral moves so that the axial force command of eq. 20 at the set-point stays what it was.

        F_p = n_L - m_t G + m_t a (eq. 20), with a's integral part -(K c3/c2) int e1 inside the boundary layer
        (K = k1 + k2/phi, control/loopcheck.py): a new tip mass m' and feedforward n_L' change F_p,z by
        dF = dn_z - dm G_z + dm a_z, which the integral takes back: d int e1 = dF / (m' K c3/c2). With the rod's
        force measured (force_source plant, estimate) only the tip mass moves it.
        """
        new = self.retuned(self.settings, arm)
        s = self.settings
        K = s.k1 + (s.k2 if s.saturation == "printed" else s.k2 / s.phi)
        gain = new.tip_mass * K * s.c3 / s.c2
        if not (math.isfinite(gain) and gain > 0.0):
            return new
        dn = 0.0
        if self.feedforward is not None and new.feedforward is not None:
            dn = float(
                new.feedforward.force(r_des, v_des, a_des)[0][2] - self.feedforward.force(r_des, v_des, a_des)[0][2]
            )
        dm = new.tip_mass - self.tip_mass
        accel = float(self.last.data[_ACC][2]) if self.last is not None else float(a_des[2])
        d_force = dn - dm * float(self.gravity[2]) + dm * accel
        integral = new.integral
        integral[2] += d_force / gain
        new.integral = integral
        return new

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
        data = self._last.data.copy()
        data[_P] = p
        data[_INT] = self.integral
        self._buf[_PREV] = p  # the kernel's last command: the next update slews from the held one
        self._last = ControlOutput(t, data, self.nonfinite, False)
        return self._last

    def update(self, meas: TipMeasurement, r_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray) -> ControlOutput:
        """Return the command at meas.t: a new one on the controller's period, else the held one.

        Parameters
        ----------
        meas : what is measured of the tip at meas.t (base frame).
        r_des, v_des, a_des : the set-point's position, velocity and acceleration (base frame).

        Returns
        -------
        The command and the law's internals; ``updated`` False when held. A non-finite computation holds the last
        good command and counts it (``nonfinite``).
        """
        t = meas.t
        if not self._schedule(t):
            return self._last.held(t, False)
        status = -1  # plant force source without n_L: hold
        force, moment = meas.force, meas.moment
        if self.feedforward is not None:
            force, moment = self.feedforward.force(r_des, v_des, a_des)
        if force is not None or self.estimator is not None:
            try:  # the kernel reads the inputs (rotation None: R from the quaternion) and updates
                status = UPDATE(
                    self._p_address,
                    self._io_address,
                    t,
                    meas.position,
                    meas.quaternion,
                    meas.rotation,
                    meas.velocity,
                    meas.angular_velocity,
                    _ZERO3 if force is None else force,
                    _ZERO3 if moment is None else moment,
                    r_des,
                    v_des,
                    a_des,
                )
            except _CAUGHT:
                status = -1
        return self._issue(t, status)

    def update_state(
        self,
        t: float,
        Y: np.ndarray,
        layout: tuple[int, ...],
        r_des: np.ndarray,
        v_des: np.ndarray,
        a_des: np.ndarray,
        tip: np.ndarray,
    ) -> ControlOutput:
        """:meth:`update` of the measurement of a rod state's tip row, read by the kernel from the node rows ``Y``
        (``layout``: model/state.py's ``NODE_LAYOUT``), as the one-process runner makes it: tip pose and twist of
        ``tip_values()`` (the quaternion, R built from it), n_L and m_L of the row. ``tip`` (10 float64) receives
        the tip values, due or not. The same output, to the bit, as ``update(measurement(state), ...)``
        (sim/runner.py) in one compiled call, without the views and the measurement object."""
        if not self._schedule(t):
            TIP(Y, layout, tip)
            return self._last.held(t, False)
        try:
            status = UPDATE_STATE(self._p_address, self._io_address, t, Y, layout, r_des, v_des, a_des, tip)
        except _CAUGHT:
            status = -1
        return self._issue(t, status)

    def _schedule(self, t: float) -> bool:
        """Whether an update is due at t; if so, the schedule moves on to the next period after it."""
        if not self.due(t):
            return False
        if self._t_first is None:
            self._t_first = t
        # next period index after this update (skips periods shorter than the caller's step)
        self.updates = int(math.floor((t - self._t_first) / self.period + 1e-9)) + 1
        return True

    def _issue(self, t: float, status: int) -> ControlOutput:
        """The command of an update at t from the kernel's status: the new one (0), else (a non-finite value, which
        propagates into F_p and is checked by the kernel, or an input it could not read) the last good one held
        and counted."""
        if status != 0:
            self.nonfinite += 1
            self._last = self._last.held(t, True, self.nonfinite)
        else:
            self._last = ControlOutput(t, self._buf[_OUTS].copy(), self.nonfinite, True)
        return self._last

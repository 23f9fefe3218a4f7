"""The twin: the arm's reduced model on the measured pressures, an adaptive fit of its parameters, and the faults
its residuals name (docs/model.md, "The twin").

**The model.** At each fused capture pose (its stamp t) the twin takes the measured chamber pressures at t and the
tip estimate at t (position, velocity, acceleration) and evaluates the axial force balance of the tip and the rod
that eq. 20 and the Kelvin-Voigt estimate (control/estimator.py, eq. 11-12) rest on:

    A (p1 + p2 + p3) + rho A L0 g/2 - rho A L0 a/3 = s_E EA (l - L0)/L0 + s_eta 3 eta A l'/L0 + m_t (a - g)

with l the arc length from the measured pose (its raw position: white noise of ``sensor.position_noise``), l' and
a the estimate's, g and a along the chord. It is linear in theta = (s_E, s_eta, m_t): the stiffness and viscosity
scales of the nominal arm and the tip mass. The lateral part is the small-bending prediction of the measured
pressures' moment, delta = L0^2 / (2 s_E E I) (M_y, -M_x) with M = sum A p_i (y_i, -x_i): a few % of the Cosserat
statics for the pressures of extension mode (docs/model.md).

**The fit.** Recursive least squares with exponential forgetting (``twin.forgetting`` per pose) on theta, its
measurement variance the axial residual's noise (below), so that its covariance P is theta's: the 95 % interval
is +-1.96 sqrt(P_ii). A direction the motion does not excite (the viscosity in a hold) keeps its prior variance
(P is capped at the prior: no wind-up).

**The residuals and their noise.** The axial residual r = y - theta.x (before the update) has the noise of the
raw position, sigma_F^2 = (s_E EA/L0 sigma_pos)^2 + x P x^T (+ the estimate's velocity and acceleration terms and
the pressures' noise, A^2 3 sigma_p^2). The lateral residual is the measured lateral position less the prediction,
noise sigma_pos per axis. The pressure residual of each chamber is the measured pressure less the regulator
model's prediction of it from the commands (its lag and dead time, ``regulator.*``: docs/model.md, "The regulators
and the sensor"). Each is averaged over ``twin.window`` and compared with ``twin.threshold`` standard errors of
that mean: no per-test tuning, only the sensor's, the regulators' and the fit's own noise.

**The faults named** (sim/faults.py emulates them): a *leak* (the lateral residual points toward the leaking
chamber: less pressure on its side bends the arm toward it; the axial residual is positive: the arm extends less
than the measured pressures say); a *payload* (the axial residual negative, no lateral one: the arm extends more;
its mass the residual over g, and the fit's tip mass follows); a *stuck regulator* (a chamber's pressure residual);
a *sensor freeze* (the capture repeats its pose); a *marker slip* (the estimator's track restarted on a step: the
outliers in a row innovate by one and the same vector). Each is named once, with its time, its chamber where it
has one and its evidence.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings, SensorSettings
from ..control.tip_estimator import EstimatorSettings, TipEstimator, to_base
from ..errors import ConfigError

__all__ = ["NamedFault", "Twin", "TwinSettings"]

_Z95 = 1.959963984540054  # the standard normal's 0.975 quantile
# The payload's test takes the poses of a hold from this long after the set-point came to rest: the set-point
# steps' transients (the tip settles within 0.3 s, docs/validation.md) hold what the reduced model leaves out of the
# dynamics, which no sensor noise explains
_SETTLE = 0.5  # s


@dataclass(frozen=True)
class TwinSettings:
    """The twin (``twin.*``)."""

    GROUP: ClassVar[str] = "twin"
    enabled: bool  # run the twin (one process: beside the loop; the graph: the twin node)
    adapt: bool  # the controller's model takes the fitted parameters
    forgetting: float  # RLS forgetting factor per fused pose
    window: float  # s, the residuals' averaging window
    threshold: float  # standard errors of a window's mean beyond which a residual names a fault
    update_period: float  # s between two hand-overs of the fitted parameters to the controller
    max_change: float  # relative change of a parameter per hand-over at most (bumpless)
    stiffness_prior: float  # relative std of the stiffness scale before any data
    viscosity_prior: float  # relative std of the viscosity scale before any data
    tip_mass_prior: float  # relative std of the tip mass before any data


@dataclass(frozen=True)
class NamedFault:
    """A fault the twin named."""

    kind: str  # leak, stuck_regulator, payload, sensor_freeze, marker_slip
    t_detected: float  # s, the stamp of the pose (or the pressure) that named it
    chamber: int = 0  # 1-3 for leak and stuck_regulator
    value: float = 0.0  # leak: the share of the chamber's pressure lost; payload: kg; marker_slip: m
    evidence: str = ""

    def describe(self) -> dict[str, Any]:
        """JSON-ready."""
        out: dict[str, Any] = {"kind": self.kind, "t_detected": round(self.t_detected, 6)}
        if self.chamber:
            out["chamber"] = self.chamber
        if self.value:
            out["value"] = self.value
        out["evidence"] = self.evidence
        return out


@dataclass
class _Window:
    """The last n values of a residual (arrays of one shape), their running mean."""

    n: int
    values: deque[np.ndarray] = field(default_factory=deque)

    def add(self, value: np.ndarray) -> None:
        self.values.append(np.asarray(value, dtype=float))
        while len(self.values) > self.n:
            self.values.popleft()

    @property
    def full(self) -> bool:
        return len(self.values) >= self.n

    def mean(self) -> np.ndarray:
        return np.mean(np.array(self.values), axis=0)

    def clear(self) -> None:
        self.values.clear()


class _RegulatorModel:
    """The measured pressure the regulators' model predicts from the commands (exact for a command held per step:
    docs/model.md, "The regulators and the sensor")."""

    def __init__(self, settings: RegulatorSettings) -> None:
        self.tau = settings.time_constant
        self.dead = settings.dead_time
        self.commands: deque[tuple[float, np.ndarray]] = deque()
        self.p: np.ndarray | None = None
        self.t: float | None = None

    def start(self, t: float, p: np.ndarray) -> None:
        """At rest at the measured ``p`` at t, commanded so since long before."""
        self.p, self.t = p.copy(), t
        self.commands.appendleft((-math.inf, p.copy()))

    def command(self, t: float, p_cmd: np.ndarray) -> None:
        self.commands.append((t, np.asarray(p_cmd, dtype=float)))

    def predict(self, t: float) -> np.ndarray | None:
        """The predicted pressure at t, None before the first command: over [t_last, t] the command active at
        t_last - dead time, held (the regulators' lag is exact for a held input)."""
        if self.p is None or self.t is None:
            return None
        start = self.t - self.dead
        while len(self.commands) > 1 and self.commands[1][0] <= start + 1e-9:
            self.commands.popleft()
        h = t - self.t
        if h > 0:
            u = self.commands[0][1]
            self.p = u.copy() if self.tau == 0.0 else self.p + (-math.expm1(-h / self.tau)) * (u - self.p)
            self.t = t
        return self.p


class Twin:
    """The twin of one arm (module docstring): feed it commands, measured pressures and capture poses in time order.

    Parameters
    ----------
    settings : ``twin.*``.
    arm : the nominal arm (the model the fit scales).
    sensor : the capture's registration and noise (``sensor.*``, the controller's knowledge of it).
    regulator : the regulators' model (``regulator.*``): the pressure residual's prediction and noise.
    estimator : the twin's own tip estimator's settings (``estimator.*``).
    pressure_offset_test : whether a regulator's measured pressure off the model's prediction names it stuck (the
        pressures timed as the commands were); else only a held output does.
    """

    def __init__(
        self,
        settings: TwinSettings,
        arm: ArmParameters,
        sensor: SensorSettings,
        regulator: RegulatorSettings,
        estimator: EstimatorSettings,
        pressure_offset_test: bool = True,
    ) -> None:
        self.settings = s = settings
        # the regulators' offset test needs the pressures timed as the commands were (the one-process loop, a
        # recording); the twin node times headerless pressure messages by their arrival, so it takes only the
        # held-output test (a ramp's arrival jitter would read as an offset)
        self.pressure_offset_test = pressure_offset_test
        self.arm = arm
        self.sensor = sensor
        self.regulator = regulator
        try:
            self.estimator = TipEstimator(estimator, sensor.position_noise, sensor.orientation_noise)
        except ValueError as exc:  # no noise to weigh the residuals by: a configuration, said in one line
            raise ConfigError(
                f"twin: {exc}; the twin measures its residuals in the capture's noise (sensor.position_noise, "
                "sensor.orientation_noise: what 'softarm register' reports)"
            ) from None
        self.sigma_pos = float(estimator.position_noise or sensor.position_noise)
        self.EA, self.VA = arm.axial_stiffness / arm.length, arm.axial_damping / arm.length
        self.rhoAL = arm.mass_per_length * arm.length
        self.areas = np.asarray(arm.chamber_areas, dtype=float)
        self.positions = np.asarray(arm.chamber_positions, dtype=float)
        self.EI = arm.youngs_modulus * np.asarray(arm.second_moment[:2], dtype=float)
        self.g = np.asarray(arm.gravity, dtype=float)
        self.theta = np.array([1.0, 1.0, arm.tip_mass])
        self.P0 = np.diag([s.stiffness_prior**2, s.viscosity_prior**2, (s.tip_mass_prior * arm.tip_mass) ** 2])
        self.P = self.P0.copy()
        rate = sensor.rate if sensor.rate > 0 else 1000.0
        n = max(2, int(round(s.window * rate)))
        self.axial = _Window(2 * n)  # the payload's test: two windows of poses at rest, back to back
        self.lateral = _Window(n)
        self.pressure_window: deque[tuple[float, np.ndarray, np.ndarray]] = deque()  # (t, measured, predicted)
        self.regulators = _RegulatorModel(regulator)
        self.pressures: deque[tuple[float, np.ndarray]] = deque(maxlen=4096)  # (t, measured), the newest last
        self.faults: list[NamedFault] = []
        self._named: set[tuple[str, int]] = set()
        self.residual: dict[str, Any] = {}  # the newest residuals (published, summarised)
        self.poses = 0
        self.frozen_in_a_row = 0
        self._slip = np.zeros(3)  # a named marker slip, base frame: taken out of the residuals after it
        self._innovations: deque[np.ndarray] = deque(maxlen=8)
        self._outliers_seen = 0
        self._restarts_seen = 0
        self.adapting = True
        self.armed = False  # the model-based detectors (leak, payload) act once the fit was determined
        self.vented = False  # a stuck regulator was named: the loop vents, the twin judges the arm no more
        self._rebase_until = -math.inf  # after a marker slip: the residuals re-zeroed until then
        self._rebase: list[np.ndarray] = []
        self._payload_base: float | None = None  # the tip mass when a payload was named
        self._moved_at = -math.inf  # the set-point's last instant in motion (setpoint())
        self._stats = np.zeros(3)  # holds: poses modelled, sum of (axial residual / its std)^2, of lateral^2 per axis
        self._stats_moving = np.zeros(3)  # the same in the set-point's moves and their settling
        self._payload_pending: tuple[float, float] | None = None  # (t, z) of an axial step not yet confirmed

    # ------------------------------------------------------------------ inputs
    def command(self, t: float, p_cmd: Any) -> None:
        """The pressure command issued at t (Pa)."""
        self.regulators.command(t, np.asarray(p_cmd, dtype=float))

    def setpoint(self, t: float, velocity: Any, acceleration: Any) -> None:
        """The set-point's velocity and acceleration at t: the payload's test takes the poses of a hold (module
        docstring), from ``twin.window`` after the set-point came to rest."""
        moving = bool(np.any(np.abs(velocity) > 1e-9) or np.any(np.abs(acceleration) > 1e-9))
        if moving:
            self._moved_at = float(t)

    def measured_pressure(self, t: float, p: Any) -> None:
        """The regulators' measured pressures at t (Pa); their residual against the model of the commands."""
        p = np.asarray(p, dtype=float)
        self.pressures.append((float(t), p))
        if self.regulators.p is None:
            self.regulators.start(t, p)
            return
        predicted = self.regulators.predict(t)
        if predicted is None:
            return
        self.pressure_window.append((float(t), p, predicted.copy()))
        while self.pressure_window and self.pressure_window[0][0] < t - self.settings.window - 1e-9:
            self.pressure_window.popleft()

    def _pressure_at(self, t: float) -> np.ndarray | None:
        """The newest measured pressures at or before t."""
        for tp, p in reversed(self.pressures):
            if tp <= t + 1e-9:
                return p
        return None

    def pose(self, stamp: float, position: Any, quaternion: Any) -> None:
        """One capture pose (the capture frame, as the driver sends it) true at ``stamp``: fused, then the model's
        residuals, the fit and the detectors at that stamp. A malformed pose raises ValueError (the caller counts)."""
        r_l, rot_l = to_base(position, quaternion, self.sensor.world_to_base, self.sensor.marker_offset)
        est = self.estimator
        before = est.counters.frozen, est.counters.outliers, est.counters.restarts
        last = est.last_stamp
        predicted = est.estimate(stamp) if last is not None and stamp >= last else None
        fused = est.update(stamp, r_l, rot_l)
        self.poses += 1
        c = est.counters
        if c.frozen > before[0]:
            self.frozen_in_a_row += 1
            if self.frozen_in_a_row >= 3:
                self._name("sensor_freeze", stamp, 0, 0.0, f"{self.frozen_in_a_row} identical poses in a row")
            return
        self.frozen_in_a_row = 0
        if predicted is not None and (c.outliers > before[1] or c.restarts > before[2]):
            self._innovations.append(r_l - predicted.position)
        if c.restarts > before[2] and len(self._innovations) >= 3:
            self._check_slip(stamp)
        if c.outliers == before[1] and c.restarts == before[2]:
            self._innovations.clear()
        if not fused:
            return
        p = self._pressure_at(stamp)
        e = est.estimate(stamp)
        if p is None or e is None:
            return
        self._model(stamp, r_l - self._slip, e.velocity, e.acceleration, p, e.velocity_std)

    def _check_slip(self, stamp: float) -> None:
        """A restart on outliers in a row that all innovated by one vector: the marker moved, not the arm."""
        jumps = np.array(list(self._innovations)[-3:])
        mean = jumps.mean(axis=0)
        size = float(np.linalg.norm(mean))
        spread = float(np.max(np.linalg.norm(jumps - mean, axis=1)))
        if size > self.settings.threshold * self.sigma_pos and spread < 0.25 * size:
            self._slip = self._slip + mean
            self._name("marker_slip", stamp, 0, size, f"the pose stepped by {1e3 * size:.2f} mm in one sample")
            # the step's size from three noisy samples is within a few sigma_pos: the residuals of the next two
            # windows give the rest of it (the slip moved the marker, not the arm), then the detectors go on
            self._rebase_until = stamp + 2.0 * self.settings.window
            self._rebase = []
        self._innovations.clear()

    # ------------------------------------------------------------------ the model, the fit, the detectors
    def _model(
        self, t: float, r: np.ndarray, v: np.ndarray, a: np.ndarray, p: np.ndarray, velocity_std: float = 0.0
    ) -> None:
        chord = float(np.linalg.norm(r))
        axis = r / chord
        length = chord  # extension mode: the arc is the chord (its tilt stays below a few mrad)
        g_a, a_a, v_a = float(self.g @ axis), float(a @ axis), float(v @ axis)
        force = float(self.areas @ p)
        y = force + 0.5 * self.rhoAL * g_a - self.rhoAL * a_a / 3.0
        x = np.array([self.EA * (length - self.arm.length), self.VA * v_a, a_a - g_a])
        theta, P = self.theta, self.P
        noise_pos = self.theta[0] * self.EA * self.sigma_pos
        noise_p = float(np.sqrt(np.sum(self.areas**2))) * self.regulator.noise
        noise_v = self.theta[1] * self.VA * velocity_std  # the viscous term on the estimate's velocity
        R = noise_pos**2 + noise_p**2 + noise_v**2
        r_axial = y - float(x @ theta)
        s_axial = math.sqrt(R + float(x @ P @ x))
        # lateral: the measured lateral position less the small-bending prediction of the measured pressures
        moment = np.array(
            [np.sum(self.areas * p * self.positions[:, 1]), -np.sum(self.areas * p * self.positions[:, 0])]
        )
        u = moment / (self.EI * theta[0])
        predicted_lateral = 0.5 * self.arm.length**2 * np.array([u[1], -u[0]])
        r_lateral = r[:2] - predicted_lateral
        if t <= self._rebase_until:  # after a marker slip: what is left of its offset (x, y lateral; z axial)
            self._rebase.append(np.array([r_lateral[0], r_lateral[1], -r_axial / (theta[0] * self.EA)]))
            return
        if self._rebase:
            self._slip = self._slip + np.mean(np.array(self._rebase), axis=0)
            self._rebase = []
            self.axial.clear()
            self.lateral.clear()
            return
        # the payload's test takes the quasi-static poses only: in motion the residual also holds what the reduced
        # model leaves out of the dynamics (the bending's own damping and inertia), which no sensor noise explains
        if t - self._moved_at > _SETTLE:  # in a hold: a step of the residual is a force the model does not know
            self.axial.add(np.array([r_axial / s_axial]))
        else:
            self.axial.clear()
        self.lateral.add(r_lateral / self.sigma_pos)
        # the residuals' run statistics, in holds (the reduced model is quasi-static: a move's transient is beyond it)
        if t - self._moved_at > _SETTLE:
            self._stats += np.array([1.0, (r_axial / s_axial) ** 2, float(r_lateral @ r_lateral) / 2.0])
        else:
            self._stats_moving += np.array([1.0, (r_axial / s_axial) ** 2, float(r_lateral @ r_lateral) / 2.0])
        self.residual = {
            "t": t,
            "axial_force": r_axial,
            "axial_force_std": s_axial,
            "lateral": r_lateral.tolist(),
            "lateral_std": self.sigma_pos,
        }
        if self.adapting:
            lam = self.settings.forgetting
            # the fit weighs each pose by the position's noise alone (the estimate's velocity noise, in the test's
            # variance R, is correlated with it; with it the prior's pull doubles the tip mass's error, measured)
            R_fit = noise_pos**2 + noise_p**2
            k = P @ x / (lam * R_fit + float(x @ P @ x))
            self.theta = theta + k * r_axial
            P = (P - np.outer(k, x @ P)) / lam
            self.P = np.minimum(P, np.sqrt(np.outer(np.diag(self.P0), np.diag(self.P0))))  # no wind-up
            self.P = 0.5 * (self.P + self.P.T)
        self._detect(t)

    def _detect(self, t: float) -> None:
        k = self.settings.threshold
        if not self.armed and not self.vented and self.determined():
            self.armed = True  # before, the residuals are the model's mismatch the fit is taking out
        if self.armed and self.lateral.full:
            n = self.lateral.n
            lateral = self.lateral.mean() * math.sqrt(n)
            z_lateral = float(np.linalg.norm(lateral))
            if z_lateral > k:
                direction = lateral / z_lateral
                chambers = self.positions[:, :2] / np.linalg.norm(self.positions[:, :2], axis=1)[:, None]
                chamber = int(np.argmax(chambers @ direction)) + 1
                self._name(
                    "leak",
                    t,
                    chamber,
                    0.0,
                    f"lateral residual {z_lateral:.1f} standard errors toward chamber {chamber}",
                )
                self.adapting = False  # a leak is not the arm's stiffness: the fit holds
        if self.armed and self.adapting and self.axial.full:
            # a payload is a step of the axial residual at rest: the newer window's mean against the older's (a
            # level the reduced model leaves, slow beside a window, cancels; the fit's forgetting takes it up)
            values = np.array(self.axial.values)[:, 0]
            n = len(values) // 2
            step = float(values[n:].mean() - values[:n].mean())
            z_step = step * math.sqrt(n / 2.0)
            if abs(z_step) > k and self._payload_pending is None:
                self._payload_pending = (t, z_step)  # confirmed two windows later if no leak explains it
        pending = self._payload_pending
        if pending is not None and self.armed and t >= pending[0] + 2.0 * self.settings.window - 1e-9:
            self._payload_pending = None
            z_step = pending[1]
            # a leak also takes axial force, and bends the arm: a step with a lateral residual is the leak's
            if not any(f.kind == "leak" for f in self.faults) and self._name(
                "payload",
                t,
                0,
                0.0,
                f"axial residual stepped {z_step:+.1f} standard errors at rest "
                f"({'heavier' if z_step < 0 else 'lighter'} tip), no lateral residual",
            ):
                # the tip mass changed: its variance back to the prior, so that the fit follows it at once
                self.P[2, :] = self.P[:, 2] = 0.0
                self.P[2, 2] = self.P0[2, 2]
                self.axial.clear()
                self._payload_base = float(self.theta[2])
        if (
            self.pressure_window
            and self.pressure_window[-1][0] - self.pressure_window[0][0] >= 0.9 * self.settings.window
        ):
            self._detect_regulators(t)

    def _detect_regulators(self, t: float) -> None:
        """A chamber's regulator that does not follow its commands (module docstring): its measured pressure off
        the model's prediction by more than the noise allows, or held still while the prediction moves."""
        k = self.settings.threshold
        measured = np.array([m for _, m, _ in self.pressure_window])
        predicted = np.array([q for _, _, q in self.pressure_window])
        n = len(measured)
        noise, resolution = self.regulator.noise, self.regulator.resolution
        mean = np.mean(measured - predicted, axis=0)
        tolerance = k * max(noise, 1.0) / math.sqrt(n) + 2.0 * resolution
        tolerance = np.maximum(tolerance, 0.01 * np.abs(measured[-1]))
        # held still: a measured swing within its noise and resolution while the commands' model swings well beyond
        still = 2.0 * resolution + 2.0 * k * noise
        moving = np.ptp(predicted, axis=0)
        held = (np.ptp(measured, axis=0) <= still) & (moving > 4.0 * still + 20.0)
        offset = np.abs(mean) > tolerance if self.pressure_offset_test else np.zeros(len(mean), dtype=bool)
        for i in np.nonzero(offset | held)[0]:
            evidence = (
                f"measured held within {still:.0f} Pa while the commands' model moved {moving[i]:.0f} Pa"
                if held[i]
                else f"measured {mean[i]:+.0f} Pa from the model of the commands"
            )
            if self._name("stuck_regulator", t, int(i) + 1, 0.0, evidence):
                self.armed = False  # the loop vents: what follows is no longer the arm's model to judge
                self.adapting = False
                self.vented = True

    def _name(self, kind: str, t: float, chamber: int, value: float, evidence: str) -> bool:
        """Name a fault once (per kind and chamber); return whether it is new."""
        key = (kind, chamber)
        if key in self._named:
            return False
        self._named.add(key)
        self.faults.append(NamedFault(kind, float(t), chamber, value, evidence))
        return True

    # ------------------------------------------------------------------ outputs
    def parameters(self) -> dict[str, dict[str, Any]]:
        """The fitted parameters with their 95 % intervals (JSON-ready): arm.youngs_modulus, arm.viscosity,
        arm.tip_mass."""
        sd = np.sqrt(np.diag(self.P))
        out = {}
        for i, (key, nominal) in enumerate(
            (
                ("arm.youngs_modulus", self.arm.youngs_modulus),
                ("arm.viscosity", self.arm.viscosity),
                ("arm.tip_mass", 1.0),
            )
        ):
            value, half = self.theta[i] * nominal, _Z95 * sd[i] * nominal
            out[key] = {"value": float(value), "ci95": [float(value - half), float(value + half)]}
            if i == 1:  # the viscosity's fit takes up the dynamics the reduced model leaves out: not handed over
                out[key]["identified"] = False
        return out

    def adapted_arm(self) -> ArmParameters:
        """The nominal arm with the fitted stiffness and tip mass. The viscosity stays nominal: its regressor is the
        estimate's velocity, which lags and smooths the true one, so its fit is biased low with an interval that
        does not say so (measured: 580-680 Pa s for a plant's 2250, 95 % intervals +-20 %; docs/model.md)."""
        s_E, _, m_t = (float(v) for v in self.theta)
        return replace(
            self.arm,
            youngs_modulus=self.arm.youngs_modulus * min(max(s_E, 0.5), 2.0),
            tip_mass=min(max(m_t, 0.0), 10.0 * self.arm.tip_mass + 1.0),
        )

    def handover(self, current: ArmParameters) -> ArmParameters:
        """The arm the controller takes now: from its ``current`` model toward :meth:`adapted_arm`, each parameter
        by at most ``twin.max_change`` of its value (a bumpless hand-over: the law's integral follows a slow
        change of its model, where a jump of 20 % in the stiffness kicks the tip)."""
        target = self.adapted_arm()
        step = self.settings.max_change

        def toward(now: float, goal: float) -> float:
            limit = step * max(abs(now), 1e-9)
            return now + min(max(goal - now, -limit), limit)

        return replace(
            current,
            youngs_modulus=toward(current.youngs_modulus, target.youngs_modulus),
            viscosity=toward(current.viscosity, target.viscosity),
            tip_mass=toward(current.tip_mass, target.tip_mass) if current.tip_mass > 0 else target.tip_mass,
        )

    def at_rest(self, t: float) -> bool:
        """Whether the set-point has been at rest for the settling time at t (the hand-over waits for a hold: in a
        move the fit also takes up what the quasi-static model leaves out of the dynamics)."""
        return t - self._moved_at > _SETTLE

    def determined(self) -> bool:
        """Whether the stiffness scale and the tip mass are known within 5 % (95 %) and no model fault (a leak)
        was named."""
        sd = np.sqrt(np.diag(self.P))
        return (
            not any(f.kind == "leak" for f in self.faults)
            and _Z95 * sd[0] < 0.05 * abs(self.theta[0])
            and _Z95 * sd[2] < 0.05 * max(abs(self.theta[2]), 1e-6)
        )

    def summary(self) -> dict[str, Any]:
        """JSON-ready: the parameters, the faults named, the poses taken."""
        faults = [
            replace(f, value=round(float(self.theta[2]) - self._payload_base, 4))
            if f.kind == "payload" and self._payload_base is not None
            else f
            for f in self.faults
        ]  # a payload's mass: what the fit's tip mass took up since it was named
        n, m = max(self._stats[0], 1.0), max(self._stats_moving[0], 1.0)
        return {
            "parameters": self.parameters(),
            # the residuals over the run's holds: the axial one in its own standard deviations (1: at the sensor's
            # noise), the lateral one in m per axis (sensor.position_noise: at the noise); and in the moves
            "residual": {
                "poses_modelled": int(self._stats[0]),
                "axial_rms_std": float(math.sqrt(self._stats[1] / n)),
                "lateral_rms_m": float(math.sqrt(self._stats[2] / n)),
                "position_noise_m": self.sigma_pos,
                "moving": {
                    "poses_modelled": int(self._stats_moving[0]),
                    "axial_rms_std": float(math.sqrt(self._stats_moving[1] / m)),
                    "lateral_rms_m": float(math.sqrt(self._stats_moving[2] / m)),
                },
            },
            "faults": [f.describe() for f in faults],
            "poses": self.poses,
        }

"""3-D tip position control (``controller.mode: position3d``; docs/model.md, "3-D position control"), no ROS.

Per update at t, in the base frame, with the static tip map r_L(P) of the nominal arm (docs/model.md, "Inverse
statics") and its Jacobian J = dr_L/dP:

    r_ff = r_des + T1 v_des + T2 a_des                              (the lag of the arm's slow bending mode)
    P_ff = P_k + J^-1 (r_ff - r_L(P_k))                            (feedforward: inverse statics, linearised)
    e = r_L - r_des,  e' = v_L - v_des,  I = int e dt              (eq. 18-19, in 3-D)
    P = P_ff - J^-1 (k_p e + k_d e' + k_i I)                       (task-space PID through the Jacobian)

P_k is the exact inverse statics of the set-point, refreshed every ``model_period`` by Newton's chord method from
the last one (J kept, refreshed every ``jacobian_period``), so that the model costs a few static solves per period
instead of per update. The command is clipped to [p_min, p_max] and to the slew rate; the integral is frozen while
any chamber is clipped (anti-windup), as the extension law freezes it while the axial force saturates.

The model comes in as a static model (``CosseratArm``) or a function P -> r_L (inverse.py): the controller imports
no model (docs/architecture.md, "Layers").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import config
from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings
from .inverse import FD_STEP, TipMap, solve, tip_map
from .smc import (
    _E1,
    _E2,
    _FRACTION,
    _FZ,
    _FZ_CMD,
    _INT,
    _N_OUT,
    _P,
    _SAT,
    _SIGMA,
    ControllerSettings,
    ControlOutput,
    Position3DSettings,
    SlidingModeController,
    TipMeasurement,
)

__all__ = ["Position3DController", "Position3DSettings"]

# where an update's values go in the output array: pressure, e1, e2, sigma, integral, fz_cmd, fz, fraction, saturated
_SLOTS = np.concatenate(
    [np.arange(f.start, f.stop) for f in (_P, _E1, _E2, _SIGMA, _INT)] + [np.array([_FZ_CMD, _FZ, _FRACTION, _SAT])]
)


# what a retuned controller carries over: the schedule, the counters, the integral and the model's linearisation
_RUN_STATE = (
    "nonfinite",
    "updates",
    "_t_first",
    "_t_last",
    "_int3",
    "_p_k",
    "_r_k",
    "_pk",
    "_rk",
    "_J_inv",
    "_Ji",
    "_t_model",
    "_t_jacobian",
    "model_solves",
)


class Position3DController(SlidingModeController):
    """Feedforward from inverse statics plus task-space PID through the tip Jacobian wrt the pressures."""

    def __init__(
        self,
        settings: ControllerSettings,
        arm: ArmParameters,
        model: Any,
        gains: Position3DSettings,
        regulator: RegulatorSettings | None = None,
    ) -> None:
        """The controller of ``settings`` and ``gains`` on the static ``model`` of the nominal ``arm``."""
        self.model = model
        self.forward: TipMap = tip_map(model)
        self.gains = gains
        super().__init__(settings, arm, regulator)

    @classmethod
    def from_config_with_model(cls, params: Mapping[str, Any], model: Any) -> Position3DController:
        """Build from flat validated parameters and the static model of the nominal arm."""
        settings = ControllerSettings.from_config(params)
        return cls(
            settings,
            config.settings(ArmParameters, params),
            model,
            settings.position3d,
            config.settings(RegulatorSettings, params),
        )

    def reset(self, pressure: np.ndarray | None = None) -> None:
        """As the extension law's, and forget the model's linearisation."""
        super().reset(pressure)
        g = self.gains
        self._kp, self._kd, self._ki = (np.asarray(x, dtype=float).tolist() for x in (g.kp, g.kd, g.ki))
        self._lead, self._lead2 = np.asarray(g.lead, dtype=float).tolist(), np.asarray(g.lead2, dtype=float).tolist()
        self._areas = self.chambers.areas.tolist()
        self._int3 = [0.0, 0.0, 0.0]
        self._pk = [0.0, 0.0, 0.0]
        self._rk = [0.0, 0.0, 0.0]
        self._Ji = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        self._p_k: np.ndarray | None = None
        self._r_k = np.zeros(3)
        self._J_inv: np.ndarray = np.eye(3)
        self._t_model = -math.inf
        self._t_jacobian = -math.inf
        self.model_solves = 0

    def retuned(self, settings: ControllerSettings, arm: ArmParameters | None = None) -> Position3DController:
        """A controller with new limits carrying this one's run state (the integral, the model's linearisation)."""
        new = Position3DController(settings, self.arm if arm is None else arm, self.model, self.gains, self.regulator)
        for name in _RUN_STATE:
            setattr(new, name, getattr(self, name))
        new.last = self.last
        if new.settings.rate != self.settings.rate and new._t_first is not None:
            new._t_first, new.updates = new._t_last, 1
        return new

    def _jacobian_at(self, p: np.ndarray, r: np.ndarray) -> None:
        s = self.settings
        step = FD_STEP * (s.p_max - s.p_min)
        lo = np.where(p + step > s.p_max, -step, step)  # step inward from the upper face
        J = np.empty((3, 3))
        for i in range(3):
            q = p.copy()
            q[i] += lo[i]
            J[:, i] = (self.forward(q) - r) / lo[i]
        self.model_solves += 3
        self._J_inv = np.asarray(np.linalg.inv(J), dtype=float)
        self._Ji = self._J_inv.tolist()

    def _refresh(self, t: float, target: np.ndarray) -> None:
        """The exact inverse statics of ``target`` (chord Newton from the last, a full solve at the start)."""
        s, g = self.settings, self.gains
        if self._p_k is None:
            res = solve(target, self.forward, (s.p_min, s.p_max), warm_start=self.last.pressure)
            self.model_solves += res.evaluations
            self._p_k, self._r_k = res.pressures, res.tip
            self._jacobian_at(self._p_k, self._r_k)
            self._t_jacobian = t
        else:
            if t - self._t_jacobian >= g.jacobian_period - 1e-9:
                self._jacobian_at(self._p_k, self._r_k)
                self._t_jacobian = t
            p = np.clip(self._p_k + self._J_inv @ (target - self._r_k), s.p_min, s.p_max)
            self._p_k, self._r_k = p, self.forward(p)
            self.model_solves += 1
        self._t_model = t
        self._pk, self._rk = self._p_k.tolist(), self._r_k.tolist()

    def update(self, meas: TipMeasurement, r_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray) -> ControlOutput:
        """The command at meas.t on the controller's period, else the held one (a non-finite one holds the last).

        P = P_k + J^-1 (r_ff - r_L(P_k) - sigma), sigma = k_p e + k_d e' + k_i I: one product with J^-1, in
        Python floats (three-vectors cost less so than as numpy arrays: the loop's budget is tens of us a step).
        """
        t = meas.t
        if not self._schedule(t):
            return self._last.held(t, False)
        s, g = self.settings, self.gains
        rd, vd, ad = r_des.tolist(), v_des.tolist(), a_des.tolist()
        try:
            target = [rd[i] + self._lead[i] * vd[i] + self._lead2[i] * ad[i] for i in range(3)]
            if self._p_k is None or t - self._t_model >= g.model_period - 1e-9:
                self._refresh(t, np.array(target))
            assert self._p_k is not None
            pos, vel = meas.position.tolist(), meas.velocity.tolist()
            e = [pos[i] - rd[i] for i in range(3)]
            ed = [vel[i] - vd[i] for i in range(3)]
            dt = self.period
            integral = [self._int3[i] + e[i] * dt for i in range(3)]
            kp, kd, ki = self._kp, self._kd, self._ki
            sigma = [kp[i] * e[i] + kd[i] * ed[i] + ki[i] * integral[i] for i in range(3)]
            d = [target[i] - self._rk[i] - sigma[i] for i in range(3)]
            Ji, pk = self._Ji, self._pk
            wanted = [pk[i] + Ji[i][0] * d[0] + Ji[i][1] * d[1] + Ji[i][2] * d[2] for i in range(3)]
            if not all(math.isfinite(w) for w in wanted):
                raise FloatingPointError("non-finite command")
        except (ValueError, FloatingPointError, np.linalg.LinAlgError, ArithmeticError):
            self.nonfinite += 1
            self._last = self._last.held(t, True, self.nonfinite)
            return self._last
        prev = self._last.pressure.tolist()
        step, lo, hi = s.slew_rate * dt, s.p_min, s.p_max
        p = [min(max(min(max(wanted[i], prev[i] - step), prev[i] + step), lo), hi) for i in range(3)]
        tol = 1e-9 * max(1.0, hi - lo)
        saturated = any(abs(p[i] - wanted[i]) > tol for i in range(3))
        if not saturated:
            self._int3 = integral
        area = self._areas
        data = np.zeros(_N_OUT)
        data[_SLOTS] = (
            p
            + e
            + ed
            + sigma
            + self._int3
            + [
                wanted[0] * area[0] + wanted[1] * area[1] + wanted[2] * area[2],
                p[0] * area[0] + p[1] * area[1] + p[2] * area[2],
                1.0,
                float(saturated),
            ]
        )
        self.last = ControlOutput(t, data, self.nonfinite, True)  # (the setter: the next slew starts here)
        return self._last

    def update_state(self, *args: Any, **kwargs: Any) -> ControlOutput:
        """Not fused: the runner calls :meth:`update` for a subclass (sim/runner.py)."""
        raise NotImplementedError("position3d takes update(measurement, ...)")

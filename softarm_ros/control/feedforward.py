"""The rod's tip force taken from the model at the set-point, ahead of the regulators (``force_source: setpoint``).

Eq. 20 feeds the tip's internal force n_L into the command. From the plant's state (the paper) or from the measured
tip (``estimate``) that is the force holding the tip where it is now: it cancels the arm's stiffness, and the loop
is left a double integrator that only a fast, delay-free actuation holds. Through regulators with a lag tau and a
dead time Td the cancelled stiffness comes back late, which is negative damping of about (EA/L0)(tau + Td): more than
the rod's own 3 eta A/L0 (docs/model.md, "Control from a measured pose"). Here n_L is instead the model's force at
the set-point (:class:`~softarm_ros.control.estimator.TipWrenchEstimator`, eq. 11-12, with the tip straight, R = I:
extension mode), the set-point extrapolated to t + Td by its own velocity and acceleration (it reaches the rod Td
later), and the regulators' first-order lag inverted on it (p_cmd = p + tau dp/dt, the derivative over one control
period): a feedforward free of measurement noise. The arm's stiffness then stays in the loop, and the law's feedback
only corrects what the model gets wrong (config/controller_hardware.yaml).
"""

from __future__ import annotations

import numpy as np

from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings
from .estimator import TipWrenchEstimator

__all__ = ["SetpointFeedforward"]

_EYE = np.eye(3)
_ZERO = np.zeros(3)


class SetpointFeedforward:
    """n_L and m_L of the nominal arm at the set-point, taken ahead of the regulators' dead time and lag.

    Parameters
    ----------
    arm : the nominal arm (the controller's model).
    regulator : the controller's model of the regulators (``regulator.time_constant``, ``regulator.dead_time``;
        what ``softarm calibrate --regulator`` fits); 0 and 0: none, the force at the set-point itself.
    period : the controller's period, s (the step of the lag's derivative).
    """

    def __init__(self, arm: ArmParameters, regulator: RegulatorSettings, period: float) -> None:
        self.wrench = TipWrenchEstimator(arm)
        self.dead_time = float(regulator.dead_time)
        self.time_constant = float(regulator.time_constant)
        self.h = float(period)

    def _at(self, ahead: float, r: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The force at the set-point ``ahead`` s on, extrapolated by its velocity and acceleration."""
        r_t = r + v * ahead + a * (0.5 * ahead * ahead)
        return self.wrench.estimate(r_t, _EYE, v + a * ahead, _ZERO, a)

    def force(self, r_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return (n_L, m_L), base frame, for the set-point's position, velocity and acceleration now.

        Parameters
        ----------
        r_des, v_des, a_des : the set-point (base frame, SI).

        Returns
        -------
        n_L (N) and m_L (N m): the model's at the set-point Td ahead, n_L with the lag inverted.
        """
        r, v, a = (np.asarray(x, dtype=float) for x in (r_des, v_des, a_des))
        n0, m0 = self._at(self.dead_time, r, v, a)
        if self.time_constant > 0.0:
            n1, _ = self._at(self.dead_time + self.h, r, v, a)
            n0 = n0 + (self.time_constant / self.h) * (n1 - n0)
        return n0, m0

"""The measured loop's stability margins, linearised (docs/model.md, "Control from a measured pose").

Extension mode along the axis, about a held set-point. The plant from the chambers' axial force F to the tip height
z is the arm's axial mode: the tip mass and a third of the rod's (the quasi-static, linear velocity profile of
estimator.py), the rod's axial stiffness EA/L0 and damping 3 eta A/L0 (eq. 12):

    G(s) = 1 / (m s^2 + c s + k),   m = m_t + rho A L0 / 3,  c = 3 eta A / L0,  k = E A / L0.

The regulators are a first-order lag and a dead time, e^{-s Td} / (tau s + 1) (sim/regulator.py); the pose reaches
the law half a capture period late on average (its latency the estimator predicts out: control/tip_estimator.py).
The law's feedback (eq. 19-20 inside the boundary layer, K = k1 + k2 for the printed saturation, k1 + k2/phi for
the clip) is the PID

    C(s) = m_t / c2 [(K c2 + c1) s + (K c1 + c3) + K c3 / s].

With ``force_source: setpoint`` (feedforward.py) the loop is L = C G A. With n_L from the tip (``plant`` through an
ideal actuator, or ``estimate``), n_L ~ k z + c z' is fed back positively through the same delays, so the loop
becomes L = (C - k - c s) G A: the arm's stiffness cancelled, late. The delays enter as Pade approximants
(python-control's ``pade``), the margins are python-control's ``stability_margins``, and the closed loop's
stability is read off its poles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings, SensorSettings
from .smc import ControllerSettings

__all__ = ["LoopMargins", "measured_loop_margins"]

_PADE_ORDER = 6


@dataclass(frozen=True)
class LoopMargins:
    """The linearised loop's margins (module docstring)."""

    stable: bool  # every closed-loop pole in the left half plane
    phase_margin_deg: float  # at the gain crossover (inf: none)
    gain_margin_db: float  # at the phase crossover (inf: none)
    crossover: float  # rad/s, the gain crossover
    delay_margin: float  # s of extra pure delay the loop tolerates at the crossover (PM / w_c)
    delay_budget: float  # s: dead time + half a capture period (the lag tau enters as its pole)


def measured_loop_margins(
    controller: ControllerSettings,
    arm: ArmParameters,
    regulator: RegulatorSettings,
    sensor: SensorSettings,
    extra_delay: float = 0.0,
) -> LoopMargins:
    """The margins of the linearised loop of ``controller`` on ``arm`` through ``regulator`` and ``sensor``.

    Parameters
    ----------
    controller : the law's gains and its force source.
    arm : the arm (its tip mass, axial stiffness and damping).
    regulator : the regulators' lag and dead time.
    sensor : the capture system (its rate: half a period of hold).
    extra_delay : s of further delay (a late estimate, the bridge's cycle).

    Returns
    -------
    The :class:`LoopMargins`.
    """
    import control as ct  # optional: control (python-control, the [test] and [design] extras)

    s = controller
    K = s.k1 + (s.k2 if s.saturation == "printed" else s.k2 / s.phi)
    m_t = arm.tip_mass
    m = m_t + arm.mass_per_length * arm.length / 3.0
    k = arm.axial_stiffness / arm.length
    c = arm.axial_damping / arm.length
    d_gain = m_t / s.c2 * (K * s.c2 + s.c1)
    p_gain = m_t / s.c2 * (K * s.c1 + s.c3)
    i_gain = m_t / s.c2 * K * s.c3
    if s.force_source == "setpoint":
        law = ct.tf([d_gain, p_gain, i_gain], [1.0, 0.0])
    else:  # n_L of the tip, fed back positively: C - (k + c s)
        law = ct.tf([d_gain - c, p_gain - k, i_gain], [1.0, 0.0])
    budget = regulator.dead_time + (0.5 / sensor.rate if sensor.rate > 0.0 else 0.0)
    delay = budget + extra_delay
    actuator = ct.tf([1.0], [regulator.time_constant, 1.0]) if regulator.time_constant > 0.0 else ct.tf([1.0], [1.0])
    if delay > 0.0:
        num, den = ct.pade(delay, _PADE_ORDER)
        actuator = actuator * ct.tf(num, den)
    loop = law * ct.tf([1.0], [m, c, k]) * actuator
    gm, pm, _, _, wgc, _ = ct.stability_margins(
        loop, returnall=False
    )  # gain, phase, stability margin; their frequencies
    closed = ct.feedback(loop, 1)
    stable = bool(np.all(np.real(closed.poles()) < 0.0))
    gm_db = 20.0 * math.log10(gm) if gm is not None and np.isfinite(gm) and gm > 0 else math.inf
    pm = float(pm) if pm is not None and np.isfinite(pm) else math.inf
    wgc = float(wgc) if wgc is not None and np.isfinite(wgc) else math.nan
    delay_margin = math.radians(pm) / wgc if wgc > 0 and np.isfinite(pm) else math.inf
    return LoopMargins(stable, pm, gm_db, wgc, delay_margin, budget)

"""The chambers' pressure regulators as a real arm has them: lag, dead time, resolution and a noisy measurement.

Each chamber's pressure follows its command through a first-order lag with a dead time,
dp/dt = (p_cmd(t - Td) - p) / tau, discretised exactly for a command held over each step of the grid
(docs/model.md, "The regulators and the sensor"):

    p_{k+1} = p_k + (1 - exp(-dt / tau)) (u_k - p_k),    u_k = p_cmd,{k - n},  n = round(Td / dt)

so that a step of the command at t_0 is, at every t_k, exactly 1 - exp(-(t_k - n dt) / tau) of the way there.
The pressure the rod feels (the applied pressure) is p quantised to ``regulator.resolution``; the measured one is
the applied one plus white noise of std ``regulator.noise`` (a ``numpy.random.Generator`` seeded with
``regulator.seed``, so a run is reproducible). With every value 0 the regulator is ideal: the plant then applies the
command itself, untouched (:meth:`RegulatorSettings.ideal`, :func:`regulator_for`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import config
from ..arm.hardware import RegulatorSettings

__all__ = ["Regulator", "regulator_for"]


class Regulator:
    """The three chambers' regulators on the step grid of ``dt`` (see the module docstring).

    :meth:`reset` puts them at rest at a pressure (the command held since long before t_0); each :meth:`step`
    takes the command held over [t_k, t_{k+1}] and returns the applied pressure at t_{k+1}; :attr:`measured` is
    the measured pressure of the newest step (the applied one plus noise).
    """

    def __init__(self, settings: RegulatorSettings, dt: float) -> None:
        self.settings = settings
        self.dt = float(dt)
        tau = settings.time_constant
        # the exact discretisation of the lag for a held input (docs/model.md, "The regulators and the sensor")
        self.gain = 1.0 if tau == 0.0 else -math.expm1(-self.dt / tau)
        self.delay_steps = int(round(settings.dead_time / self.dt))
        self.rng = np.random.default_rng(settings.seed)
        self.state = np.zeros(3)  # p_k before quantisation, Pa
        self.applied = np.zeros(3)  # the pressure the rod feels at t_k, Pa
        self.measured = np.zeros(3)  # the measured pressure at t_k, Pa
        self._queue: deque[np.ndarray] = deque()

    def _quantised(self, p: np.ndarray) -> np.ndarray:
        q = self.settings.resolution
        return p.copy() if q == 0.0 else np.round(p / q) * q

    def _measure(self) -> np.ndarray:
        noise = self.settings.noise
        self.measured = self.applied + (self.rng.normal(0.0, noise, 3) if noise > 0.0 else 0.0)
        return self.measured

    def reset(self, pressure: Any) -> np.ndarray:
        """At rest at ``pressure`` (the commands before t_0 were it); return the applied pressure at t_0."""
        p = np.array(pressure, dtype=float)
        self.state = p.copy()
        self._queue = deque(p.copy() for _ in range(self.delay_steps))
        self.applied = self._quantised(p)
        self._measure()
        return self.applied

    def snapshot(self) -> tuple[Any, ...]:
        """Everything a step changes (the generator's state included), for :meth:`restore`."""
        return (self.state, self.applied, self.measured, tuple(self._queue), self.rng.bit_generator.state)

    def restore(self, saved: tuple[Any, ...]) -> None:
        """Go back to a :meth:`snapshot` (a step the rod could not take did not happen)."""
        self.state, self.applied, self.measured, queue, self.rng.bit_generator.state = saved
        self._queue = deque(queue)

    def step(self, command: Any) -> np.ndarray:
        """The command held over [t_k, t_{k+1}] in; the applied pressure at t_{k+1} out (copy it to keep it)."""
        self._queue.append(np.array(command, dtype=float))
        u = self._queue.popleft()
        # no lag: the delayed command itself (p + (u - p) rounds)
        self.state = u if self.gain == 1.0 else self.state + self.gain * (u - self.state)
        self.applied = self._quantised(self.state)
        self._measure()
        return self.applied

    def hold(self, chamber: int, value: float) -> None:
        """Hold one chamber's output (0-based) at ``value`` (Pa) for the current step: a stuck regulator
        (sim/faults.py); the applied and the measured pressure follow it."""
        self.state[chamber] = value
        self.applied = self._quantised(self.state)
        self._measure()


def regulator_for(params: Mapping[str, Any], dt: float) -> Regulator | None:
    """The regulators of validated parameters ``params``; None where they are ideal (the plant applies commands)."""
    s = config.settings(RegulatorSettings, params)
    return None if s.ideal else Regulator(s, dt)

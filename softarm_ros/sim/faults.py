"""Plant faults on a schedule: what a real arm does when it stops being the arm the model knows (docs/model.md,
"The twin").

A scenario's ``faults:`` list, each entry ``{t, kind, ...}`` from time t (s) on, for the rest of the run:

- ``{kind: leak, chamber: 1-3, fraction: 0-1}``: the chamber loses that share of its pressure downstream of its
  regulator: the rod feels (1 - fraction) of the applied pressure, the regulator still measures its own output;
- ``{kind: stuck_regulator, chamber: 1-3}``: the chamber's regulator holds its output (applied and measured) at
  the value it had at t, whatever it is commanded (needs the regulator model: ``regulator.*`` not all 0);
- ``{kind: payload, mass: kg}``: a mass picked up at the tip: its weight m G on the tip, base frame (its inertia is
  not modelled: at the set-points' accelerations, below 2 m/s^2, it is under a fifth of the weight);
- ``{kind: sensor_freeze}``: the capture driver repeats its last pose (new stamps, the same pose);
- ``{kind: marker_slip, offset: [x, y, z]}``: the rigid body slips on the tip by ``offset`` (m, tip frame), added
  to ``sensor.marker_offset``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError

__all__ = ["FAULT_KINDS", "Fault", "FaultSchedule", "parse_faults"]

FAULT_KINDS = ("leak", "stuck_regulator", "payload", "sensor_freeze", "marker_slip")
_KEYS = {
    "leak": ("chamber", "fraction"),
    "stuck_regulator": ("chamber",),
    "payload": ("mass",),
    "sensor_freeze": (),
    "marker_slip": ("offset",),
}
_EPS = 1e-9  # s: times on the grid


@dataclass(frozen=True)
class Fault:
    """One scheduled fault (module docstring)."""

    t: float  # s, from when
    kind: str
    chamber: int = 0  # 1-3 (leak, stuck_regulator); 0: none
    fraction: float = 0.0  # leak
    mass: float = 0.0  # payload, kg
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # marker_slip, m, tip frame

    def active(self, t: float) -> bool:
        """Whether the fault acts at time t."""
        return t >= self.t - _EPS

    def describe(self) -> dict[str, Any]:
        """JSON-ready: kind, t and what the kind takes."""
        out: dict[str, Any] = {"kind": self.kind, "t": self.t}
        for key in _KEYS[self.kind]:
            value = getattr(self, key)
            out[key] = list(value) if isinstance(value, tuple) else value
        return out


@dataclass(frozen=True)
class FaultSchedule:
    """The scenario's faults, in time order."""

    faults: tuple[Fault, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.faults)

    def of(self, kind: str) -> tuple[Fault, ...]:
        """The faults of one kind."""
        return tuple(f for f in self.faults if f.kind == kind)

    def leak_factors(self, t: float) -> np.ndarray:
        """The share of each chamber's applied pressure the rod feels at t (1: no leak)."""
        factors = np.ones(3)
        for f in self.of("leak"):
            if f.active(t):
                factors[f.chamber - 1] *= 1.0 - f.fraction
        return factors

    def stuck_chambers(self, t: float) -> list[int]:
        """The chambers (0-based) whose regulator is stuck at t."""
        return [f.chamber - 1 for f in self.of("stuck_regulator") if f.active(t)]

    def payload(self, t: float) -> float:
        """The mass picked up by t, kg."""
        return float(sum(f.mass for f in self.of("payload") if f.active(t)))

    def frozen(self, t: float) -> bool:
        """Whether the capture driver repeats its last pose at t."""
        return any(f.active(t) for f in self.of("sensor_freeze"))

    def marker_shift(self, t: float) -> np.ndarray:
        """The marker's slip by t, m (tip frame)."""
        shift = np.zeros(3)
        for f in self.of("marker_slip"):
            if f.active(t):
                shift += np.asarray(f.offset, dtype=float)
        return shift


def _number(raw: Any, key: str, where: str, lo: float, hi: float) -> float:
    value = raw.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= float(value) <= hi:
        raise ScenarioError(f"{where}: {key} = {value!r}: expected a number in [{lo:g}, {hi:g}]")
    return float(value)


def parse_faults(raw: Any, where: str, duration: float) -> FaultSchedule:
    """Validate a scenario's ``faults:`` list (module docstring) into a :class:`FaultSchedule`.

    Parameters
    ----------
    raw : the parsed YAML value (None: no faults).
    where : the file, for the messages.
    duration : the run's length, s (a fault must start within it).

    Returns
    -------
    The schedule; anything wrong is a one-line :class:`ScenarioError` naming the entry and the key.
    """
    if raw is None:
        return FaultSchedule()
    if not isinstance(raw, Sequence) or isinstance(raw, (str, bytes)):
        raise ScenarioError(f"{where}: faults: expected a list of {{t, kind, ...}} entries")
    faults = []
    for i, item in enumerate(raw):
        at = f"{where}: faults[{i}]"
        if not isinstance(item, dict):
            raise ScenarioError(f"{at}: expected a mapping {{t, kind, ...}}")
        kind = item.get("kind")
        if kind not in FAULT_KINDS:
            raise ScenarioError(f"{at}: kind = {kind!r}: expected one of {', '.join(FAULT_KINDS)}")
        allowed = ("t", "kind", *_KEYS[kind])
        for key in item:
            if key not in allowed:
                raise ScenarioError(f"{at}: unknown key {key!r} for a {kind} (allowed: {', '.join(allowed)})")
        for key in allowed:
            if key not in item:
                raise ScenarioError(f"{at}: a {kind} needs {key!r} (keys: {', '.join(allowed)})")
        t = _number(item, "t", at, 0.0, duration)
        args: dict[str, Any] = {}
        if "chamber" in _KEYS[kind]:
            chamber = item["chamber"]
            if isinstance(chamber, bool) or chamber not in (1, 2, 3):
                raise ScenarioError(f"{at}: chamber = {chamber!r}: expected 1, 2 or 3")
            args["chamber"] = int(chamber)
        if kind == "leak":
            args["fraction"] = _number(item, "fraction", at, 0.0, 1.0)
        if kind == "payload":
            args["mass"] = _number(item, "mass", at, 0.0, 10.0)
        if kind == "marker_slip":
            offset = item["offset"]
            if not (isinstance(offset, list) and len(offset) == 3 and all(isinstance(v, (int, float)) for v in offset)):
                raise ScenarioError(f"{at}: offset = {offset!r}: expected [x, y, z], m")
            if not all(abs(float(v)) <= 0.1 for v in offset):
                raise ScenarioError(f"{at}: offset = {offset!r}: each component within 0.1 m")
            args["offset"] = tuple(float(v) for v in offset)
        faults.append(Fault(t, kind, **args))
    return FaultSchedule(tuple(sorted(faults, key=lambda f: f.t)))

"""How late the loop is, and how much lateness the active gains tolerate (docs/graph.md, "Diagnostics").

The lockstep loop (docs/model.md, "The control law") applies the command computed from S_k over the step
S_k -> S_{k+1}. A step that applies an older command, computed from S_j with j < k (its answer was late,
never came, or the step was taken in a burst to catch up), runs with an extra loop delay of (k - j) dt. A
schedule may have a delay by design (``nominal``: realtime mode applies the answer to S_{k-1} at the latest,
the one period of computation a real-time controller has); a step is late when its command is older than
that. The :class:`LoopMonitor` takes that age for every step and gives the share of late or unanswered periods and the
mean and 99th percentile of the delay; :func:`tolerated_delay` is the delay the gains stand.

The tolerated delay is the delay margin of the linearised extension-mode loop. With n_L fed back (eq. 20) the
tip error e obeys e'' = a - a_des with the commanded acceleration of "The control law": inside the boundary
layer (K = k1 + k2 for the printed saturation, k1 + k2/phi for the clip)

    c2 e''' + (c2 K + c1) e'' + (K c1 + c3) e' + K c3 e = 0,

i.e. an open loop L(s) = (a2 s^2 + a1 s + a0) / s^3 with a2 = K + c1/c2, a1 = (K c1 + c3)/c2, a0 = K c3/c2.
At its crossover w_c (|L(j w_c)| = 1) the phase margin is PM; a pure delay T takes w_c T of it. The delay
tolerated is the one that leaves ``min_margin_deg`` (30 deg), minus the half period the sample-and-hold
itself costs: T_tol = (PM - PM_min) / w_c - dt/2. The paper's gains (k1 = k2 = 500, c1 = 5, c2 = 0.1 s,
c3 = 1/s) cross over at 1052 rad/s with PM = 87 deg: about 0.45 ms at dt = 1 ms; the realtime gain set
(config/controller_realtime.yaml, k1 = k2 = 20, c3 = 0.5/s) at 92 rad/s with PM = 76 deg: about 8.3 ms.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from .smc import ControllerSettings

__all__ = ["LoopMonitor", "LoopReport", "SHARE_LIMIT", "loop_polynomial", "tolerated_delay"]

SHARE_LIMIT = 0.01  # late or unanswered periods above this share: WARN
MIN_MARGIN_DEG = 30.0


def loop_polynomial(s: ControllerSettings) -> tuple[float, float, float]:
    """Return (a2, a1, a0) of the linearised open loop L(s) = (a2 s^2 + a1 s + a0) / s^3 (module docstring).

    Parameters
    ----------
    s : the controller's settings.

    Returns
    -------
    (a2, a1, a0).
    """
    c1, c2, c3, k1, k2, phi = s.c1, s.c2, s.c3, s.k1, s.k2, s.phi
    K = k1 + (k2 if s.saturation == "printed" else k2 / phi)
    return K + c1 / c2, (K * c1 + c3) / c2, K * c3 / c2


def _crossover(a2: float, a1: float, a0: float) -> tuple[float, float]:
    """Return (w_c in rad/s, phase margin in rad) of L(s) = (a2 s^2 + a1 s + a0) / s^3."""

    def mag(w: float) -> float:
        return abs(complex(a0 - a2 * w * w, a1 * w)) / w**3

    lo, hi = 1e-6, 1e9
    for _ in range(200):  # |L| falls monotonically with w: bisection in log w
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if mag(mid) > 1.0 else (lo, mid)
    w = math.sqrt(lo * hi)
    phase = math.atan2(a1 * w, a0 - a2 * w * w) - 1.5 * math.pi
    return w, math.pi + phase


def tolerated_delay(s: ControllerSettings, dt: float | None = None, min_margin_deg: float = MIN_MARGIN_DEG) -> float:
    """Return the loop delay (s) the gains tolerate (``max_loop_delay`` if > 0).

    Parameters
    ----------
    s : the controller's settings.
    dt : the loop's sample period (default 1 / rate).
    min_margin_deg : the phase margin kept, deg.

    Returns
    -------
    The delay, s (>= 0).
    """
    if s.max_loop_delay > 0.0:
        return s.max_loop_delay
    w, pm = _crossover(*loop_polynomial(s))
    period = float(dt) if dt is not None else 1.0 / s.rate
    return max(0.0, (pm - math.radians(min_margin_deg)) / w - 0.5 * period)


@dataclass
class LoopReport:
    """The loop's timing over a window of periods (or the whole run)."""

    periods: int
    late: int
    late_share: float
    delay_mean: float  # s
    delay_p99: float  # s
    tolerated: float  # s
    share_ok: bool
    delay_ok: bool
    delayed: int = 0  # periods that applied an answer to an older state than their own (any delay, even nominal)

    @property
    def ok(self) -> bool:
        """Whether both checks pass."""
        return self.share_ok and self.delay_ok

    def problems(self) -> list[str]:
        """Return what is wrong, as short phrases (empty when ok)."""
        out = []
        if not self.share_ok:
            out.append(f"{self.late_share * 100:.3g} % of periods late or unanswered (> {SHARE_LIMIT * 100:g} %)")
        if not self.delay_ok:
            out.append(f"loop delay {self.delay_mean * 1e3:.3g} ms > {self.tolerated * 1e3:.3g} ms the gains tolerate")
        return out

    def line(self, delay: str = "loop delay", p99: bool = True) -> str:
        """Return the end-of-run log line: the counts, the delay (``delay`` names it), and ``ok`` or ``WARN, why``."""
        text = (
            f"loop check: {self.late} of {self.periods} periods late or unanswered "
            f"({self.late_share * 100:.3g} %), {delay} mean {self.delay_mean * 1e3:.3g} ms"
            + (f", p99 {self.delay_p99 * 1e3:.3g} ms" if p99 else "")
            + f" (tolerated {self.tolerated * 1e3:.3g} ms)"
        )
        return text + (": ok" if self.ok else ": WARN, " + "; ".join(self.problems()))

    def values(self, prefix: str = "") -> dict[str, Any]:
        """Return the diagnostics key/values."""
        return {
            f"{prefix}periods": self.periods,
            f"{prefix}late_periods": self.late,
            f"{prefix}late_share": self.late_share,
            f"{prefix}loop_delay_mean": self.delay_mean,
            f"{prefix}loop_delay_p99": self.delay_p99,
            f"{prefix}loop_delay_tolerated": self.tolerated,
            f"{prefix}delayed_periods": self.delayed,
            f"{prefix}loop_check": "ok" if self.ok else "warn",
        }


class LoopMonitor:
    """Count late or unanswered periods and the loop delay, per step (module docstring)."""

    def __init__(self, tolerated: float, window: int = 1000, nominal: float = 0.0) -> None:
        self.tolerated = float(tolerated)
        self.nominal = float(nominal)  # s: the delay the loop's schedule has by design (realtime: one period)
        self.periods = 0
        self.late = 0
        self.delayed = 0  # periods whose command answered an older state than the step's own (age > 0)
        self._sum = 0.0
        self._ages: deque[float] = deque(maxlen=int(window))
        self._hist: dict[int, int] = {}  # age in microseconds -> count (the run's p99 at constant memory)

    def period(self, age: float) -> None:
        """Record one step that applied a command computed from a state ``age`` s older than the step's own."""
        age = max(0.0, float(age))
        self.periods += 1
        if age > self.nominal + 1e-9:
            self.late += 1
        if age > 1e-9:
            self.delayed += 1
        self._sum += age
        self._ages.append(age)
        key = int(round(age * 1e6))
        self._hist[key] = self._hist.get(key, 0) + 1

    def report(self, window: bool = True) -> LoopReport:
        """Return the report over the newest ``window`` periods (``window=False``: the whole run)."""
        if window:
            a = np.fromiter(self._ages, dtype=float, count=len(self._ages))
            n = len(a)
            late = int(np.count_nonzero(a > self.nominal + 1e-9))
            delayed = int(np.count_nonzero(a > 1e-9))
            mean = float(a.mean()) if n else 0.0
            p99 = float(np.percentile(a, 99)) if n else 0.0
        else:
            n, late, delayed = self.periods, self.late, self.delayed
            mean = self._sum / n if n else 0.0
            p99 = 0.0
            if n:
                need, seen = 0.99 * n, 0
                for key in sorted(self._hist):
                    seen += self._hist[key]
                    if seen >= need:
                        p99 = key * 1e-6
                        break
        share = late / n if n else 0.0
        return LoopReport(
            n, late, share, mean, p99, self.tolerated, share <= SHARE_LIMIT, mean <= self.tolerated, delayed
        )

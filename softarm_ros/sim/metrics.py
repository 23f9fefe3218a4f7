"""Performance numbers of closed-loop runs (docs/validation.md): steps, tracking, disturbance.

All functions take plain arrays (time, tip z, set-point z...) as read from a run's CSV columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DisturbanceMetrics", "StepMetrics", "disturbance_metrics", "step_metrics", "tracking_metrics"]


@dataclass(frozen=True)
class StepMetrics:
    """One set-point step from ``z_from`` to ``z_to`` starting at ``t_step``, held until ``t_end``."""

    t_step: float
    t_end: float
    z_from: float
    z_to: float
    overshoot_percent: float  # max excursion beyond z_to, in % of |z_to - z_from|
    end_error: float  # |z - z_to| at the end of the hold, m
    settling_time: float  # s after t_step until |z - z_to| stays within band * |step|


def step_metrics(
    t: np.ndarray,
    z: np.ndarray,
    steps: Sequence[tuple[float, float]],
    z_start: float,
    targets: Sequence[float],
    band: float = 0.02,
) -> list[StepMetrics]:
    """Return overshoot, end-of-hold error and settling time of each (t_step, t_end) step."""
    out = []
    z_prev = z_start
    for (t0, t1), z_to in zip(steps, targets):
        mask = (t >= t0 - 1e-12) & (t < t1 - 1e-12)
        tt, zz = t[mask], z[mask]
        delta = z_to - z_prev
        if not len(zz):  # the run ended before this step: nothing measured (a run shorter than its trajectory)
            nan = float("nan")
            out.append(StepMetrics(t0, t1, z_prev, z_to, nan, nan, nan))
            z_prev = z_to
            continue
        sign = 1.0 if delta >= 0 else -1.0
        over = max(0.0, float(np.max(sign * (zz - z_to))))
        outside = np.nonzero(np.abs(zz - z_to) > band * abs(delta))[0]
        settle = 0.0 if outside.size == 0 else float(tt[min(outside[-1] + 1, len(tt) - 1)] - t0)
        out.append(
            StepMetrics(
                t0, t1, z_prev, z_to, 100.0 * over / abs(delta) if delta else 0.0, float(abs(zz[-1] - z_to)), settle
            )
        )
        z_prev = z_to
    return out


def tracking_metrics(t: np.ndarray, error: np.ndarray, t_from: float) -> tuple[float, float]:
    """Return (RMS, peak) of the error for t >= t_from."""
    e = error[t >= t_from - 1e-12]
    return float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))


@dataclass(frozen=True)
class DisturbanceMetrics:
    """How a tip pulse on [t_on, t_off) was rejected."""

    deviation: float  # max |z - z_des| during the pulse, m
    after: float  # max |z - z_des| from t_off + recovery to the end, m
    peak_tilt_deg: float  # max tilt from t_on to the end
    pressure_before: np.ndarray  # (3,) just before t_on, Pa
    pressure_change: np.ndarray  # (3,) mean change during the pulse relative to before, Pa


def disturbance_metrics(
    t: np.ndarray,
    z: np.ndarray,
    z_des: np.ndarray,
    tilt_deg: np.ndarray,
    pressures: np.ndarray,
    t_on: float,
    t_off: float,
    recovery: float = 0.5,
) -> DisturbanceMetrics:
    """Return the deviation during the pulse, the error after it, the peak tilt and the pressure moves."""
    e = np.abs(z - z_des)
    during = (t >= t_on - 1e-12) & (t < t_off - 1e-12)
    after = t >= t_off + recovery - 1e-12
    before = int(np.nonzero(t < t_on - 1e-12)[0][-1])
    p = np.asarray(pressures, float)  # (n, 3)
    return DisturbanceMetrics(
        float(e[during].max()),
        float(e[after].max()),
        float(tilt_deg[t >= t_on - 1e-12].max()),
        p[before].copy(),
        p[during].mean(axis=0) - p[before],
    )


def end_of_hold_errors(
    t: np.ndarray, error: np.ndarray, holds: Sequence[tuple[float, float]], last: float = 0.3
) -> list[float]:
    """Return the mean error (signed, m) over the last ``last`` s of each (start, end) hold (NaN: no sample)."""
    out = []
    for _, t1 in holds:
        w = (t >= t1 - last - 1e-12) & (t < t1 - 1e-12)
        out.append(float(np.mean(error[w])) if w.any() else float("nan"))
    return out


def high_frequency_rms(t: np.ndarray, signal: np.ndarray, cutoff: float = 10.0, t_from: float = 0.0) -> float:
    """Return the RMS of ``signal``'s content above ``cutoff`` Hz for t >= t_from: a 4th-order Butterworth high-pass
    run forward and backward (scipy.signal's ``sosfiltfilt``, no phase shift) on the uniformly sampled series."""
    from scipy import signal as sp_signal  # on first use: a run without these figures does not load scipy.signal

    fs = 1.0 / float(t[1] - t[0])
    sos = sp_signal.butter(4, cutoff, "highpass", fs=fs, output="sos")
    hf = sp_signal.sosfiltfilt(sos, np.asarray(signal, dtype=float))
    h = hf[t >= t_from - 1e-12]
    return float(np.sqrt(np.mean(h * h)))

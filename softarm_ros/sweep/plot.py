"""``softarm plot --sweep RESULTS.csv``: each metric of a sweep against each swept parameter (scatter)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..figures import pyplot, save_figure
from .engine import read_results
from .errors import SweepError

__all__ = ["plot_sweep"]

# The metrics drawn first when present (the rest follow, up to MAX_METRICS rows).
PREFERRED = (
    "tracking_rms_m",
    "tracking_peak_m",
    "step1_overshoot_pct",
    "step1_settling_s",
    "pulse1_deviation_m",
    "p_peak_pa",
    "saturated_share",
)
MAX_METRICS = 6


def _floats(rows: list[dict[str, str]], key: str) -> np.ndarray:
    out = []
    for row in rows:
        try:
            out.append(float(row.get(key) or "nan"))
        except ValueError:
            out.append(math.nan)
    return np.array(out)


def plot_sweep(results: str | Path, out: str | Path, title: str = "") -> Path:
    """Draw the figure; return its path."""
    header, rows = read_results(results)
    if "status" not in header or "index" not in header:
        raise SweepError(f"{results}: not a sweep results file (no index/status columns)")
    params = header[1 : header.index("status")]
    metrics = header[header.index("wall_s") + 1 :]
    ok = [r for r in rows if r.get("status") == "ok"]
    if not ok or not params:
        raise SweepError(f"{results}: no completed run to plot ({len(rows)} rows, {len(ok)} ok)")
    chosen = [m for m in PREFERRED if m in metrics] + [m for m in metrics if m not in PREFERRED]
    chosen = [m for m in chosen if np.isfinite(_floats(ok, m)).any()][:MAX_METRICS]
    plt = pyplot()
    fig, axes = plt.subplots(
        len(chosen),
        len(params),
        figsize=(3.2 * len(params) + 0.8, 2.2 * len(chosen) + 0.6),
        squeeze=False,
        sharex="col",
    )
    for j, p in enumerate(params):
        x = _floats(ok, p)
        for i, m in enumerate(chosen):
            ax = axes[i][j]
            ax.plot(x, _floats(ok, m), "o", ms=3)
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(m, fontsize=8)
            if i == len(chosen) - 1:
                ax.set_xlabel(p, fontsize=8)
    failed = len(rows) - len(ok)
    fig.suptitle((title or Path(results).name) + f": {len(ok)} ok, {failed} failed")
    fig.tight_layout()
    return save_figure(fig, out, "--out", SweepError)

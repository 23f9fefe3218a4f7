"""What a fit leaves behind: the fitted ROS parameter file and a figure of measured against fitted."""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import CalibrationError
from ..figures import pyplot, save_figure
from .fit import FitResult

__all__ = ["plot_fit", "write_parameter_file", "write_parameters"]


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        node = tree
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return tree


def write_parameter_file(path: str | Path, result: FitResult, data: Sequence[str]) -> Path:
    """Write every ``arm.*`` value of the fitted parameters as a ROS parameter file (``/**: ros__parameters:``).

    All arm keys are written (not only the fitted ones), so the file describes the whole arm: loaded over
    the package defaults (``--config``) it gives the fitted arm whatever the recording or scenario said.
    """
    path = Path(path)
    arm = {
        k: (list(map(float, v)) if isinstance(v, (list, tuple)) else float(v))
        for k, v in sorted(result.fitted_params.items())
        if k.startswith("arm.")
    }
    s = result.summary()
    head = [
        f"# Arm parameters fitted by `softarm calibrate` ({datetime.datetime.now().isoformat(timespec='seconds')})",
        "# data: " + " ".join(map(str, data)),
    ]
    for key, entry in s["parameters"].items():
        head.append(f"# {key}: {entry['initial']} -> {entry['value']}, 95 % interval {entry['ci95']}")
    head.append(f"# residual RMS {s['residual_rms_before_m']:.3e} m -> {s['residual_rms_after_m']:.3e} m")
    head += [f"# warning: {w}" for w in s["warnings"]]
    return write_parameters(path, head, arm)


def write_parameters(path: str | Path, head: Sequence[str], values: dict[str, Any]) -> Path:
    """Write flat ``values`` (``{"group.key": value}``) as a ROS parameter file (``/**: ros__parameters:``) below the
    comment lines ``head``; the one writer of the fitted files (calibration, registration, regulators)."""
    path = Path(path)
    body = yaml.safe_dump({"/**": {"ros__parameters": _nest(values)}}, default_flow_style=None, sort_keys=True)
    try:
        path.write_text("\n".join(head) + "\n" + body, encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"--out {path}: cannot write ({exc.strerror})") from None
    return path


def plot_fit(result: FitResult, out: str | Path, title: str = "") -> Path:
    """Measured against fitted (and initial) tip coordinates, point by point; the error norms below."""
    plt = pyplot()
    meas, before, after = result.measured, result.predicted_before, result.predicted_after
    idx = np.arange(len(meas))
    fig, axes = plt.subplots(4, 1, figsize=(8.0, 9.0), sharex=True)
    for j, ax in enumerate(axes[:3]):
        ax.plot(idx, 1e3 * meas[:, j], "k.", ms=4, label="measured")
        ax.plot(idx, 1e3 * before[:, j], color="C0", lw=0.8, ls=":", label="initial model")
        ax.plot(idx, 1e3 * after[:, j], color="C1", lw=1.0, label="fitted model")
        ax.set_ylabel(f"tip {'xyz'[j]} (mm)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    ax = axes[3]
    ax.semilogy(idx, np.maximum(result.before, 1e-12), color="C0", lw=0.8, ls=":", label="initial")
    ax.semilogy(idx, np.maximum(result.after, 1e-12), color="C1", lw=1.0, label="fitted")
    ax.set_ylabel("|error| (m)")
    ax.set_xlabel("data point (rows of the files in order)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    s = result.summary()
    fig.suptitle(
        title
        or "softarm calibrate: "
        + ", ".join(
            f"{k} = " + (format(v["value"], ".6g") if not isinstance(v["value"], list) else f"x{v['factor']:.4g}")
            for k, v in s["parameters"].items()
        ),
        fontsize=9,
    )
    fig.tight_layout()
    return save_figure(fig, out, "--report", CalibrationError)

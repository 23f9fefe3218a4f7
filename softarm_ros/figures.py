"""Figures without a display: matplotlib on its Agg backend, and saving with a one-line error (no ROS)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import SoftarmError

__all__ = ["pyplot", "save_figure"]


def pyplot() -> Any:
    """Return ``matplotlib.pyplot`` on the Agg backend (headless machines, CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, out: str | Path, option: str, error: type[SoftarmError] = SoftarmError) -> Path:
    """Save ``fig`` to ``out`` and close it; a path that cannot be written raises ``error`` naming ``option``."""
    plt = pyplot()
    out = Path(out)
    try:
        fig.savefig(out, dpi=110)
    except OSError as exc:
        raise error(f"{option} {out}: cannot write ({exc.strerror})") from None
    except ValueError as exc:
        raise error(f"{option} {out}: {exc}") from None
    finally:
        plt.close(fig)
    return out

"""The sweep's typed errors."""

from __future__ import annotations

from ..errors import SoftarmError

__all__ = ["SweepError"]


class SweepError(SoftarmError, ValueError):
    """A sweep that cannot start: a bad key, value, grid, distribution, results file or scheduler."""

"""Fit keys: ``arm.KEY`` (a scalar, or a vector scaled as a whole) or ``arm.KEY[i]`` (one component).

A fit works on dimensionless variables x = value / scale (scale = |initial value|, or 1 when it is 0), so
that E (1e5 Pa) and the chamber offset (1e-2 m) are equally conditioned. Bounds come from config SPECS.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from ..config import SPECS
from ..errors import CalibrationError

__all__ = ["FitKey", "apply_values", "parse_keys"]

_KEY = re.compile(r"^(?P<name>[A-Za-z0-9_.]+)(\[(?P<index>\d+)\])?$")
# An open lower bound of 0 (E > 0, A > 0...) becomes this fraction of the initial value: the model is
# not defined at 0, and a fit that wants to go there says so by sitting on the bound.
OPEN_BOUND_FRACTION = 1e-3


@dataclass(frozen=True)
class FitKey:
    """One fitted variable."""

    text: str  # as given: arm.second_moment, arm.second_moment[0], arm.youngs_modulus
    name: str  # the config key
    index: int | None  # component of a vector key, or None
    vector: bool  # the key is a vector (scaled as a whole when index is None)

    def initial(self, params: Mapping[str, Any]) -> float | list[float]:
        """The key's value in ``params`` (a list for a whole vector)."""
        if self.vector and self.index is None:
            return self._initial_vector(params)
        return self._initial_scalar(params)

    def _initial_scalar(self, params: Mapping[str, Any]) -> float:
        """The value of a scalar key or of one component."""
        value = params[self.name]
        return float(value[self.index]) if self.index is not None else float(value)

    def _initial_vector(self, params: Mapping[str, Any]) -> list[float]:
        """The value of a whole vector."""
        return [float(v) for v in params[self.name]]

    def scale(self, params: Mapping[str, Any]) -> float:
        """The unit of the fit variable: |initial| (for a whole vector: the variable is a factor, scale 1)."""
        if self.vector and self.index is None:
            return 1.0
        v = abs(float(self._initial_scalar(params)))
        return v if v > 0.0 else 1.0

    def x0(self, params: Mapping[str, Any]) -> float:
        """The starting fit variable."""
        if self.vector and self.index is None:
            return 1.0
        return float(self._initial_scalar(params)) / self.scale(params)

    def bounds(self, params: Mapping[str, Any]) -> tuple[float, float]:
        """Bounds of the fit variable from the key's spec (a whole vector: of its common factor)."""
        spec = SPECS[self.name]
        lo = -math.inf if spec.lo is None else float(spec.lo)
        hi = math.inf if spec.hi is None else float(spec.hi)
        if self.vector and self.index is None:
            values = self._initial_vector(params)
            pos = [abs(v) for v in values if v != 0.0]
            if lo >= 0.0:  # every element must stay in [lo, hi]: a factor in [lo/min, hi/max]
                x_lo = (lo / min(pos)) if lo > 0.0 else 0.0
                x_hi = (hi / max(pos)) if math.isfinite(hi) and pos else math.inf
            else:
                x_lo, x_hi = -math.inf, math.inf
            if spec.lo_open and spec.lo == 0.0:
                x_lo = OPEN_BOUND_FRACTION
            return x_lo, x_hi
        scale = self.scale(params)
        x_lo, x_hi = lo / scale, hi / scale
        if spec.lo_open and spec.lo == 0.0:
            x_lo = OPEN_BOUND_FRACTION * (abs(float(self._initial_scalar(params))) / scale or 1.0)
        return x_lo, x_hi

    def value(self, x: float, params: Mapping[str, Any]) -> float | list[float]:
        """The parameter value for fit variable x (a list for a whole vector)."""
        if self.vector and self.index is None:
            return [x * v for v in self._initial_vector(params)]
        return x * self.scale(params)


def parse_keys(texts: Sequence[str], params: Mapping[str, Any]) -> list[FitKey]:
    """Parse ``--fit`` items; raise :class:`CalibrationError` naming a key that cannot be fitted."""
    if not texts:
        raise CalibrationError("--fit: name at least one arm.* parameter, e.g. --fit arm.youngs_modulus")
    keys: list[FitKey] = []
    for text in texts:
        m = _KEY.match(text.strip())
        if m is None:
            raise CalibrationError(
                f"--fit {text!r}: expected KEY or KEY[i], e.g. arm.youngs_modulus or arm.second_moment[0]"
            )
        name, index = m["name"], (int(m["index"]) if m["index"] is not None else None)
        if not name.startswith("arm."):
            raise CalibrationError(f"--fit {text!r}: only arm.* parameters describe the arm and can be fitted")
        spec = SPECS.get(name)
        if spec is None:
            arm_keys = ", ".join(sorted(k for k in SPECS if k.startswith("arm.")))
            raise CalibrationError(f"--fit {text!r}: unknown parameter (arm keys: {arm_keys})")
        if spec.kind not in ("float", "vec"):
            raise CalibrationError(f"--fit {text!r}: not a numeric parameter ({spec.kind})")
        vector = spec.kind == "vec"
        if index is not None and (not vector or index >= spec.size):
            raise CalibrationError(
                f"--fit {text!r}: index out of range (a vector of {spec.size} components)"
                if vector
                else f"--fit {text!r}: {name} is a scalar, not a vector"
            )
        key = FitKey(text.strip(), name, index, vector)
        if any(k.name == name and (k.index is None or index is None or k.index == index) for k in keys):
            raise CalibrationError(f"--fit {text!r}: the same parameter is asked for twice")
        keys.append(key)
    for key in keys:
        lo, hi = key.bounds(params)
        if not lo <= key.x0(params) <= hi:
            raise CalibrationError(
                f"--fit {key.text}: the initial value {key.initial(params)} is outside the "
                f"allowed range {SPECS[key.name].describe_range()}"
            )
    return keys


def apply_values(
    params: Mapping[str, Any], keys: Sequence[FitKey], x: Iterable[float], base: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Return a plain copy of ``params`` with the fit variables ``x`` set (values relative to ``base``)."""
    base = params if base is None else base
    out = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in params.items()}
    for key, xi in zip(keys, x):
        if key.index is not None:
            vec = list(out[key.name])
            vec[key.index] = float(cast(float, key.value(float(xi), base)))  # one component: a scalar
            out[key.name] = vec
        else:
            out[key.name] = key.value(float(xi), base)
    return out

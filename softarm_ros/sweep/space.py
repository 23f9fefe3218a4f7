"""The parameter space of a sweep: a grid (Cartesian product) or seeded random samples.

Keys are those ``--set`` takes (``arm.*``, ``solver.*``, ``controller.*``...) and ``plant.arm.*`` for the simulated
arm alone (the controller's nominal model unchanged: a robustness study). Every value is validated against the
config specs before anything runs, so a bad key or an out-of-range value is one line, exit 2, nothing started.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import SPECS, validate_value
from ..errors import ConfigError
from ..sim.scenario import PLANT_PREFIX
from .errors import SweepError

__all__ = [
    "Distribution",
    "RunSpec",
    "format_value",
    "grid_runs",
    "parse_distribution",
    "parse_grid",
    "random_runs",
    "spec_key",
]


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its index and the values it sets (key -> number or text)."""

    index: int
    values: tuple[tuple[str, Any], ...]

    def sets(self) -> list[str]:
        """The run's ``--set KEY=VALUE`` items, exactly as ``softarm simulate`` would take them."""
        return [f"{k}={format_value(v)}" for k, v in self.values]

    def name(self) -> str:
        """A file-name stem naming the run by its index and values."""
        parts = [f"{k}={format_value(v)}" for k, v in self.values]
        return re.sub(r"[^A-Za-z0-9_.=+-]", "_", "_".join([f"run{self.index:04d}", *parts]))


def format_value(value: Any) -> str:
    """Text for a value that reads back (as YAML, through ``--set``) as the same value, bit for bit."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        mantissa, e, exponent = text.partition("e")
        if e:  # YAML 1.1 floats need a dot and a signed exponent: 1e-06 -> 1.0e-06
            if "." not in mantissa:
                mantissa += ".0"
            if exponent[0] not in "+-":
                exponent = "+" + exponent
            return f"{mantissa}e{exponent}"
        return text if "." in text or "inf" in text or "nan" in text else text + ".0"
    return str(value)


def spec_key(key: str) -> str:
    """The config key whose spec checks ``key`` (``plant.arm.x`` is checked as ``arm.x``)."""
    if key.startswith(PLANT_PREFIX):
        inner = key[len(PLANT_PREFIX) :]
        if not inner.startswith("arm."):
            raise SweepError(f"{key}: only arm.* parameters can be set on the plant alone (plant.arm.KEY)")
        return inner
    return key


def _check(key: str, value: Any, where: str) -> Any:
    target = spec_key(key)
    if target not in SPECS:
        raise SweepError(f"{where}: unknown parameter '{key}'")
    try:
        return validate_value(target, value, where)
    except ConfigError as exc:
        raise SweepError(str(exc)) from None


def _number(text: str, where: str) -> Any:
    text = text.strip()
    if text in ("true", "false"):
        return text == "true"
    try:
        value = float(text)
    except ValueError:
        return text  # a choice (controller.allocation=equal,...), checked by the spec
    if re.fullmatch(r"[-+]?\d+", text):
        return int(text)
    if not math.isfinite(value):
        raise SweepError(f"{where}: {text!r} is not a finite number")
    return value


def parse_grid(item: str) -> tuple[str, list[Any]]:
    """Parse ``KEY=v1,v2,...`` into the key and its validated values."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SweepError(f"--grid {item!r}: expected KEY=v1,v2,... e.g. controller.k1=250,500")
    raw = [t for t in text.split(",") if t.strip()]
    if not raw:
        raise SweepError(f"--grid {item!r}: no values (an empty grid runs nothing)")
    values = []
    for t in raw:
        v = _number(t, f"--grid {key}")
        spec = SPECS.get(spec_key(key))
        if spec is not None and spec.kind == "float" and isinstance(v, int):
            v = float(v)
        values.append(_check(key, v, f"--grid {key}"))
    return key, values


@dataclass(frozen=True)
class Distribution:
    """A seeded distribution for one key: uniform(a,b), normal(mu,sigma), lognormal(mu,sigma), relative(pct)."""

    key: str
    kind: str
    a: float
    b: float

    def sample(self, rng: np.random.Generator, nominal: float) -> float:
        """Draw one value (``relative`` is uniform within ±a % of ``nominal``)."""
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        if self.kind == "lognormal":
            return float(rng.lognormal(self.a, self.b))
        return float(nominal * (1.0 + rng.uniform(-self.a, self.a) / 100.0))


_DIST = re.compile(r"^\s*(uniform|normal|lognormal|relative)\s*\(([^()]*)\)\s*$")


def parse_distribution(item: str) -> Distribution:
    """Parse ``KEY=uniform(a,b)`` / ``normal(mu,sigma)`` / ``lognormal(mu,sigma)`` / ``relative(pct)``."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SweepError(f"--random {item!r}: expected KEY=DIST, e.g. arm.youngs_modulus=relative(20)")
    spec = SPECS.get(spec_key(key))
    if spec is None:
        raise SweepError(f"--random {key}: unknown parameter '{key}'")
    if spec.kind != "float":
        raise SweepError(f"--random {key}: only float parameters can be drawn at random ({key} is {spec.kind})")
    m = _DIST.match(text)
    if not m:
        raise SweepError(
            f"--random {item!r}: expected uniform(a,b), normal(mu,sigma), lognormal(mu,sigma) or relative(pct)"
        )
    kind = m.group(1)
    try:
        args = [float(x) for x in m.group(2).split(",")]
    except ValueError:
        raise SweepError(f"--random {item!r}: the distribution's arguments must be numbers") from None
    need = 1 if kind == "relative" else 2
    if len(args) != need or not all(math.isfinite(a) for a in args):
        raise SweepError(f"--random {item!r}: {kind} takes {need} finite number{'s' if need > 1 else ''}")
    a, b = args[0], (args[1] if need == 2 else 0.0)
    if kind == "uniform" and not a < b:
        raise SweepError(f"--random {item!r}: uniform(a,b) needs a < b")
    if kind in ("normal", "lognormal") and not b > 0:
        raise SweepError(f"--random {item!r}: {kind}(mu,sigma) needs sigma > 0")
    if kind == "relative" and not 0 < a < 100:
        raise SweepError(f"--random {item!r}: relative(pct) needs 0 < pct < 100")
    if kind == "uniform":  # both ends must be allowed values
        _check(key, a, f"--random {key}")
        _check(key, b, f"--random {key}")
    return Distribution(key, kind, a, b)


def grid_runs(grid: Sequence[tuple[str, Sequence[Any]]]) -> list[RunSpec]:
    """The Cartesian product of the grid's values, in the order given (last key varies fastest)."""
    if not grid:
        raise SweepError("empty grid: give at least one --grid KEY=v1,v2,...")
    keys = [k for k, _ in grid]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--grid: a key is given twice ({', '.join(keys)})")
    combos = itertools.product(*[values for _, values in grid])
    return [RunSpec(i, tuple(zip(keys, combo))) for i, combo in enumerate(combos)]


def random_runs(dists: Sequence[Distribution], samples: int, seed: int, nominal: Mapping[str, Any]) -> list[RunSpec]:
    """``samples`` seeded draws of every distribution; each value is validated (a draw out of range is an error)."""
    if not dists:
        raise SweepError("no --random KEY=DIST given")
    if samples < 1:
        raise SweepError(f"--samples {samples}: must be at least 1")
    keys = [d.key for d in dists]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--random: a key is given twice ({', '.join(keys)})")
    rng = np.random.default_rng(seed)
    runs = []
    for i in range(samples):
        values = []
        for d in dists:
            v = d.sample(rng, float(nominal[spec_key(d.key)]))
            values.append((d.key, _check(d.key, v, f"--random {d.key} (sample {i})")))
        runs.append(RunSpec(i, tuple(values)))
    return runs

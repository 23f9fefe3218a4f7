"""The one config loader: ROS 2 parameter YAML (``/**: ros__parameters:``), validated on load.

Every parameter the package knows is declared once in :data:`SPECS` (type, shape, range, unit).
Files, ``--set KEY=VALUE`` and scenario ``overrides`` all go through :func:`validate`, so an error
always names the key, the value and the allowed range. ROS nodes declare their parameters from the
same table (``descriptor_for``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .paths import config_path

__all__ = [
    "SPECS",
    "ConfigError",
    "Spec",
    "defaults",
    "flatten",
    "load_file",
    "load_parameters",
    "parse_set",
    "validate",
    "validate_value",
]


@dataclass(frozen=True)
class Spec:
    """What one parameter may hold."""

    kind: str  # "float", "int", "bool", "str", "vec" (a list of floats of length `size`)
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo excluded
    hi_open: bool = False  # hi excluded
    size: int = 3
    unit: str = ""
    doc: str = ""
    choices: tuple[str, ...] = ()
    each_lo: bool = True  # for "vec": the range applies to every element

    def describe_range(self) -> str:
        """Return the allowed range as text, e.g. ``(0, inf)`` or ``[-0.5, 0]``."""
        if self.kind == "str" and self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind == "bool":
            return "true or false"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        left = "(" if (self.lo is None or self.lo_open) else "["
        right = ")" if (self.hi is None or self.hi_open) else "]"
        rng = f"{left}{lo}, {hi}{right}"
        if self.kind == "vec":
            return f"a list of {self.size} finite numbers, each in {rng}"
        if self.kind == "int":
            return f"an integer in {rng}"
        return f"a finite number in {rng}"


def _pos(unit: str, doc: str) -> Spec:
    return Spec("float", 0.0, None, lo_open=True, unit=unit, doc=doc)


# One table for every parameter of the package. Later parts (controller, bridge...) add theirs here.
SPECS: dict[str, Spec] = {
    # --- the arm (Table 3) ---
    "arm.length": _pos("m", "L0, reference length"),
    "arm.area": _pos("m^2", "A, cross-section area"),
    "arm.second_moment": Spec("vec", 0.0, None, lo_open=True, unit="m^4", doc="J = diag(I11, I22, I33)"),
    "arm.youngs_modulus": _pos("Pa", "E"),
    "arm.poisson_ratio": Spec("float", -1.0, 0.5, lo_open=True, unit="", doc="nu; G = E/(2(1+nu))"),
    "arm.density": _pos("kg/m^3", "rho"),
    "arm.viscosity": Spec("float", 0.0, None, unit="Pa s", doc="eta, Kelvin-Voigt shear viscosity (eq. 12)"),
    "arm.chamber_radius": Spec("float", 0.0, None, unit="m", doc="chamber radius; 0 means a plain rod"),
    "arm.chamber_offset": Spec("float", 0.0, None, unit="m", doc="d, chamber centre distance (eq. 10)"),
    "arm.tip_mass": Spec("float", 0.0, None, unit="kg", doc="m_t"),
    "arm.tip_inertia": Spec("vec", 0.0, None, unit="kg m^2", doc="J_t, body frame"),
    "arm.gravity": Spec("vec", None, None, unit="m/s^2", doc="G, base frame"),
    # --- the solver ---
    "solver.n_nodes": Spec("int", 2, 10000, unit="", doc="N, spatial steps (N + 1 nodes)"),
    "solver.dt": Spec("float", 0.0, 1.0, lo_open=True, unit="s", doc="time step"),
    "solver.alpha": Spec("float", -0.5, 0.0, unit="", doc="BDF-alpha parameter (eq. 28)"),
    "solver.tolerance": Spec("float", 0.0, 1.0, lo_open=True, unit="N, N m", doc="shooting residual norm"),
    "solver.max_iterations": Spec("int", 1, 10000, unit="", doc="Newton iterations per solve"),
}


def defaults() -> dict[str, Any]:
    """Return the validated defaults of ``config/arm.yaml`` (the paper's arm and solver)."""
    return load_file(config_path("arm.yaml"))


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested parameter dicts into dotted ROS parameter names."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def load_parameters(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read a ROS 2 parameter YAML file into flat, unvalidated ``{name: value}``.

    Sections ``/**`` (all nodes) and, if given, ``node`` (or ``/node``) are merged in that order.
    """
    path = Path(path)
    try:
        with path.open(encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({_one_line(exc)})") from None
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{path}: expected a ROS parameter file ('/**: ros__parameters: ...')")
    out: dict[str, Any] = {}
    sections = ["/**"] + ([node, "/" + node] if node else [])
    found = False
    for section in sections:
        body = doc.get(section)
        if body is None:
            continue
        if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
            raise ConfigError(f"{path}: section '{section}' has no 'ros__parameters' mapping")
        out.update(flatten(body["ros__parameters"]))
        found = True
    if not found:
        raise ConfigError(f"{path}: no '/**' section with 'ros__parameters'")
    return out


def load_file(path: str | Path, node: str | None = None, known_only: bool = True) -> dict[str, Any]:
    """Load and validate a parameter file over the package defaults it does not set."""
    raw = load_parameters(path, node)
    return validate(raw, known_only=known_only, where=str(path))


def validate_value(key: str, value: Any, where: str = "") -> Any:
    """Check one value against its spec and return it normalised (float, int, list of floats...)."""
    prefix = f"{where}: " if where else ""
    spec = SPECS.get(key)
    if spec is None:
        raise ConfigError(f"{prefix}unknown parameter '{key}'")
    bad = f"{prefix}{key} = {value!r}: must be {spec.describe_range()}"
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(bad)
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise ConfigError(bad)
        return value
    if spec.kind == "vec":
        if not isinstance(value, (list, tuple)) or len(value) != spec.size:
            raise ConfigError(bad)
        return [_check_number(spec, v, bad) for v in value]
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(bad)
        _check_range(spec, float(value), bad)
        return int(value)
    return _check_number(spec, value, bad)


def _check_number(spec: Spec, value: Any, bad: str) -> float:
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            raise ConfigError(bad) from None
        raise ConfigError(f"{bad} (YAML reads {value!r} as text: write e.g. 350.0e+3 or 350000.0)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(bad)
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(bad)
    _check_range(spec, value, bad)
    return value


def _check_range(spec: Spec, value: float, bad: str) -> None:
    if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
        raise ConfigError(bad)
    if spec.hi is not None and (value > spec.hi or (spec.hi_open and value == spec.hi)):
        raise ConfigError(bad)


def validate(
    values: Mapping[str, Any],
    base: Mapping[str, Any] | None = None,
    known_only: bool = True,
    where: str = "",
) -> dict[str, Any]:
    """Validate ``values`` and merge them over ``base`` (default: the package's arm.yaml defaults).

    Unknown keys are an error when ``known_only``; otherwise they pass through unchecked.
    """
    merged: dict[str, Any] = dict(_builtin_defaults() if base is None else base)
    for key, value in values.items():
        if key in SPECS:
            merged[key] = validate_value(key, value, where)
        elif known_only:
            prefix = f"{where}: " if where else ""
            raise ConfigError(f"{prefix}unknown parameter '{key}'")
        else:
            merged[key] = value
    return merged


_DEFAULTS_CACHE: dict[str, Any] | None = None


def _builtin_defaults() -> dict[str, Any]:
    global _DEFAULTS_CACHE
    if _DEFAULTS_CACHE is None:
        raw = load_parameters(config_path("arm.yaml"))
        checked = {k: validate_value(k, v, "config/arm.yaml") for k, v in raw.items()}
        _DEFAULTS_CACHE = checked
    return dict(_DEFAULTS_CACHE)


def parse_set(item: str) -> tuple[str, Any]:
    """Parse ``KEY=VALUE`` (VALUE read as YAML: ``150``, ``[0, 0, 0]``) without validating it."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. arm.viscosity=150")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ConfigError(f"--set {item!r}: value is not valid YAML") from None
    return key, value


def apply_sets(params: Mapping[str, Any], items: Iterable[str]) -> dict[str, Any]:
    """Apply ``--set KEY=VALUE`` items to validated parameters."""
    return validate(dict(parse_set(i) for i in items), base=params, where="--set")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())

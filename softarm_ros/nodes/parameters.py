"""A node's parameters: declared from :data:`softarm_ros.config.SPECS`, validated on every change (the settings edge).

- :func:`descriptor_for` is the ROS descriptor of a SPECS entry (type, range, unit).
- :class:`Parameters` declares them, refuses a bad value at run time with the config error as the reason (the old
  value stays) and tells the node about accepted changes. The nodes build their typed settings from
  ``Parameters.values`` (:func:`softarm_ros.config.settings`); this is the one place that reads them by key.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from .. import config
from ..config import SPECS, Spec, validate_value
from ..errors import SoftarmError
from .rclpy_private import parameter_overrides

__all__ = ["Parameters", "descriptor_for"]

_TYPES = {
    "float": Parameter.Type.DOUBLE,
    "int": Parameter.Type.INTEGER,
    "bool": Parameter.Type.BOOL,
    "str": Parameter.Type.STRING,
    "vec": Parameter.Type.DOUBLE_ARRAY,
}


def descriptor_for(key: str, spec: Spec) -> ParameterDescriptor:
    """Return the ROS parameter descriptor of a SPECS entry (type, range, description with unit)."""
    unit = f" [{spec.unit}]" if spec.unit else ""
    text = f"{spec.doc}{unit}; must be {spec.describe_range()}"
    d = ParameterDescriptor(name=key, type=_TYPES[spec.kind].value, description=text)
    if spec.kind == "str" and spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    elif spec.kind in ("float", "vec") and (spec.lo is not None or spec.hi is not None):
        lo = -math.inf if spec.lo is None else float(spec.lo)
        hi = math.inf if spec.hi is None else float(spec.hi)
        if spec.kind == "float":
            # rclpy checks closed ranges; open ends are refused by the validation callback.
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
        else:
            d.additional_constraints = f"every element in [{lo:g}, {hi:g}]"
    elif spec.kind == "int" and spec.lo is not None and spec.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
    if spec.lo_open or spec.hi_open:
        d.additional_constraints = (d.additional_constraints + "; " if d.additional_constraints else "") + (
            "range " + spec.describe_range().split(" in ")[-1]
        )
    return d


def _to_ros(spec: Spec, value: Any) -> Any:
    if spec.kind == "float":
        return float(value)
    if spec.kind == "vec":
        return [float(v) for v in value]
    return value


def _from_ros(spec: Spec, value: Any) -> Any:
    if spec.kind == "vec":
        return [float(v) for v in value]
    return value


class Parameters:
    """A node's parameters, declared from SPECS and validated on every change.

    Overrides from ``--ros-args -p`` / ``--params-file`` win, and are validated too: a bad one stops the node
    with a :class:`~softarm_ros.errors.ConfigError`. At run time a bad value is refused with the reason.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that declares them.
    keys : iterable of str
        SPECS names (``controller.k1``).
    values : Mapping, optional
        The validated values to declare unless overridden (default: the package's,
        :func:`softarm_ros.config.package_defaults`).
    check : callable, optional
        Sees the would-be complete set of a change and may raise ConfigError (cross-parameter rules).
    on_change : callable, optional
        Gets the accepted ``{key: value}`` changes.
    read_only : iterable of str
        Keys declared read-only (a change would need a new engine or loop).

    Attributes
    ----------
    values : dict
        The current validated values, by key: what the node builds its typed settings from.
    """

    def __init__(
        self,
        node: Node,
        keys: Iterable[str],
        values: Mapping[str, Any] | None = None,
        check: Callable[[dict[str, Any]], None] | None = None,
        on_change: Callable[[dict[str, Any]], None] | None = None,
        read_only: Iterable[str] = (),
    ) -> None:
        self._node = node
        self._check = check
        self._on_change = on_change
        self.values: dict[str, Any] = {}
        frozen = set(read_only)
        if values is None:
            values = config.package_defaults()
        keys = list(keys)
        overrides = parameter_overrides(node)
        for key in keys:
            spec = SPECS[key]
            value = values[key]
            if key in overrides:  # an int given for a float parameter (-p k1:=500) is still a float
                value = self._coerce(spec, overrides[key].value)
            value = validate_value(key, value, where=f"node {node.get_name()}")
            desc = descriptor_for(key, spec)
            desc.read_only = key in frozen
            node.declare_parameter(key, _to_ros(spec, value), desc, ignore_override=True)
            self.values[key] = value
        if check is not None:
            check(dict(self.values))
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    @staticmethod
    def _coerce(spec: Spec, value: Any) -> Any:
        if spec.kind == "float" and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if spec.kind == "vec" and (isinstance(value, (list, tuple)) or hasattr(value, "tolist")):
            return [float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v for v in list(value)]
        return value

    def _pre_set(self, params: list[Parameter]) -> list[Parameter]:
        """Turn an integer given for a float parameter into a float before rclpy checks the type."""
        out = []
        for p in params:
            spec = SPECS.get(p.name) if p.name in self.values else None
            if spec is not None and spec.kind == "float" and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            elif spec is not None and spec.kind == "vec" and p.type_ == Parameter.Type.INTEGER_ARRAY:
                p = Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
            out.append(p)
        return out

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        ours = {p.name: p for p in params if p.name in self.values}
        if not ours:
            return SetParametersResult(successful=True)
        proposed = dict(self.values)
        try:
            for name, p in ours.items():
                proposed[name] = validate_value(name, _from_ros(SPECS[name], p.value))
            if self._check is not None:
                self._check(proposed)
        except SoftarmError as exc:
            self._node.get_logger().warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        changes = {
            p.name: validate_value(p.name, _from_ros(SPECS[p.name], p.value)) for p in params if p.name in self.values
        }
        changes = {k: v for k, v in changes.items() if v != self.values.get(k)}
        if not changes:
            return
        self.values.update(changes)
        self._node.get_logger().info("parameters changed: " + ", ".join(f"{k}={v}" for k, v in changes.items()))
        if self._on_change is not None:
            self._on_change(dict(changes))

"""Typed settings (``config.settings``): every settings class holds exactly its group's parameters, each filled from
the package defaults where a dict lacks it and converted to its type; the library reads attributes, not keys."""

from __future__ import annotations

import ast
import dataclasses
import enum
import importlib
import pkgutil
import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

import softarm_ros
from softarm_ros import config
from softarm_ros.config import SPECS
from softarm_ros.errors import ConfigError
from softarm_ros.hil import BridgeSettings, ModbusSettings, SafetyLimits
from softarm_ros.hil.transport import ModbusLink, RegisterMap, SerialLink
from softarm_ros.sim.simulator import Simulator, SimulatorSettings

PACKAGE = Path(softarm_ros.__file__).resolve().parent

# Classes that hold a few keys of a group whose whole is another class's, and why they need no more (none: each
# group has one class, and code that needs one of its values builds that class or is handed it).
PARTIAL: dict[str, str] = {}
# Keys of a group that has a whole class but no field for them: read only at the edge (key: why).
EDGE_ONLY: dict[str, str] = {}


def _settings_classes() -> dict[str, type]:
    """Every settings class of the package (a dataclass with a ``GROUP``), by qualified name."""
    found: dict[str, type] = {}
    for info in pkgutil.walk_packages([str(PACKAGE)], prefix="softarm_ros."):
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if (
                isinstance(obj, type)
                and dataclasses.is_dataclass(obj)
                and isinstance(getattr(obj, "GROUP", None), str)
                and obj.__module__ == module.__name__
            ):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


CLASSES = _settings_classes()


def _group(name: str) -> set[str]:
    return {k for k in SPECS if k.startswith(name + ".")}


def test_the_settings_of_this_package_are_found():
    for cls in (SimulatorSettings, BridgeSettings, ModbusSettings):
        assert f"{cls.__module__}.{cls.__qualname__}" in CLASSES
    assert set(PARTIAL) <= set(CLASSES), "a PARTIAL entry names no settings class"


def test_each_group_has_one_settings_class():
    by_group: dict[str, list[str]] = {}
    for name, cls in CLASSES.items():
        if name not in PARTIAL:
            by_group.setdefault(cls.GROUP, []).append(name)
    twice = {g: names for g, names in by_group.items() if len(names) > 1}
    assert not twice, twice


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_each_settings_class_holds_exactly_its_group(name):
    cls = CLASSES[name]
    keys = config.settings_keys(cls)
    assert len(keys) == len(set(keys)), f"{name}: a key held twice"
    assert set(keys) <= _group(cls.GROUP), f"{name}: fields that are no {cls.GROUP}.* parameter"
    if name in PARTIAL:
        assert set(keys) < _group(cls.GROUP), f"{name} holds its whole group: drop it from PARTIAL"
        return
    missing = _group(cls.GROUP) - set(keys) - set(EDGE_ONLY)
    assert not missing, f"{name}: {sorted(missing)} have no field (give them one, or list them in EDGE_ONLY)"
    assert not (set(keys) & set(EDGE_ONLY)), f"{name}: an EDGE_ONLY key has a field"


def test_each_settings_class_builds_from_the_package_defaults_alone():
    defaults = config.package_defaults()
    for name, cls in CLASSES.items():
        s = config.settings(cls, {})
        for key in config.settings_keys(cls):
            value = s
            for part in key[len(cls.GROUP) + 1 :].split("."):
                value = getattr(value, part)
            assert np.all(np.asarray(value) == np.asarray(defaults[key])), f"{name}: {key}"


class _Mode(enum.Enum):
    REALTIME = "realtime"
    FAST = "fast"
    LOCKSTEP = "lockstep"


@dataclass(frozen=True)
class _Some:
    GROUP: ClassVar[str] = "simulator"
    mode: _Mode
    rate_factor: float
    backbone_every: int
    initial_pressure: np.ndarray
    max_pressure: float
    wait_for_command: bool
    scenario: str


def test_settings_fill_a_missing_key_from_the_package_default_and_convert_each_kind():
    s = config.settings(
        _Some,
        {
            "simulator.mode": "fast",
            "simulator.rate_factor": 2,  # an int for a float parameter
            "simulator.backbone_every": 5.0,  # a whole float for an int parameter
            "simulator.initial_pressure": [1, 2, 3],
            "simulator.scenario": "a.yaml",
            "arm.length": 1.0,  # another group's key: ignored
        },
    )
    assert s.mode is _Mode.FAST
    assert type(s.rate_factor) is float and s.rate_factor == 2.0
    assert type(s.backbone_every) is int and s.backbone_every == 5
    assert isinstance(s.initial_pressure, np.ndarray) and s.initial_pressure.dtype == np.float64
    assert s.initial_pressure.tolist() == [1.0, 2.0, 3.0]
    defaults = config.package_defaults()
    assert s.max_pressure == defaults["simulator.max_pressure"] and type(s.max_pressure) is float
    assert s.wait_for_command is defaults["simulator.wait_for_command"]
    assert s.scenario == "a.yaml"


def test_a_sub_group_is_built_the_same_way_and_a_field_must_name_a_parameter():
    s = config.settings(BridgeSettings, {"bridge.modbus.port": 1502, "bridge.rate": 50})
    assert s.modbus.port == 1502 and s.modbus.host == config.package_defaults()["bridge.modbus.host"]
    assert type(s.rate) is float and s.rate == 50.0

    @dataclass(frozen=True)
    class Wrong:
        GROUP: ClassVar[str] = "simulator"
        no_such_key: float

    @dataclass(frozen=True)
    class WrongSub:
        GROUP: ClassVar[str] = "bridge"
        other: ModbusSettings  # ModbusSettings.GROUP is bridge.modbus

    for cls in (Wrong, WrongSub):
        with pytest.raises(TypeError):
            config.settings(cls, {})


def test_the_safety_limits_come_from_the_bridge_settings():
    lim = SafetyLimits.from_settings(config.settings(BridgeSettings, {"bridge.rate": 200.0, "bridge.p_max": 90e3}))
    assert lim == SafetyLimits.from_settings(config.settings(BridgeSettings, {"bridge.rate": 200, "bridge.p_max": 9e4}))
    assert lim.max_interval == 1.5 / 200.0 and lim.p_max == 90e3
    with pytest.raises(ConfigError, match="device_link_timeout"):
        SafetyLimits.from_settings(
            config.settings(BridgeSettings, {"bridge.rate": 100.0, "bridge.device_link_timeout": 0.01})
        )


def test_the_keyword_defaults_of_the_links_and_limits_are_the_bridge_s_package_defaults():
    d = config.package_defaults()
    lim = SafetyLimits()
    assert (lim.slew, lim.watchdog, lim.lost_after, lim.backoff_min, lim.backoff_max) == (
        d["bridge.slew"],
        d["bridge.watchdog_timeout"],
        d["bridge.lost_after"],
        d["bridge.backoff_min"],
        d["bridge.backoff_max"],
    )
    regs = RegisterMap()
    assert (regs.setpoint, regs.measured, regs.vent, regs.scale) == tuple(
        d[f"bridge.modbus.{k}"] for k in ("setpoint_register", "measured_register", "vent_register", "scale")
    )
    serial_link = SerialLink("/dev/null")
    assert (serial_link.baudrate, serial_link.timeout) == (d["bridge.baud"], d["bridge.reply_timeout"])
    modbus = ModbusLink(regs)
    assert (modbus.host, modbus.tcp_port, modbus.unit) == tuple(
        d[f"bridge.modbus.{k}"] for k in ("host", "port", "unit")
    )
    assert (modbus.baudrate, modbus.timeout) == (d["bridge.baud"], d["bridge.reply_timeout"])


class _Quiet:
    def take_inputs(self, disturbance: bool = True) -> None:
        pass

    def publish_state(self, res, republish: bool = False) -> None:
        pass

    def publish_clock(self) -> None:
        pass

    def publish_diagnostics(self, force: bool = False) -> None:
        pass


def test_the_simulator_core_follows_a_parameter_changed_at_run_time():
    core = Simulator(config.package_defaults(), _Quiet())
    assert core.settings.max_pressure == config.package_defaults()["simulator.max_pressure"] == 100e3
    core.take_command([50e3, 0.0, 0.0], 0.0)
    assert core.rejected["over_limit"] == 0
    core.reconfigure({"simulator.max_pressure": 10e3})
    assert core.settings.max_pressure == 10e3
    core.take_command([50e3, 0.0, 0.0], 0.0)
    assert core.rejected["over_limit"] == 1


# The config/settings edge: the files that name parameters by key, each for its reason. Everywhere else the
# library reads a settings object's attributes (``s.dt``), never ``params["solver.dt"]``. (config.py, the nodes'
# declaration in nodes/parameters.py and the command line's --set in cli/common.py are the edge too, but name no
# key literally: they go through SPECS.)
_EDGE = {
    "graph/params.py": "the node-parameter dicts of a graph, assembled from a scenario (and read back as assembled)",
    "graph/supervisor.py": "the same dicts, completed for the processes it starts",
}
_GROUPS = {key.split(".", 1)[0] for key in SPECS}
_KEY = re.compile(r"[a-z_0-9]+\.[a-z_0-9.]+")
# A ``.get("group.key", ...)`` outside the edge is a read where a missing key means something other than the
# package default; such a line (or the one above it) says so with this word.
_PRESENCE = "presence-aware"


def _is_key(node: ast.AST) -> bool:
    return (
        isinstance(node, ast.Constant)
        and isinstance(node.value, str)
        and _KEY.fullmatch(node.value) is not None
        and node.value.split(".", 1)[0] in _GROUPS
    )


def _key_reads(source: str) -> list[tuple[int, str]]:
    """(line, kind) of each literal parameter-key read: ``x["group.key"]`` (not a write) and ``x.get("group.key"``."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Subscript) and isinstance(node.ctx, ast.Load) and _is_key(node.slice):
            out.append((node.lineno, "subscript"))
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "get"
            and node.args
            and _is_key(node.args[0])
        ):
            out.append((node.lineno, "get"))
    return sorted(out)


def _library_reads() -> list[str]:
    reads = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel in _EDGE:
            continue
        lines = path.read_text(encoding="utf-8").splitlines()
        for n, kind in _key_reads("\n".join(lines)):
            said = " ".join(lines[max(0, n - 2) : n])
            if kind == "get" and _PRESENCE in said:
                continue
            reads.append(f"{rel}:{n}: {lines[n - 1].strip()}")
    return reads


def test_the_library_reads_attributes_not_parameter_keys():
    stale = [rel for rel in _EDGE if not _key_reads((PACKAGE / rel).read_text(encoding="utf-8"))]
    assert not stale, f"no key read left: drop {stale} from _EDGE"
    reads = _library_reads()
    assert not reads, reads


def test_the_key_read_check_finds_a_read_and_passes_a_write():
    planted = (
        'a = p["arm.length"]\n'
        "b = f\"{p['controller.p_max']:g}\"\n"
        'c = p.get("solver.dt", 0.01)\n'
        'p["arm.length"] = 1.0\n'
        'keys = ["solver.dt"]\n'
        'd = files["status.json"]\n'
    )
    assert _key_reads(planted) == [(1, "subscript"), (2, "subscript"), (3, "get")]

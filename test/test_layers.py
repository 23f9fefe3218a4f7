"""The layers of docs/architecture.md hold: the arm's ground floor imports nothing of the package, the model and the
controller not each other, the wire format and the recordings neither the nodes nor the model, only the command line
imports ``softarm_ros.cli``, no import inside a function crosses packages unless its target needs an optional
dependency (and says which), and the graph's library (node parameters, process supervision, results) and the run
loader import no ROS. Each rule names the file, the line and the import that breaks it."""

from __future__ import annotations

import ast
import dataclasses
import re
import subprocess
import sys
from functools import cache, lru_cache
from pathlib import Path

import pytest

import softarm_ros
from softarm_ros.graph import GraphOptions, run_graph

PACKAGE = Path(softarm_ros.__file__).resolve().parent
LAUNCH = Path(__file__).resolve().parent.parent / "launch"

# What an import inside a function may defer: ROS (rclpy, its interface packages), plotting, the cluster.
OPTIONAL = re.compile(r"^(?:rclpy|rcl_interfaces|matplotlib|dask|distributed|\w+_msgs|\w+_srvs)$")


@dataclasses.dataclass(frozen=True)
class Import:
    """One imported module: where (file, line), what (absolute name), whether inside a function, its comment, and
    whether only type checkers see it (``if TYPE_CHECKING:``)."""

    where: str
    line: int
    module: str
    in_function: bool
    comment: str
    typing_only: bool = False

    def __str__(self) -> str:
        return f"{self.where}:{self.line}: {self.module}"


def _module_name(path: Path) -> tuple[str, bool]:
    """A package file's module name and whether it is a package (``__init__.py``)."""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


@lru_cache(maxsize=1)
def _package_modules() -> dict[str, Path]:
    """Every module of the package, by absolute name."""
    return {_module_name(p)[0]: p for p in sorted(PACKAGE.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def scan(source: str, module: str, is_package: bool = False, where: str = "<source>") -> list[Import]:
    """The imports of a source (``if TYPE_CHECKING:`` blocks marked), relative ones resolved against ``module``.

    ``from X import n`` counts as importing ``X.n`` when that is a module of the package, else ``X``.
    """
    known = _package_modules()
    lines = source.splitlines()
    package = module.split(".") if is_package else module.split(".")[:-1]
    out: list[Import] = []

    def comment(node: ast.stmt) -> str:
        text = [lines[node.lineno - 2].strip()] if node.lineno >= 2 else []
        text = [t for t in text if t.startswith("#")]
        text += [ln.split("#", 1)[1] for ln in lines[node.lineno - 1 : node.end_lineno] if "#" in ln]
        return " ".join(text)

    def visit(stmts: list[ast.stmt], in_function: bool, typing_only: bool = False) -> None:
        for node in stmts:
            if isinstance(node, ast.Import):
                out.extend(
                    Import(where, node.lineno, a.name, in_function, comment(node), typing_only) for a in node.names
                )
            elif isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                mod = ".".join([*base, *([node.module] if node.module else [])])
                targets = {f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names}
                out.extend(
                    Import(where, node.lineno, t, in_function, comment(node), typing_only) for t in sorted(targets)
                )
            elif isinstance(node, ast.If) and _is_type_checking(node.test):
                visit(node.body, in_function, True)
                visit(node.orelse, in_function, typing_only)
            else:
                inner = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                for field in ("body", "orelse", "finalbody", "handlers", "cases"):
                    children = getattr(node, field, None) or []
                    if field in ("handlers", "cases"):
                        for child in children:
                            visit(child.body, inner, typing_only)
                    else:
                        visit(children, inner, typing_only)

    visit(ast.parse(source).body, False)
    return out


def imports_of(path: Path) -> list[Import]:
    """The imports of a file of the package (or of launch/)."""
    if path.is_relative_to(PACKAGE):
        module, is_package = _module_name(path)
        where = str(path.relative_to(PACKAGE.parent))
    else:
        module, is_package, where = f"launch.{path.stem}", False, f"launch/{path.name}"
    return scan(path.read_text(encoding="utf-8"), module, is_package, where)


def floor(module: str) -> str:
    """The first-level package (or top-level module) of the package a module belongs to; '' outside it."""
    parts = module.split(".")
    if parts[0] != "softarm_ros":
        return ""
    return parts[1] if len(parts) > 1 else "softarm_ros"


def _files(*folders: str) -> list[Path]:
    return [p for f in folders for p in sorted((PACKAGE / f).rglob("*.py"))]


def _crossing(files: list[Path], forbidden: set[str]) -> list[str]:
    """Every import of these files that reaches one of the forbidden floors, as file:line: module."""
    return [str(i) for p in files for i in imports_of(p) if floor(i.module) in forbidden]


@cache
def optional_dependencies(module: str) -> frozenset[str]:
    """The optional third-party packages importing ``module`` loads: its and its packages' module-level imports,
    followed through the package's own modules."""
    known = _package_modules()
    found: set[str] = set()
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for k in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b and a.b.c
            m = ".".join(parts[:k])
            if m in seen or m not in known:
                continue
            seen.add(m)
            for i in imports_of(known[m]):
                if i.in_function or i.typing_only:
                    continue
                if floor(i.module):
                    todo.append(i.module)
                elif OPTIONAL.match(i.module.split(".")[0]):
                    found.add(i.module.split(".")[0])
    return frozenset(found)


def lazy_crossings(imports: list[Import], own: str) -> list[str]:
    """The imports inside functions that cross from floor ``own`` to another floor of the package without an
    optional dependency behind them that their comment names (``# optional: rclpy``)."""
    bad = []
    for i in imports:
        target = floor(i.module)
        if not i.in_function or i.typing_only or not target or target == own:
            continue
        needs = optional_dependencies(i.module)
        said = re.search(r"optional:\s*([\w ,/]+)", i.comment)
        named = set(re.findall(r"\w+", said.group(1))) if said else set()
        if not needs:
            bad.append(f"{i} (inside a function, and it needs no optional dependency: import it at module level)")
        elif not named & needs:
            say = "rclpy" if "rclpy" in needs else min(needs)
            bad.append(f"{i} (inside a function: say which optional dependency, e.g. '# optional: {say}')")
    return bad


def test_the_arm_imports_no_other_module_and_model_and_control_not_each_other():
    """``arm/`` is the ground floor; ``model/`` and ``control/`` stand on it side by side."""
    others = {floor(m) for m in _package_modules()} - {"arm"}
    assert {"model", "control", "nodes", "errors"} <= others
    bad = _crossing(_files("arm"), others)
    bad += _crossing(_files("model"), {"control"}) + _crossing(_files("control"), {"model"})
    assert not bad, "\n".join(bad)
    assert _crossing(_files("model"), {"arm"}) and _crossing(_files("control"), {"arm"})
    # the rule can fail: an arm module importing the model, a model module importing the controller lazily
    probe = scan("import typing\nif typing.TYPE_CHECKING:\n    from ..model import X\n", "softarm_ros.arm.p")
    assert [floor(i.module) for i in probe] == ["", "model"]  # what only type checkers see counts too
    probe = scan("def f():\n    from ..control import smc\n", "softarm_ros.model.probe")
    assert [(floor(i.module), i.line, i.in_function) for i in probe] == [("control", 2, True)]


def test_no_import_inside_a_function_crosses_packages_unless_optional():
    """A lazy import hides a layer; only a target that loads ROS, matplotlib or Dask may be deferred, and says so."""
    files = sorted(PACKAGE.rglob("*.py"))
    bad = [b for p in files for b in lazy_crossings(imports_of(p), floor(_module_name(p)[0]))]
    assert not bad, "\n".join(bad)
    assert "rclpy" in optional_dependencies("softarm_ros.nodes.recorder")
    assert not optional_dependencies("softarm_ros.errors") and not optional_dependencies("softarm_ros.figures")
    # the rule can fail: an undeclared lazy import of ROS, a lazy import of a plain module (even if declared)
    src = (
        "import os\n"
        "def f():\n"
        "    import numpy  # third-party: not this rule's business\n"
        "    from . import plant  # the same package\n"
        "    from ..nodes.recorder import NODE_NAME\n"
        "    # optional: rclpy\n"
        "    from ..nodes import recorder\n"
        "    from ..errors import SoftarmError  # optional: rclpy\n"
        "    from .. import contract\n"
    )
    bad = lazy_crossings(scan(src, "softarm_ros.sim.probe", where="probe.py"), "sim")
    assert [b.split(" (")[0] for b in bad] == [
        "probe.py:5: softarm_ros.nodes.recorder",
        "probe.py:8: softarm_ros.errors",
        "probe.py:9: softarm_ros.contract",
    ], bad


def test_nothing_outside_the_command_line_imports_it():
    files = [p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).parts[0] != "cli"]
    files += sorted(LAUNCH.glob("*.py"))
    assert len(files) > 50 and any(p.name == "shape.py" for p in files)
    assert "softarm_ros.sim.runfile" in {i.module for i in imports_of(PACKAGE / "viz" / "shape.py")}
    bad = _crossing(files, {"cli"})
    assert not bad, "\n".join(bad)
    probe = scan("def f():\n    from softarm_ros.cli.common import parameters_from\n", "softarm_ros.sim.probe")
    assert [floor(i.module) for i in probe] == ["cli"]  # the rule can fail


def test_the_graph_library_and_the_run_loader_import_no_ros(tmp_path):
    code = (
        "import sys\n"
        "import softarm_ros.graph, softarm_ros.sim.runfile\n"
        "from softarm_ros.graph import node_parameters\n"
        "from softarm_ros.paths import config_path\n"
        "node_parameters(config_path('scenarios/setpoint.yaml'), mode='lockstep')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'launch', 'launch_ros')))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]", res.stdout


def test_the_regulator_bridge_core_loads_no_engine(tmp_path):
    """The bridge checks commands by the simulator's rule (``sim.commands``) without loading the rod engine."""
    code = (
        "import sys, softarm_ros.hil.safety\n"
        "print(sorted(m for m in sys.modules if m.startswith('softarm_ros.model')))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]", res.stdout


def test_run_graph_takes_its_options_as_one_dataclass_or_its_fields():
    fields = {f.name for f in dataclasses.fields(GraphOptions)}
    assert {"record", "duration", "mode", "sets", "echo", "env", "extra_args", "loop_priority"} <= fields
    with pytest.raises(TypeError):  # an unknown option fails before anything starts
        run_graph("no_such.yaml", no_such_option=1)
    with pytest.raises(TypeError):
        run_graph("no_such.yaml", {"mode": "lockstep"})


def test_the_wire_format_and_the_recordings_import_neither_the_nodes_nor_the_model():
    """``messages/`` (the live wire format) and ``bag/`` (MCAP files) sit below the nodes and beside the model; the
    real-time module is the standard library's only."""
    files = _files("messages", "bag")
    assert any(p.name == "packers.py" for p in files) and any(p.name == "reader.py" for p in files)
    bad = _crossing(files, {"nodes", "model"})
    assert not bad, "\n".join(bad)
    ours = {i.module for i in imports_of(PACKAGE / "realtime.py") if floor(i.module)}
    assert ours <= {"softarm_ros.errors"}, ours
    probe = scan("from ..nodes.common import qos_profile\n", "softarm_ros.bag.probe")
    assert [floor(i.module) for i in probe] == ["nodes"]  # the rule can fail

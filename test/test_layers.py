"""The layers of docs/architecture.md hold: only the command line imports ``softarm_ros.cli``, and the graph's library
(node parameters, process supervision, results) and the run loader import no ROS."""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

import softarm_ros
from softarm_ros.graph import GraphOptions, run_graph

PACKAGE = Path(softarm_ros.__file__).resolve().parent
LAUNCH = Path(__file__).resolve().parent.parent / "launch"


def _imported(path: Path) -> set[str]:
    """The absolute module names a file imports (relative imports resolved against its package)."""
    package = list(path.relative_to(PACKAGE.parent).parent.parts) if path.is_relative_to(PACKAGE) else []
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, *([node.module] if node.module else [])])
            out |= {mod, *(f"{mod}.{a.name}" for a in node.names)}
    return out


def test_nothing_outside_the_command_line_imports_it():
    files = [p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).parts[0] != "cli"]
    files += sorted(LAUNCH.glob("*.py"))
    assert len(files) > 50 and any(p.name == "shape.py" for p in files)
    assert "softarm_ros.sim.runfile.load_run" in _imported(PACKAGE / "viz" / "shape.py")
    bad = [
        f"{p}: {m}"
        for p in files
        for m in sorted(_imported(p))
        if m == "softarm_ros.cli" or m.startswith("softarm_ros.cli.")
    ]
    assert not bad, bad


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
    files = sorted((PACKAGE / "messages").glob("*.py")) + sorted((PACKAGE / "bag").glob("*.py"))
    assert any(p.name == "packers.py" for p in files) and any(p.name == "reader.py" for p in files)
    bad = [
        f"{p}: {m}"
        for p in files
        for m in sorted(_imported(p))
        if m.split(".")[:2] in (["softarm_ros", "nodes"], ["softarm_ros", "model"])
    ]
    assert not bad, bad
    ours = {m for m in _imported(PACKAGE / "realtime.py") if m.startswith("softarm_ros")}
    assert ours <= {"softarm_ros.errors", "softarm_ros.errors.ConfigError"}, ours

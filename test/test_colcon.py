"""colcon, as a ROS user builds it (issue 16, acceptance 5): a clean clone in a scratch workspace, then the graph
run from ``install/`` after sourcing ``install/setup.bash``, importing the package from the workspace, not the venv.

colcon comes from PyPI (``colcon-common-extensions``, which ``make long`` installs), as in a ROS install. It used
to fail in ``colcon-python-setup-py``, which reads the ``setup()`` arguments back with ``ast.literal_eval`` and met
``python_requires`` as a ``SpecifierSet`` (setuptools' parse of setup.cfg).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

# A build with the C kernel compiled and a graph run: 17 s of CPU; 30 s wall at load average 6 (colcon build 8 s,
# the graph 17 s), 3.4 min at load average 20. In make long, to keep make test's budget.
pytestmark = pytest.mark.long

BIN = Path(sys.executable).parent
PY = f"python{sys.version_info.major}.{sys.version_info.minor}"


def _git(repo: Path, *args: str) -> list[str]:
    out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout
    return [line for line in out.splitlines() if line]


def _clone(repo: Path, dst: Path) -> None:
    """``git clone`` of this checkout, with its uncommitted changes (what is checked out, nothing built)."""
    subprocess.run(["git", "clone", "-q", str(repo), str(dst)], check=True, timeout=120)
    for rel in _git(repo, "ls-files", "-m") + _git(repo, "ls-files", "-o", "--exclude-standard"):
        src = repo / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    for rel in _git(repo, "ls-files", "-d"):
        (dst / rel).unlink(missing_ok=True)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, ros_domain_module):
    """A colcon workspace with softarm_ros built in it: (workspace, env with the venv's tools on PATH)."""
    repo = Path(__file__).resolve().parent.parent
    ws = tmp_path_factory.mktemp("colcon_ws")
    _clone(repo, ws / "src" / "softarm_ros")
    env = dict(ros_domain_module)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"  # colcon and python3 of the venv, as a ROS install's
    env.pop("PYTHONPATH", None)
    t0 = time.monotonic()
    done = subprocess.run(
        [str(BIN / "colcon"), "build", "--packages-select", "softarm_ros"],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    print(f"colcon build: {time.monotonic() - t0:.1f} s")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return ws, env


@pytest.fixture(scope="module")
def ros_domain_module():
    from softarm_ros.rosenv import local_ros_env

    return local_ros_env(dict(os.environ), new_domain=True)


def _sourced(ws: Path, env: dict[str, str], command: str, cwd: Path, timeout: float = 300) -> Any:
    return subprocess.run(
        ["bash", "-c", f"source {ws}/install/setup.bash && {command}"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_colcon_builds_the_package_with_its_kernel(workspace):
    ws, _ = workspace
    prefix = ws / "install" / "softarm_ros"
    assert list((prefix / "lib" / PY / "site-packages" / "softarm_ros" / "model").glob("_kernel*.so"))
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "softarm_ros").is_file()
    assert (prefix / "share" / "softarm_ros" / "msg_defs" / "topics.yaml").is_file()
    for exe in ("simulator", "controller", "trajectory", "recorder", "replay", "regulator_bridge"):
        assert os.access(prefix / "lib" / "softarm_ros" / exe, os.X_OK), exe


def test_sourced_workspace_imports_its_own_package(workspace, tmp_path):
    ws, env = workspace
    done = _sourced(
        ws,
        env,
        "python3 -c 'import softarm_ros, softarm_ros.model.kernel as k; "
        "from ament_index_python.packages import get_package_prefix as p; "
        "print(softarm_ros.__file__); print(k.__file__); print(p(\"softarm_ros\"))'",
        tmp_path,
    )
    assert done.returncode == 0, done.stderr
    package, kernel, prefix = done.stdout.split()
    install = ws / "install" / "softarm_ros"
    assert Path(package).is_relative_to(install) and Path(kernel).is_relative_to(install), done.stdout
    assert Path(prefix) == install  # ros2 run would take the workspace's lib/softarm_ros/<exe>


def test_installed_launcher_runs_the_workspace_node_and_stops_cleanly(workspace, tmp_path):
    """The workspace's ``lib/softarm_ros/simulator`` (what ``ros2 run`` starts), from an empty directory: its
    process maps the workspace's compiled kernel, and SIGINT stops it with status 0 and a clean log."""
    ws, env = workspace
    exe = ws / "install" / "softarm_ros" / "lib" / "softarm_ros" / "simulator"
    proc = subprocess.Popen(
        ["bash", "-c", f"source {ws}/install/setup.bash && exec {exe}"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        maps = ""
        while time.monotonic() < deadline and proc.poll() is None:
            maps = Path(f"/proc/{proc.pid}/maps").read_text()
            if "_kernel" in maps:
                break
            time.sleep(0.2)
        kernels = {line.split()[-1] for line in maps.splitlines() if "_kernel" in line}
        assert kernels and all(Path(k).is_relative_to(ws / "install") for k in kernels), kernels
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "stopped at t =" in out and "Failed to publish" not in out and "Traceback" not in out, out


def test_the_installed_graph_runs_from_the_workspace(workspace, tmp_path, repo):
    ws, env = workspace
    softarm = ws / "install" / "softarm_ros" / "lib" / "softarm_ros" / "softarm"  # console script (setup.cfg)
    bag = tmp_path / "ws.mcap"
    scenario = repo / "config" / "scenarios" / "setpoint.yaml"
    done = _sourced(ws, env, f"{softarm} bringup {scenario} --mode lockstep --duration 0.05 --record {bag}", tmp_path)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    from softarm_ros import contract
    from softarm_ros.bag import BagReader

    with BagReader(bag) as reader:
        counts = {t.name: t.count for t in reader.topics.values()}
    assert counts[contract.topic("tip_pose").name] >= 50 and counts[contract.topic("markers").name] >= 5

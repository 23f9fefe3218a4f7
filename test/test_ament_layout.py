"""After ``pip install``, the package is where ``ros2 run`` / ``ros2 launch`` look (issue 4, acceptance 6).

``ros2 run PKG EXE`` finds PKG's prefix through the ament index and runs ``<prefix>/lib/PKG/EXE``;
this test does the same lookups with ``ament_index_python`` (the library ros2cli uses).
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory, get_resource

# The executables issue 4 and 5 name for `ros2 run softarm_ros <name>`.
EXECUTABLES = ("simulator", "controller", "trajectory", "recorder", "replay", "regulator_bridge", "twin")


def test_ament_index_holds_softarm_ros():
    content, prefix = get_resource("packages", "softarm_ros")
    assert Path(prefix).resolve() == Path(sys.prefix).resolve()
    assert get_package_prefix("softarm_ros") == prefix
    share = Path(get_package_share_directory("softarm_ros"))
    xml = (share / "package.xml").read_text()
    assert "<name>softarm_ros</name>" in xml and "<build_type>ament_python</build_type>" in xml
    assert (share / "msg_defs" / "topics.yaml").is_file()
    assert (share / "config" / "arm.yaml").is_file()
    assert (share / "launch" / "softarm.launch.py").is_file()


def test_every_executable_is_where_ros2_run_looks():
    lib = Path(get_package_prefix("softarm_ros")) / "lib" / "softarm_ros"
    for name in EXECUTABLES:
        exe = lib / name
        assert exe.is_file(), f"{exe} missing"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
        text = exe.read_text()
        assert text.startswith("#!"), f"{exe} has no interpreter line"
        module = re.search(r"from\s+(\S+)\s+import main", text).group(1)
        assert module == f"softarm_ros.nodes.{name}"
        assert importlib.util.find_spec(module) is not None, f"{module} is not importable"


def test_launcher_runs_the_installed_python(ros_domain):
    """In a pip prefix the launcher execs ``<prefix>/bin/python3`` (the venv's), not a python3 on PATH.

    Run with a PATH that has no venv on it: the node starts (it gets far enough to validate its parameters
    and refuse a bad one by name), which it could not if the launcher had picked the system python3.
    """
    lib = Path(get_package_prefix("softarm_ros")) / "lib" / "softarm_ros"
    env = {**ros_domain, "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [str(lib / "simulator"), "--ros-args", "-p", "simulator.mode:=bogus"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "simulator.mode" in out.stderr and "No module named" not in out.stderr


@pytest.mark.parametrize("where", ["repository root", "empty directory"])
def test_launcher_imports_the_installed_package_whatever_the_directory(where, ros_domain, repo, tmp_path):
    """Issue 16: ``python -m`` put the working directory first on sys.path, so a launcher started from the
    repository root imported the source tree (which has no compiled kernel) and died with an ImportError.

    Started from the root of this checkout (whose ``softarm_ros/`` is the source tree) and from an empty
    directory, the node gets as far as validating its parameters and refuses a bad one by name.
    """
    lib = Path(get_package_prefix("softarm_ros")) / "lib" / "softarm_ros"
    cwd = repo if where == "repository root" else tmp_path
    if where == "repository root":
        assert (cwd / "softarm_ros" / "model" / "_kernel.c").is_file()  # the source tree is right there
    out = subprocess.run(
        [str(lib / "simulator"), "--ros-args", "-p", "simulator.mode:=bogus"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=60,
        env=ros_domain,
    )
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "simulator.mode" in out.stderr and "Error" not in out.stderr.replace("[ERROR]", ""), out.stderr

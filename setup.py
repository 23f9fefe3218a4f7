"""Build script: an ament_python package that also installs with pip.

Besides the Python package it installs what the ROS tools look for:
- ``share/ament_index/resource_index/packages/softarm_ros`` (the ament index marker),
- ``share/softarm_ros/`` (package.xml, config, msg_defs, launch),
- ``lib/softarm_ros/<exe>`` for ``ros2 run softarm_ros <exe>`` (pip ignores setup.cfg's
  ``install_scripts``, so small launchers are installed there as data files),
and compiles the C kernels: the rod model's (``softarm_ros/model/_kernel.c``), the controller's
(``softarm_ros/control/_smc.c``) and the arm's rotations (``softarm_ros/arm/_rotations.c``).
"""

from __future__ import annotations

import glob
import os
import stat

from setuptools import Extension, find_packages, setup

PACKAGE = "softarm_ros"

# ros2 run executables: name -> module with a main()
ROS_EXECUTABLES = {
    "simulator": "softarm_ros.nodes.simulator",
    "controller": "softarm_ros.nodes.controller",
    "trajectory": "softarm_ros.nodes.trajectory",
    "recorder": "softarm_ros.nodes.recorder",
    "replay": "softarm_ros.nodes.replay",
    "regulator_bridge": "softarm_ros.nodes.regulator_bridge",
    "twin": "softarm_ros.nodes.twin",
}

LAUNCHER = """#!/bin/sh
# ros2 run launcher for {module} (installed by setup.py).
# In a pip/venv prefix, <prefix>/lib/{pkg}/{name} runs <prefix>/bin/python3;
# in a colcon workspace it runs the python3 that the sourced setup put on PATH.
# It imports the installed package whatever the working directory: `python -m` and `-c` put the current
# directory first on sys.path (from a source checkout, the tree without its compiled kernel), so that
# entry is dropped before the import (`python -P` would do it from Python 3.11 on).
py="$(dirname "$0")/../../bin/python3"
[ -x "$py" ] || py=python3
exec "$py" -c 'import sys; sys.path[:] = [p for p in sys.path if p not in ("", ".")]; sys.argv[0] = "{name}"
from {module} import main; sys.exit(main())' "$@"
"""


def _launchers() -> list[str]:
    out_dir = os.path.join("build", "ros2run")
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, module in ROS_EXECUTABLES.items():
        path = os.path.join(out_dir, name)
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(LAUNCHER.format(module=module, pkg=PACKAGE, name=name))
        os.chmod(path, os.stat(path).st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
        paths.append(path)
    return paths


def _tree(src: str, dest: str) -> list[tuple[str, list[str]]]:
    entries: dict[str, list[str]] = {}
    for path in sorted(glob.glob(os.path.join(src, "**", "*"), recursive=True)):
        if os.path.isfile(path) and "__pycache__" not in path:
            rel = os.path.relpath(os.path.dirname(path), src)
            entries.setdefault(os.path.normpath(os.path.join(dest, rel)), []).append(path)
    return sorted(entries.items())


data_files = [
    ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
    ("share/" + PACKAGE, ["package.xml"]),
    ("lib/" + PACKAGE, _launchers()),
]
for folder in ("config", "msg_defs", "launch"):
    data_files += _tree(folder, f"share/{PACKAGE}/{folder}")

# The arm's rotations and tip measurement, included by all three kernels (the include runs downward, to arm/)
ROTATIONS_H = "softarm_ros/arm/rotations.h"
kernel = Extension(
    "softarm_ros.model._kernel",
    sources=["softarm_ros/model/_kernel.c"],
    # _kernel_ode.h: included twice by _kernel.c (the ODE for one and two lanes)
    depends=["softarm_ros/model/_kernel_ode.h", ROTATIONS_H],
    extra_compile_args=["-O3", "-std=c99", "-fno-math-errno"],
    libraries=["m"],
)
# The controller's kernel: -ffp-contract=off keeps every product and sum rounded as written (its fma()
# calls are explicit), so its output equals numpy's to the last bit (docs/closed-loop-speed.md).
controller_kernel = Extension(
    "softarm_ros.control._smc",
    sources=["softarm_ros/control/_smc.c"],
    depends=[ROTATIONS_H],
    extra_compile_args=["-O2", "-std=c99", "-fno-math-errno", "-ffp-contract=off"],
    libraries=["m"],
)
# arm/rotations.py's compiled backing, with the controller kernel's flags (the same bits)
rotations_kernel = Extension(
    "softarm_ros.arm._rotations",
    sources=["softarm_ros/arm/_rotations.c"],
    depends=[ROTATIONS_H],
    extra_compile_args=["-O2", "-std=c99", "-fno-math-errno", "-ffp-contract=off"],
    libraries=["m"],
)

setup(
    python_requires=">=3.10",  # here, not in setup.cfg: colcon-python-setup-py reads it back as a literal
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=data_files,
    ext_modules=[kernel, controller_kernel, rotations_kernel],
    entry_points={
        "console_scripts": ["softarm = softarm_ros.cli:main"]
        + [f"softarm-{name.replace('_', '-')} = {mod}:main" for name, mod in ROS_EXECUTABLES.items()],
    },
)

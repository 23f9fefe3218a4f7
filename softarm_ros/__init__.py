"""softarm_ros: a dynamic Cosserat-rod model and position control of a pneumatic soft arm, for ROS 2.

The library core (``model``, ``control``, ``trajectory``, ``bag``, ``sim``, ``hil``) imports no ROS;
``nodes`` holds the thin ROS 2 wrappers.

The compiled kernels (``model/_kernel``, ``control/_smc``, ``arm/_rotations``) are built when the package is
installed, never in the source tree. Imported from a checkout (its folder first on ``sys.path``: Python started in
the repository), the package's submodules are therefore taken from the installed copy on the same path (the one
``make install`` put in ``.venv``), so that ``import softarm_ros`` works in the repository as anywhere else. A source
file changed since that install is warned about (the installed code runs: ``make install`` again); with no installed
copy the import of a kernel says how to install it.
"""

from __future__ import annotations

import importlib.machinery
import sys
import warnings
from pathlib import Path

__version__ = "0.1.0"

_KERNEL = ("model", "_kernel")  # one of the compiled modules: where it is, the package is an installed (built) one


def _built(package_dir: Path) -> bool:
    """Whether a softarm_ros folder holds the compiled kernels (an installed or built copy, not a source tree)."""
    folder, stem = package_dir.joinpath(_KERNEL[0]), _KERNEL[1]
    return any((folder / f"{stem}{suffix}").is_file() for suffix in importlib.machinery.EXTENSION_SUFFIXES)


def _installed_copy(here: Path) -> Path | None:
    """The first built softarm_ros on ``sys.path`` other than ``here`` (None: there is none)."""
    for entry in sys.path:
        candidate = Path(entry or ".").resolve() / "softarm_ros"
        if candidate != here and _built(candidate):
            return candidate
    return None


def _use_the_installed_copy() -> None:
    here = Path(__file__).resolve().parent
    if _built(here):
        return
    installed = _installed_copy(here)
    if installed is None:
        return
    __path__[:] = [str(installed)]  # every submodule from there: Python and kernels installed together
    edited = [p for p in here.rglob("*") if p.suffix in (".py", ".c", ".h")]
    newest = max(edited, key=lambda p: p.stat().st_mtime, default=None)
    if newest is not None and newest.stat().st_mtime > (installed / "__init__.py").stat().st_mtime:
        warnings.warn(
            f"softarm_ros: {newest} changed after the install this checkout imports ({installed}): the installed "
            "code runs; run 'make install' to use the change",
            stacklevel=3,
        )


_use_the_installed_copy()

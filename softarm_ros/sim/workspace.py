"""The set-point clamp of a run or a node from its parameters (docs/graph.md, "Workspace"): the box of
``workspace.z_min``, ``z_max``, ``radius``, and with ``workspace.source: computed`` the reachable set of the pressure
cube on the nominal arm (control/reachable.py, cached per arm; docs/model.md, "The workspace")."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from ..config import settings
from ..control import ControllerSettings
from ..control.reachable import ComputedWorkspace, load_or_compute
from ..control.workspace import ClampedWorkspace, Workspace
from ..model import CosseratArm
from ..model.params import SolverSettings

__all__ = ["computed_workspace", "workspace_for", "workspace_key"]


def _bounds(params: Mapping[str, Any]) -> tuple[float, float]:
    limits = settings(ControllerSettings, params)
    return limits.p_min, limits.p_max


def workspace_key(params: Mapping[str, Any]) -> dict[str, Any]:
    """What the computed workspace depends on (every ``arm.*``, the solver's N and tolerance, the pressure bounds,
    the grid), defaults filled in: the parameters its cache file is keyed by."""
    solver = settings(SolverSettings, params)
    lo, hi = _bounds(params)
    keyed = {k: v for k, v in params.items() if k.startswith("arm.")}
    keyed.update({"solver.n_nodes": solver.n_nodes, "solver.tolerance": solver.tolerance})
    keyed.update({"controller.p_min": lo, "controller.p_max": hi})
    keyed["workspace.resolution"] = settings(Workspace, params).resolution
    return keyed


def computed_workspace(
    params: Mapping[str, Any], progress: Callable[[int, int], None] | None = None
) -> tuple[ComputedWorkspace, bool]:
    """The reachable set of the nominal arm of ``params`` in [controller.p_min, p_max]^3 (the model attached), and
    whether it came from the cache."""
    bounds = _bounds(params)
    keyed = workspace_key(params)
    resolution = settings(Workspace, params).resolution
    ws, cached = load_or_compute(keyed, lambda: CosseratArm.from_config(params), bounds, resolution, progress)
    return ws.with_model(CosseratArm.from_config(params), bounds), cached


def workspace_for(params: Mapping[str, Any]) -> Workspace | ClampedWorkspace:
    """The box (``workspace.source: box``, the default: today's clamp, to the bit), or the box and the reachable
    set (``computed``)."""
    box = Workspace.from_config(params)
    if box.source != "computed":
        return box
    return ClampedWorkspace(box, computed_workspace(params)[0])

"""``softarm workspace``: the reachable tip set of the pressure cube (docs/model.md, "The workspace")."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..control.reachable import ComputedWorkspace, cache_path
from ..errors import OutputWriteError
from ..figures import pyplot, save_figure
from ..sim.workspace import computed_workspace, workspace_key
from .common import add_config_arguments, parameters_from

#: heights the summary prints the lateral reach at
SUMMARY_HEIGHTS = 9


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's arguments."""
    parser.add_argument("--out", metavar="F.csv", help="write the boundary: p1,p2,p3 (Pa), x,y,z (m) per vertex")
    parser.add_argument("--reach", metavar="F.csv", help="write the lateral reach table: z, theta, R (m, rad, m)")
    parser.add_argument("--png", metavar="F.png", help="draw the workspace: side and top views, reach per height")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_config_arguments(parser, example="workspace.resolution=21")


def _progress(done: int, total: int) -> None:
    if sys.stderr.isatty():
        print(f"\rsoftarm workspace: {done}/{total} static solves", end="" if done < total else "\n", file=sys.stderr)


def _write_rows(path: str, option: str, header: list[str], rows: Any) -> None:
    try:
        with open(path, "w", encoding="utf-8", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)
    except OSError as exc:
        raise OutputWriteError(f"{option} {path}: cannot write ({exc.strerror})") from None


def _figure(ws: ComputedWorkspace, out: str) -> None:
    plt = pyplot()
    fig, (side, top, reach) = plt.subplots(1, 3, figsize=(14, 4.8))
    b = ws.tips[ws.boundary_vertices] * 1e3
    side.scatter(b[:, 0], b[:, 2], s=2, c=b[:, 1], cmap="coolwarm")
    side.set(xlabel="x (mm)", ylabel="z (mm)", title="boundary, side (colour: y)")
    side.invert_yaxis()  # the arm hangs along +z
    side.set_aspect("equal")
    lo, hi = ws.z_range
    for z in np.linspace(lo, hi, 7)[1:-1]:
        i = int(np.argmin(np.abs(ws.heights - z)))
        R = ws.reach[i]
        top.plot(1e3 * R * np.cos(ws.angles), 1e3 * R * np.sin(ws.angles), label=f"z = {1e3 * ws.heights[i]:.1f} mm")
    top.set(xlabel="x (mm)", ylabel="y (mm)", title="reach at heights (top view)")
    top.set_aspect("equal")
    top.legend(fontsize=7)
    table = np.array(ws.lateral_reach())
    reach.plot(1e3 * table[:, 2], 1e3 * table[:, 0], label="largest")
    reach.plot(1e3 * table[:, 1], 1e3 * table[:, 0], label="smallest")
    reach.set(xlabel="lateral reach (mm)", ylabel="z (mm)", title="lateral reach per height")
    reach.invert_yaxis()
    reach.legend()
    fig.tight_layout()
    save_figure(fig, Path(out), "--png", OutputWriteError)


def run(args: argparse.Namespace) -> int:
    """Compute (or load) the workspace and report it."""
    params = parameters_from(args)
    ws, cached = computed_workspace(params, _progress)
    lo, hi = ws.z_range
    table = ws.lateral_reach()
    picks = [table[int(round(i))] for i in np.linspace(0, len(table) - 1, SUMMARY_HEIGHTS)]
    summary = {
        "samples": len(ws.tips),
        "boundary_vertices": len(ws.boundary_vertices),
        "triangles": len(ws.triangles),
        "z_range_m": [lo, hi],
        "lateral_reach_m": [{"z": z, "min": a, "max": b} for z, a, b in picks],
        "largest_reach_m": max(b for _, _, b in table),
        "cache": str(cache_path(workspace_key(params))),
        "from_cache": cached,
    }
    if args.out:
        verts = ws.boundary_vertices
        rows = np.hstack([ws.pressures[verts], ws.tips[verts]])
        _write_rows(args.out, "--out", ["p1", "p2", "p3", "x", "y", "z"], (list(map(float, r)) for r in rows))
    if args.reach:
        rows2 = (
            [float(z), float(th), float(ws.reach[i, j])]
            for i, z in enumerate(ws.heights)
            for j, th in enumerate(ws.angles[:-1])
        )
        _write_rows(args.reach, "--reach", ["z", "theta", "reach"], rows2)
    if args.png:
        _figure(ws, args.png)
    if args.json:
        print(json.dumps(summary))
        return 0
    source = "cached" if cached else "computed"
    print(f"workspace: {len(ws.tips)} samples of the pressure cube ({source}: {summary['cache']})")
    largest = max(b for _, _, b in table)
    print(f"z range: {1e3 * lo:.4f} .. {1e3 * hi:.4f} mm; largest lateral reach {1e3 * largest:.3f} mm")
    for z, a, b in picks:
        print(f"  z = {1e3 * z:8.3f} mm: lateral reach {1e3 * a:7.3f} .. {1e3 * b:7.3f} mm")
    return 0


__all__ = ["add_arguments", "run"]

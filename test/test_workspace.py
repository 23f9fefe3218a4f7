"""The computed workspace (docs/model.md, "The workspace"): the reachable tip set of the pressure cube, its reach
table against the exact inverse statics, the clamp, the cache and `softarm workspace`; and that the default
(`workspace.source: box`) is today's clamp."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from softarm_ros import contract
from softarm_ros.config import apply_sets
from softarm_ros.control import controller_defaults
from softarm_ros.control.inverse import solve
from softarm_ros.control.reachable import BAND, ComputedWorkspace, band, cache_path
from softarm_ros.control.workspace import ClampedWorkspace, Workspace
from softarm_ros.model import CosseratArm
from softarm_ros.sim.workspace import computed_workspace, workspace_for, workspace_key

SOFTARM = str(Path(sys.executable).with_name("softarm"))
PARAMS = controller_defaults()
ARM = CosseratArm.from_config(PARAMS)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("cache")
    old = os.environ.get("SOFTARM_CACHE_DIR")
    os.environ["SOFTARM_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        del os.environ["SOFTARM_CACHE_DIR"]
    else:
        os.environ["SOFTARM_CACHE_DIR"] = old


@pytest.fixture(scope="module")
def ws(cache) -> ComputedWorkspace:
    return computed_workspace(PARAMS)[0]


def test_z_range_is_home_and_full_extension(ws):
    lo, hi = ws.z_range
    assert lo == pytest.approx(0.1720338, abs=1e-7)  # number 3: the home position, zero pressure
    assert hi == pytest.approx(ARM.statics([100e3] * 3).state.tip_position[2], abs=1e-12)  # 100 kPa everywhere


def test_reach_toward_chamber_1_s_opposite_is_the_issue_s_14_2_mm(ws):
    # issue 26: (100, 0, 0) kPa bends the tip 14.2 mm sideways (+x, away from chamber 1 at -d) at z = 196.8 mm:
    # that corner of the cube is a vertex of the boundary; the table cuts creases by < 0.25 mm
    tip = ARM.statics([100e3, 0.0, 0.0]).state.tip_position
    assert tip[0] == pytest.approx(14.2e-3, abs=0.05e-3) and tip[2] == pytest.approx(196.8e-3, abs=0.05e-3)
    assert ws.reach_at(tip[2], 0.0) == pytest.approx(tip[0], abs=0.25e-3)


def test_every_sample_is_inside_its_table_within_the_band(ws):
    margins = [ws.margin(x) for x in ws.tips if math.hypot(x[0], x[1]) > 1e-9]
    excess = [-m for m, _ in margins]
    assert max(excess) < 0.25e-3 < BAND
    assert all(-m < 0.5 * width for m, width in margins)  # every sample well within the band at its reach


def test_table_boundary_agrees_with_the_exact_inverse_statics(ws):
    # the band inside the table's boundary is reachable, the band outside is not (the inverse statics decides), over
    # the whole height range: near home and full extension (small reach) the band narrows to 0.1 mm + 3 % of R
    rng = np.random.default_rng(7)
    lo, hi = ws.z_range
    heights = list(rng.uniform(lo, hi, 16)) + [lo + 0.5e-3, lo + 2e-3, hi - 2e-3, hi - 0.5e-3]
    for z in heights:
        th = rng.uniform(0.0, 2 * math.pi)
        R = ws.reach_at(z, th)
        w = band(R)
        inner = [max(R - w, 0.0) * math.cos(th), max(R - w, 0.0) * math.sin(th), z]
        outer = [(R + w) * math.cos(th), (R + w) * math.sin(th), z]
        assert solve(inner, ARM).reachable, (z, th, R)
        assert not solve(outer, ARM).reachable, (z, th, R)


def test_clamp_inside_unchanged_outside_the_nearest_reachable_point(ws):
    inside = np.array([5e-3, 0.0, 0.21])
    v, a = np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.1, 0.0])
    r2, v2, a2, clamped = ws.clamp(inside, v, a)
    assert not clamped and np.array_equal(r2, inside) and np.array_equal(v2, v) and np.array_equal(a2, a)
    outside = np.array([0.02, 0.0, 0.2])
    r2, v2, a2, clamped = ws.clamp(outside, v, a)
    assert clamped and not np.any(v2) and not np.any(a2)
    exact = solve(outside, ARM)  # the inverse statics' nearest point, from a cold start
    np.testing.assert_allclose(r2, exact.nearest, atol=1e-7)
    assert np.linalg.norm(r2 - outside) == pytest.approx(exact.residual_m, abs=1e-7)
    # below home and above full extension: onto the axis ends
    np.testing.assert_allclose(ws.clamp([0.0, 0.0, 0.16])[0], [0.0, 0.0, ws.z_range[0]], atol=1e-9)
    np.testing.assert_allclose(ws.clamp([0.0, 0.0, 0.3])[0], [0.0, 0.0, ws.z_range[1]], atol=1e-9)


def test_mesh_projection_without_a_model_is_close_to_the_exact_one(ws):
    bare = ComputedWorkspace(ws.pressures, ws.tips, ws.triangles, ws.heights, ws.angles, ws.reach)
    outside = np.array([0.02, 0.0, 0.2])
    near = bare.clamp(outside)[0]
    assert np.linalg.norm(near - solve(outside, ARM).nearest) < 0.2e-3  # the mesh's chords, 13 points per axis


def test_cache_is_read_back_and_keyed_by_the_arm(ws, cache):
    again, cached = computed_workspace(PARAMS)
    assert cached and np.array_equal(again.tips, ws.tips) and np.array_equal(again.reach, ws.reach)
    stiffer = apply_sets(PARAMS, ["arm.youngs_modulus=400000"])
    assert cache_path(workspace_key(stiffer)) != cache_path(workspace_key(PARAMS))
    assert cache_path(workspace_key(PARAMS)).parent == cache


def test_default_source_is_the_box_and_computed_adds_the_reachable_set(ws):
    box = workspace_for(PARAMS)
    assert type(box) is Workspace  # the shipped scenarios' clamp, unchanged
    both = workspace_for({**PARAMS, "workspace.source": "computed"})
    assert isinstance(both, ClampedWorkspace)
    # inside the box (radius 20 mm) but outside the reachable set: clamped by the computed one only
    r, _, _, clamped = both.clamp([0.019, 0.0, 0.2])
    assert clamped and box.contains([0.019, 0.0, 0.2]) and math.hypot(r[0], r[1]) < 0.0145


def test_cli_writes_the_boundary_and_prints_the_summary(tmp_path, cache):
    out = tmp_path / "ws.csv"
    env = {**os.environ, "SOFTARM_CACHE_DIR": str(cache)}
    p = subprocess.run(
        [SOFTARM, "workspace", "--out", str(out), "--json"], capture_output=True, text=True, timeout=300, env=env
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["from_cache"] and summary["z_range_m"][0] == pytest.approx(0.1720338, abs=1e-7)
    rows = list(csv.reader(out.open()))
    assert rows[0] == ["p1", "p2", "p3", "x", "y", "z"] and len(rows) - 1 == summary["boundary_vertices"]
    # every boundary vertex has a chamber at p_min or p_max (a face of the cube)
    assert all(min(float(v) for v in r[:3]) == 0.0 or max(float(v) for v in r[:3]) == 1e5 for r in rows[1:])
    p = subprocess.run([SOFTARM, "workspace", "--set", "workspace.resolution=2"], capture_output=True, text=True)
    assert p.returncode == 2 and "workspace.resolution" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_the_workspace_is_a_marker_of_the_recording(tmp_path, ws, cache):
    # workspace.source: computed puts the boundary mesh in the first /softarm/markers message of `softarm simulate`
    scenario = tmp_path / "short.yaml"
    scenario.write_text(
        "duration: 0.05\noverrides: {workspace.source: computed}\ncontroller: {}\n"
        "trajectory: {type: setpoints, points: [{z: 0.18, hold: 1.0}]}\n",
        encoding="utf-8",
    )
    bag = tmp_path / "run.mcap"
    env = {**os.environ, "SOFTARM_CACHE_DIR": str(cache)}
    p = subprocess.run(
        [SOFTARM, "simulate", str(scenario), "--out", str(bag), "--quiet"], capture_output=True, text=True, env=env
    )
    assert p.returncode == 0, p.stderr
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == contract.topic("markers").name]
        first = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)][:2]
    spaces = [[m for m in msg.markers if m.ns == "workspace"] for msg in first]
    assert len(spaces[0]) == 1 and len(spaces[0][0].points) == 3 * len(ws.triangles) and not spaces[1]

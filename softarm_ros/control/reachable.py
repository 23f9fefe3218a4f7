"""The computed workspace (no ROS): the set of static tips the pressure cube reaches (docs/model.md, "The
workspace").

The static tip map P -> r_L(P) (docs/model.md, "Inverse statics") is sampled on an n x n x n grid of the cube
[p_min, p_max]^3. It is one to one there, so the boundary of the reachable set is the image of the cube's six
faces: each face's (n - 1)^2 grid cells give two triangles each, a closed mesh of the boundary. Each horizontal
slice of the set contains the axis (equal pressures) between the lowest and the highest axial tip and is star-shaped
about it (checked by :func:`ComputedWorkspace.check` and test/test_workspace.py), so it is described by its lateral
reach R(z, theta): where the horizontal ray from (0, 0, z) in the direction theta leaves the mesh. A point is
inside when z_lo <= z <= z_hi and rho <= R(z, theta) (bilinear in the table); a point outside is projected onto the
nearest point of the mesh (the exact closest point of the triangles around the nearest mesh vertices).

The sampling costs n^3 static solves (0.3 ms each at N = 20), so it is cached per arm parameter set
(:func:`cache_path`: a hash of the parameters that change the static map).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .inverse import TipMap, solve, tip_map

__all__ = ["ComputedWorkspace", "band", "cache_dir", "cache_key", "cache_path", "load_or_compute"]

#: bump when the file's content changes meaning
FORMAT = 1
#: heights and directions of the reach table R(z, theta)
TABLE_HEIGHTS = 192
TABLE_ANGLES = 360
#: within this distance (m) of the table's boundary the exact inverse statics decides (the table cuts the
#: boundary's creases, the images of the cube's edges, by up to 0.25 mm: docs/model.md, "The workspace")
BAND = 0.5e-3
#: where the reach R is small (near home and full extension) the creases are short and the band narrows with it:
#: min(BAND, BAND_FLOOR + BAND_SLOPE R) (checked on both sides by test/test_workspace.py)
BAND_FLOOR = 0.1e-3
BAND_SLOPE = 0.03
#: mesh vertices around a point whose triangles its projection searches
NEAREST_VERTICES = 12

# the parameters that change the static tip map (any arm.* does; these solver.* and controller.* too)
_MAP_KEYS = ("solver.n_nodes", "solver.tolerance", "controller.p_min", "controller.p_max", "workspace.resolution")


def cache_dir() -> Path:
    """Where computed workspaces are kept: $SOFTARM_CACHE_DIR, else $XDG_CACHE_HOME/softarm_ros (~/.cache)."""
    explicit = os.environ.get("SOFTARM_CACHE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "softarm_ros"


def cache_key(params: Mapping[str, Any]) -> str:
    """A hash of the parameters the workspace depends on (every ``arm.*``, the pressure bounds, the grid)."""
    keys = sorted(k for k in params if k.startswith("arm.")) + [k for k in _MAP_KEYS if k in params]
    blob = json.dumps({"format": FORMAT, **{k: _plain(params[k]) for k in keys}}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_path(params: Mapping[str, Any]) -> Path:
    """The cache file of the workspace of ``params``."""
    return cache_dir() / f"workspace-{cache_key(params)}.npz"


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _face_triangles(n: int) -> np.ndarray:
    """Triangles (indices into the n^3 grid, C order of (i1, i2, i3)) of the six faces of the cube's grid."""
    idx = np.arange(n**3).reshape(n, n, n)
    faces = [idx[0], idx[-1], idx[:, 0], idx[:, -1], idx[:, :, 0], idx[:, :, -1]]
    tris = []
    for f in faces:
        a, b, c, d = f[:-1, :-1], f[1:, :-1], f[1:, 1:], f[:-1, 1:]
        tris.append(np.stack([a, b, c], axis=-1).reshape(-1, 3))
        tris.append(np.stack([a, c, d], axis=-1).reshape(-1, 3))
    return np.concatenate(tris)


def band(reach: float) -> float:
    """The width (m) of the boundary band at lateral reach ``reach`` where the exact inverse statics decides."""
    return min(BAND, BAND_FLOOR + BAND_SLOPE * reach)


def _slice_segments(v: np.ndarray, z: float) -> np.ndarray:
    """The segments (S, 2, 2) in which the plane at height z cuts the triangles v (T, 3, 3)."""
    dz = v[:, :, 2] - z
    above = dz > 0
    cut = above.any(axis=1) & ~above.all(axis=1)
    v, dz, above = v[cut], dz[cut], above[cut]
    segs = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        crosses = above[:, i] != above[:, j]
        w = np.where(crosses, dz[:, i] / np.where(crosses, dz[:, i] - dz[:, j], 1.0), 0.0)
        segs.append((v[:, i, :2] + w[:, None] * (v[:, j, :2] - v[:, i, :2]), crosses))
    out = []
    for k in range(len(v)):
        pts = [p[k] for p, c in segs if c[k]]
        if len(pts) == 2:
            out.append(pts)
    return np.array(out).reshape(-1, 2, 2)


def _ray_reach(segments: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The largest distance from the origin at which each ray (direction angle) meets a segment; 0 when none."""
    if len(segments) == 0:
        return np.zeros(len(angles))
    a, b = segments[:, 0], segments[:, 1]
    e = b - a  # (S, 2)
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (A, 2)
    # origin + t d = a + u e:  t d - u e = a
    det = -d[:, None, 0] * e[None, :, 1] + d[:, None, 1] * e[None, :, 0]  # (A, S)
    ok = np.abs(det) > 1e-30
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    t = (-a[None, :, 0] * e[None, :, 1] + a[None, :, 1] * e[None, :, 0]) * inv
    u = (d[:, None, 0] * a[None, :, 1] - d[:, None, 1] * a[None, :, 0]) * inv
    hit = ok & (u >= -1e-12) & (u <= 1 + 1e-12) & (t >= 0)
    return np.asarray(np.where(hit, t, 0.0).max(axis=1))


def _closest_on_triangles(x: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The closest point to x on each triangle (a, b, c) (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab, ac = b - a, c - a
    ap = x - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = x - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = x - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    out = np.empty_like(a)
    done = np.zeros(len(a), dtype=bool)

    def put(mask: np.ndarray, value: np.ndarray) -> None:
        m = mask & ~done
        out[m] = value[m]
        done[m] = True

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), a)
        put((d3 >= 0) & (d4 <= d3), b)
        put((d6 >= 0) & (d5 <= d6), c)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + (d1 / (d1 - d3))[:, None] * ab)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + (d2 / (d2 - d6))[:, None] * ac)
        put(
            (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
            b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b),
        )
        denom = 1.0 / (va + vb + vc)
        put(np.ones(len(a), dtype=bool), a + (vb * denom)[:, None] * ab + (vc * denom)[:, None] * ac)
    return out


@dataclass(frozen=True)
class ComputedWorkspace:
    """The reachable tip set of the pressure cube: samples, boundary mesh, reach table (m, base frame)."""

    pressures: np.ndarray  # (n^3, 3) Pa, the grid in C order of (P1, P2, P3)
    tips: np.ndarray  # (n^3, 3) m, their static tips
    triangles: np.ndarray  # (T, 3) indices into tips: the boundary mesh (images of the cube's faces)
    heights: np.ndarray  # (H,) m, the reach table's heights, z_lo .. z_hi
    angles: np.ndarray  # (A + 1,) rad, 0 .. 2 pi (the last column repeats the first)
    reach: np.ndarray  # (H, A + 1) m, the lateral reach R(z, theta)
    key: str = ""
    _z_lo: float = field(init=False, repr=False, compare=False, default=0.0)  # heights[0], heights[-1] as floats
    _z_hi: float = field(init=False, repr=False, compare=False, default=0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_z_lo", float(self.heights[0]))
        object.__setattr__(self, "_z_hi", float(self.heights[-1]))

    @property
    def z_range(self) -> tuple[float, float]:
        """Lowest and highest tip height on the axis (where the reach table starts and ends)."""
        return float(self.heights[0]), float(self.heights[-1])

    @property
    def boundary_vertices(self) -> np.ndarray:
        """Indices of the samples on the boundary (on a face of the cube)."""
        return np.unique(self.triangles)

    @classmethod
    def compute(
        cls,
        model: Any,
        bounds: tuple[float, float],
        resolution: int = 21,
        key: str = "",
        progress: Callable[[int, int], None] | None = None,
    ) -> ComputedWorkspace:
        """Sample the cube on ``resolution`` points per axis (``resolution``^3 static solves) and build the rest."""
        if resolution < 3:
            raise ValueError(f"workspace.resolution = {resolution}: need at least 3 points per axis")
        forward: TipMap = tip_map(model)
        lo, hi = float(bounds[0]), float(bounds[1])
        axis = np.linspace(lo, hi, resolution)
        grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
        tips = np.empty_like(grid)
        for i, p in enumerate(grid):
            tips[i] = forward(p)
            if progress is not None and (i % 256 == 0 or i == len(grid) - 1):
                progress(i + 1, len(grid))
        return cls.from_samples(grid, tips, resolution, key)

    @classmethod
    def from_samples(cls, pressures: np.ndarray, tips: np.ndarray, resolution: int, key: str = "") -> ComputedWorkspace:
        """Build the mesh and the reach table from the samples of the grid (C order); the table spans the samples'
        heights (the lowest tip is the home position, all pressures p_min; the highest all at p_max)."""
        tri = _face_triangles(resolution)
        z_axis = (float(tips[:, 2].min()), float(tips[:, 2].max()))
        verts = tips[tri]  # (T, 3, 3)
        heights = np.linspace(z_axis[0], z_axis[1], TABLE_HEIGHTS)
        angles = np.linspace(0.0, 2.0 * math.pi, TABLE_ANGLES + 1)
        reach = np.zeros((TABLE_HEIGHTS, TABLE_ANGLES + 1))
        for i, z in enumerate(heights[1:-1], start=1):
            reach[i, :-1] = _ray_reach(_slice_segments(verts, float(z)), angles[:-1])
        reach[:, -1] = reach[:, 0]
        return cls(pressures, tips, tri, heights, angles, reach, key)

    # ------------------------------------------------------------------ queries
    def reach_at(self, z: float, theta: float) -> float:
        """The lateral reach R(z, theta) (m), bilinear in the table; 0 outside the heights."""
        lo, hi, nh = self._z_lo, self._z_hi, len(self.heights)
        if not lo <= z <= hi:
            return 0.0
        fz = (z - lo) / (hi - lo) * (nh - 1)
        iz = min(int(fz), nh - 2)
        wz = fz - iz
        fa = (theta % (2.0 * math.pi)) / (2.0 * math.pi) * (len(self.angles) - 1)
        ia = min(int(fa), len(self.angles) - 2)
        wa = fa - ia
        R = self.__dict__.get("_rows")  # the table as lists: indexing them costs a tenth of numpy's scalar indexing
        if R is None:
            R = self.reach.tolist()
            object.__setattr__(self, "_rows", R)
        low = R[iz][ia] * (1 - wa) + R[iz][ia + 1] * wa
        up = R[iz + 1][ia] * (1 - wa) + R[iz + 1][ia + 1] * wa
        return float(low * (1 - wz) + up * wz)

    def contains(self, position: Any) -> bool:
        """Whether a position is inside (:meth:`project`)."""
        return not self.project(position)[1]

    def nearest(self, position: Any) -> np.ndarray:
        """The nearest point of the boundary mesh to ``position``."""
        from scipy.spatial import cKDTree

        tree = self.__dict__.get("_tree")
        if tree is None:
            verts = self.boundary_vertices
            tree = (cKDTree(self.tips[verts]), verts)
            object.__setattr__(self, "_tree", tree)
            incident: dict[int, list[int]] = {}
            for t, row in enumerate(self.triangles):
                for v in row:
                    incident.setdefault(int(v), []).append(t)
            object.__setattr__(self, "_incident", incident)
        kd, verts = tree
        x = np.asarray(position, dtype=float)
        _, idx = kd.query(x, k=min(NEAREST_VERTICES, len(verts)))
        tris = sorted({t for i in np.atleast_1d(idx) for t in self.__dict__["_incident"][int(verts[i])]})
        tri = self.triangles[tris]
        a, b, c = self.tips[tri[:, 0]], self.tips[tri[:, 1]], self.tips[tri[:, 2]]
        pts = _closest_on_triangles(np.broadcast_to(x, a.shape), a, b, c)
        return np.array(pts[int(np.argmin(np.sum((pts - x) ** 2, axis=1)))])

    def with_model(self, model: Any, bounds: tuple[float, float]) -> ComputedWorkspace:
        """Attach the static model the samples came from: near the boundary, and to project, :meth:`clamp` then
        asks the exact inverse statics instead of the table and the mesh."""
        object.__setattr__(self, "_model", (tip_map(model), (float(bounds[0]), float(bounds[1]))))
        return self

    def margin(self, position: Any) -> tuple[float, float]:
        """(R(z, theta) - rho, the band at R) in m by the table: the margin positive inside, negative outside (-inf
        beyond the heights); beyond the band inside, the table decides."""
        x, y, z = (float(c) for c in position)
        if not self.heights[0] <= z <= self.heights[-1]:
            return -math.inf, BAND
        R = self.reach_at(z, math.atan2(y, x))
        return R - math.hypot(x, y), band(R)

    def inside(self, x: float, y: float, z: float) -> bool:
        """Whether (x, y, z) is inside by the table alone, beyond the band (the fast path of the clamp)."""
        if not self._z_lo <= z <= self._z_hi:
            return False
        R = self.reach_at(z, math.atan2(y, x))
        return R - math.hypot(x, y) >= band(R)

    def _nearest_sample(self, position: np.ndarray) -> np.ndarray:
        return np.array(self.pressures[int(np.argmin(np.sum((self.tips - position) ** 2, axis=1)))])

    def project(self, position: Any) -> tuple[np.ndarray, bool]:
        """(the nearest reachable point, whether ``position`` is outside): the table deep inside, the exact inverse
        statics (with a model attached) or the mesh near and beyond the boundary."""
        r = np.array(position, dtype=float)
        m, width = self.margin(r)
        if m >= width:
            return r, False
        model = self.__dict__.get("_model")
        if model is None:
            return (r, False) if m >= 0.0 else (self.nearest(r), True)
        last: Any = self.__dict__.get("_last")  # (query, answer, outside, pressures): a held set-point asked once
        if last is not None and np.array_equal(last[0], r):
            return last[1].copy(), last[2]
        near = last is not None and float(np.linalg.norm(last[0] - r)) < 1e-3
        res = solve(r, model[0], model[1], last[3] if near else self._nearest_sample(r))
        answer = (r, False) if res.reachable else (res.nearest, True)
        object.__setattr__(self, "_last", (r.copy(), answer[0].copy(), answer[1], res.pressures))
        return answer

    def clamp(
        self, position: Any, velocity: Any = None, acceleration: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Return (position, velocity, acceleration, clamped): inside unchanged, outside the nearest reachable point
        at rest (velocity and acceleration zeroed)."""
        r, outside = self.project(position)
        if not outside:
            v = np.zeros(3) if velocity is None else np.array(velocity, dtype=float)
            a = np.zeros(3) if acceleration is None else np.array(acceleration, dtype=float)
            return r, v, a, False
        return r, np.zeros(3), np.zeros(3), True

    def lateral_reach(self) -> list[tuple[float, float, float]]:
        """(z, smallest, largest reach over the directions) at each table height."""
        R = self.reach[:, :-1]
        return [(float(z), float(R[i].min()), float(R[i].max())) for i, z in enumerate(self.heights)]

    def check(self) -> int:
        """How many samples lie outside their own reach table by more than 1 um (0 when it describes the set)."""
        r = self.tips
        bad = 0
        for x in r:
            rho = math.hypot(x[0], x[1])
            if rho > self.reach_at(float(x[2]), math.atan2(x[1], x[0])) + 1e-6 and rho > 1e-9:
                bad += 1
        return bad

    # ------------------------------------------------------------------ files
    def save(self, path: Path) -> None:
        """Write the samples and the table (numpy .npz)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(
            tmp,
            format=FORMAT,
            pressures=self.pressures,
            tips=self.tips,
            triangles=self.triangles,
            heights=self.heights,
            angles=self.angles,
            reach=self.reach,
            key=self.key,
        )
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> ComputedWorkspace:
        """Read what :meth:`save` wrote."""
        with np.load(path) as f:
            if int(f["format"]) != FORMAT:
                raise ValueError(f"{path}: workspace format {int(f['format'])}, expected {FORMAT}")
            fields = {k: np.array(f[k]) for k in ("pressures", "tips", "triangles", "heights", "angles", "reach")}
            return cls(**fields, key=str(f["key"]))


def load_or_compute(
    params: Mapping[str, Any],
    model_factory: Callable[[], Any],
    bounds: tuple[float, float],
    resolution: int,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[ComputedWorkspace, bool]:
    """The workspace of ``params`` from the cache, or computed (and cached); the flag says whether from the cache."""
    path = cache_path(params)
    if path.is_file():
        try:
            return ComputedWorkspace.load(path), True
        except (OSError, ValueError, KeyError):
            pass  # a damaged or old file: computed again and replaced
    ws = ComputedWorkspace.compute(model_factory(), bounds, resolution, cache_key(params), progress)
    try:
        ws.save(path)
    except OSError:
        pass  # a read-only cache costs the next run the sampling, nothing else
    return ws, False

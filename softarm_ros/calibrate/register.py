"""Registration (no ROS): the capture frame's transform to the arm's base and the marker's offset on the tip.

A recording of measured marker poses (capture frame) at held chamber pressures is cut into holds (rows whose
pressures stay within a tolerance of the hold's first row), the first ``settle`` seconds of each hold dropped
(the arm and the regulators still move). The model's static tip at each hold's mean pressure gives r_L and R_L
in the base frame; the measured marker pose is, by the convention of docs/real-arm.md "Frames",

    p_world = R (r_L + R_L o) + t,        Q_world = R R_L,

with (R, t) the base frame's pose in the capture frame (``sensor.world_to_base``) and o the marker's offset in
the tip section's frame (``sensor.marker_offset``). The fit starts in closed form (the mean of Q_world R_L^T,
or Rotation.align_vectors on the centred positions when no orientation is recorded) and is refined by
scipy.optimize.least_squares over (rotation vector, translation, offset), with each hold's mean position and
orientation as the residuals, weighted by sqrt(samples) / noise (the noise from the within-hold scatter unless
given). The intervals are s^2 (J^T J)^-1 with Student's t, as :mod:`.fit` reports them; they are the hold
means' (so a model error that differs from hold to hold widens them, as it should).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CalibrationError
from ..model import CosseratArm
from .data import _columns, read_rows  # the calibration CSV's reader and row checks (a non-number or NaN names its row)
from .mcap_inputs import MOCAP_TOPIC, pose_rows
from .report import write_parameters

__all__ = [
    "POSE_COLUMNS",
    "QUATERNION_COLUMNS",
    "Holds",
    "Registration",
    "load_recording",
    "register",
    "split_holds",
    "write_registration",
]

POSE_COLUMNS = ("t", "p1", "p2", "p3", "x", "y", "z")
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")
N_UNKNOWNS = 9  # rotation 3, translation 3, offset 3
MIN_HOLDS = 3  # the offset needs tip rotations about two different axes at least (docs/real-arm.md)
RANK_TOLERANCE = 1e-6  # relative singular value of the column-normalised Jacobian below which a direction is unseen
NOISE_FLOOR_M = 1e-7  # weights from an exact (noise-free) recording stay finite
NOISE_FLOOR_RAD = 1e-7
STAMP_TOLERANCE = 1e-9  # s: stamps in whole nanoseconds (MCAP) and in decimal seconds (CSV) settle alike
HOLD_WARNING_M = 1e-3  # a hold's mean this far from the fitted model: the model, not the noise, limits the fit


@dataclass
class Recording:
    """Samples: times (n,) s, pressures (n, 3) Pa, marker positions (n, 3) m and quaternions (n, 4) or None."""

    path: str
    t: np.ndarray
    pressure: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray | None


@dataclass
class Holds:
    """Held pressure sets: mean pressure (h, 3), mean marker position (h, 3), mean rotation (h, 3, 3) or None,
    samples per hold (h,), and the within-hold scatter: position (m, per axis) and orientation (rad, per axis)."""

    pressure: np.ndarray
    position: np.ndarray
    rotation: np.ndarray | None
    count: np.ndarray
    position_scatter: float
    orientation_scatter: float | None
    samples: list[tuple[np.ndarray, np.ndarray | None]] = field(default_factory=list)  # per hold: positions, R


def load_recording(path: str | Path, pose_topic: str = MOCAP_TOPIC, pressure_topic: str = "auto") -> Recording:
    """Read a registration CSV ``t,p1,p2,p3,x,y,z[,qx,qy,qz,qw]`` (s, Pa gauge, m in the capture frame), or an
    MCAP recording's pose and pressure topics (:func:`.mcap_inputs.pose_rows`)."""
    path = Path(path)
    if path.suffix.lower() == ".mcap":
        a = pose_rows(path, pose_topic, pressure_topic)
        bad = np.nonzero(~np.all(np.isfinite(a), axis=1))[0]
        if len(bad):
            raise CalibrationError(f"{path}: the pose or pressures at t = {a[bad[0], 0]:.9f} s are not finite")
        have_q = True
    else:
        header, body = read_rows(path, ",".join(POSE_COLUMNS + QUATERNION_COLUMNS))
        missing = [c for c in POSE_COLUMNS if c not in header]
        if missing:
            raise CalibrationError(
                f"{path}: registration CSV without column(s) {', '.join(missing)} "
                f"(header {','.join(POSE_COLUMNS)}[,{','.join(QUATERNION_COLUMNS)}])"
            )
        present = [c in header for c in QUATERNION_COLUMNS]
        if any(present) and not all(present):
            raise CalibrationError(
                f"{path}: an orientation needs all of qx,qy,qz,qw (found "
                f"{', '.join(c for c, h in zip(QUATERNION_COLUMNS, present) if h)})"
            )
        if not body:
            raise CalibrationError(f"{path}: no data rows")
        have_q = all(present)
        a = _columns(path, header, body, POSE_COLUMNS + (QUATERNION_COLUMNS if have_q else ()))
    t = a[:, 0]
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if len(bad):
        i = int(bad[0])
        raise CalibrationError(f"{path}: times must increase: row {i + 3} has t = {t[i + 1]:g} s after t = {t[i]:g} s")
    q = None
    if have_q:
        q = a[:, 7:11]
        norms = np.linalg.norm(q, axis=1)
        if np.any(norms < 1e-6):
            i = int(np.argmax(norms < 1e-6))
            raise CalibrationError(f"{path}: row {i + 2}: the quaternion qx,qy,qz,qw is zero")
        q = q / norms[:, None]
    return Recording(str(path), t, a[:, 1:4].copy(), a[:, 4:7].copy(), q)


def split_holds(rec: Recording, tolerance: float = 500.0, settle: float = 0.3) -> Holds:
    """Cut the samples into holds and average each one (see the module docstring).

    ``tolerance`` (Pa): a row whose pressures differ from its hold's first row by more starts a new hold;
    ``settle`` (s): the samples of each hold earlier than this after its first row are dropped.
    """
    from scipy.spatial.transform import Rotation

    starts = [0]
    for i in range(1, len(rec.t)):
        if np.max(np.abs(rec.pressure[i] - rec.pressure[starts[-1]])) > tolerance:
            starts.append(i)
    bounds = list(zip(starts, starts[1:] + [len(rec.t)]))
    pressures, positions, rotations, counts, samples = [], [], [], [], []
    dp2, dq2, n_dev = 0.0, 0.0, 0
    for a, b in bounds:
        keep = np.arange(a, b)[rec.t[a:b] >= rec.t[a] + settle - STAMP_TOLERANCE]
        if len(keep) == 0:
            continue
        pos = rec.position[keep]
        pressures.append(rec.pressure[keep].mean(axis=0))
        positions.append(pos.mean(axis=0))
        counts.append(len(keep))
        dp2 += float(np.sum((pos - pos.mean(axis=0)) ** 2))
        n_dev += len(keep) - 1
        R = None
        if rec.quaternion is not None:
            rot = Rotation.from_quat(rec.quaternion[keep])
            mean = rot.mean()
            rotations.append(mean.as_matrix())
            dq2 += float(np.sum((mean.inv() * rot).as_rotvec() ** 2))
            R = rot.as_matrix()
        samples.append((pos, R))
    h = len(counts)
    if h < MIN_HOLDS:
        raise CalibrationError(
            f"{rec.path}: {h} held pressure set(s) found (a new hold where a pressure changes by more than "
            f"{tolerance:g} Pa, each held longer than the settling time {settle:g} s); the fit needs at least "
            f"{MIN_HOLDS}, bent in different directions, to determine the transform and the marker offset"
        )
    dof = max(1, n_dev)
    return Holds(
        pressure=np.array(pressures),
        position=np.array(positions),
        rotation=np.array(rotations) if rec.quaternion is not None else None,
        count=np.array(counts),
        position_scatter=math.sqrt(dp2 / (3 * dof)),
        orientation_scatter=math.sqrt(dq2 / (3 * dof)) if rec.quaternion is not None else None,
        samples=samples,
    )


@dataclass
class Registration:
    """The fitted transform and offset, their 95 % intervals (half-widths) and the residuals."""

    world_to_base: list[float]  # [x, y, z, qx, qy, qz, qw]
    marker_offset: list[float]  # m
    translation_ci95: list[float]  # m, half-widths per axis
    rotation_ci95: list[float]  # rad, half-widths of the rotation vector per axis (capture frame)
    offset_ci95: list[float]  # m
    position_rms: float  # m, every kept sample against the fitted prediction
    orientation_rms: float | None  # rad
    position_max_hold: float  # m, largest |mean - prediction| of a hold
    orientation_max_hold: float | None  # rad
    n_holds: int
    n_samples: int
    position_noise: float  # m, the weight used
    orientation_noise: float | None  # rad
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The JSON report."""
        return {
            "world_to_base": self.world_to_base,
            "marker_offset": self.marker_offset,
            "translation_ci95_m": self.translation_ci95,
            "rotation_ci95_rad": self.rotation_ci95,
            "marker_offset_ci95_m": self.offset_ci95,
            "residual_rms_position_m": self.position_rms,
            "residual_rms_orientation_rad": self.orientation_rms,
            "residual_max_hold_position_m": self.position_max_hold,
            "residual_max_hold_orientation_rad": self.orientation_max_hold,
            "n_holds": self.n_holds,
            "n_samples": self.n_samples,
            "position_noise_m": self.position_noise,
            "orientation_noise_rad": self.orientation_noise,
            "warnings": list(self.warnings),
        }

    def format(self) -> str:
        """The report as text."""
        w = self.world_to_base
        o = self.marker_offset
        lines = [
            f"{self.n_holds} holds, {self.n_samples} samples",
            "  world_to_base [x y z qx qy qz qw]: " + " ".join(f"{v:.6f}" for v in w),
            "    +- "
            + " ".join(f"{1e3 * v:.3f}" for v in self.translation_ci95)
            + " mm, "
            + " ".join(f"{math.degrees(v):.3f}" for v in self.rotation_ci95)
            + " deg (95 %)",
            "  marker_offset [x y z]: "
            + " ".join(f"{1e3 * v:.3f}" for v in o)
            + " mm"
            + "  +- "
            + " ".join(f"{1e3 * v:.3f}" for v in self.offset_ci95)
            + " mm (95 %)",
            f"  residual RMS {1e3 * self.position_rms:.4f} mm"
            + ("" if self.orientation_rms is None else f", {math.degrees(self.orientation_rms):.4f} deg")
            + f" per sample; worst hold {1e3 * self.position_max_hold:.4f} mm"
            + ("" if self.orientation_max_hold is None else f", {math.degrees(self.orientation_max_hold):.4f} deg"),
        ]
        lines += [f"  warning: {x}" for x in self.warnings]
        return "\n".join(lines)


def _static_tips(params: Mapping[str, Any], pressures: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's static tips (positions (h, 3), rotations (h, 3, 3), base frame) at the holds' pressures."""
    arm = CosseratArm.from_config(dict(params))
    r, R = [], []
    for p in pressures:
        res = arm.statics([float(v) for v in p])
        if not res.diagnostics.converged:
            shown = " ".join(f"{v:g}" for v in p)
            raise CalibrationError(f"the model's statics do not converge at the held pressures {shown} Pa")
        r.append(res.state.tip_position)
        R.append(res.state.tip_rotation)
    return np.array(r), np.array(R)


def register(
    holds: Holds,
    params: Mapping[str, Any],
    position_noise: float | None = None,
    orientation_noise: float | None = None,
) -> Registration:
    """Fit the world-to-base transform and the marker offset to the holds (see the module docstring)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation
    from scipy.stats import t as student_t

    r, RL = _static_tips(params, holds.pressure)
    meas_p, meas_R = holds.position, holds.rotation
    sp = position_noise if position_noise is not None else max(holds.position_scatter, NOISE_FLOOR_M)
    sq = None
    if meas_R is not None:
        sq = (
            orientation_noise
            if orientation_noise is not None
            else max(holds.orientation_scatter or 0.0, NOISE_FLOOR_RAD)
        )
    w = np.sqrt(holds.count)

    # closed-form start: the rotation from the orientations (the mean of Q R_L^T), else from the spread of the
    # positions (align_vectors: the rotation that best maps the centred model tips onto the centred measured ones)
    if meas_R is not None:
        R0 = Rotation.from_matrix(np.einsum("hij,hkj->hik", meas_R, RL)).mean()
    else:
        R0, _ = Rotation.align_vectors(meas_p - meas_p.mean(axis=0), r - r.mean(axis=0), weights=holds.count)
    t0 = meas_p.mean(axis=0) - R0.apply(r.mean(axis=0))

    def unpack(x: np.ndarray) -> tuple[Any, np.ndarray, np.ndarray]:
        return Rotation.from_rotvec(x[0:3]) * R0, x[3:6], x[6:9]

    def predict(x: np.ndarray) -> tuple[np.ndarray, Any]:
        rot, t, o = unpack(x)
        p = rot.apply(r + np.einsum("hij,j->hi", RL, o)) + t
        return p, rot

    def residual(x: np.ndarray) -> np.ndarray:
        p, rot = predict(x)
        parts = [((p - meas_p) * (w / sp)[:, None]).ravel()]
        if meas_R is not None and sq is not None:
            Q = (rot * Rotation.from_matrix(RL)).inv() * Rotation.from_matrix(meas_R)
            parts.append((Q.as_rotvec() * (w / sq)[:, None]).ravel())
        return np.concatenate(parts)

    x0 = np.concatenate([np.zeros(3), t0, np.zeros(3)])
    res = least_squares(residual, x0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14, x_scale="jac")
    x = res.x
    J = np.asarray(res.jac)  # dense: method "lm" returns an array
    col = np.linalg.norm(J, axis=0)
    if np.any(col == 0.0):
        raise CalibrationError("too few distinct poses: the recording does not move the fit at all")
    Jn = J / col
    _, S, Vt = np.linalg.svd(Jn, full_matrices=False)
    if S[-1] <= RANK_TOLERANCE * S[0]:
        names = ["rotation", "rotation", "rotation", "translation", "translation", "translation"] + [
            "marker offset"
        ] * 3
        worst = names[int(np.argmax(np.abs(Vt[-1])))]
        raise CalibrationError(
            f"too few distinct poses: {len(holds.count)} holds do not determine the {worst} (bend the arm in at "
            "least two different directions and hold each pose; docs/real-arm.md \"Registration\")"
        )
    m = len(res.fun)
    dof = max(1, m - N_UNKNOWNS)
    s2 = float(res.fun @ res.fun) / dof
    cov = s2 * ((Vt.T / S**2) @ Vt) / np.outer(col, col)
    half = float(student_t.ppf(0.975, dof)) * np.sqrt(np.diag(cov))
    rot, t, o = unpack(x)
    p_fit, _ = predict(x)
    warnings: list[str] = []

    # per-sample residuals against the fitted prediction of their hold
    e_p, e_q = [], []
    Q_fit = (rot * Rotation.from_matrix(RL)).as_matrix() if meas_R is not None else None
    for i, (pos, Rs) in enumerate(holds.samples):
        e_p.append(pos - p_fit[i])
        if Rs is not None and Q_fit is not None:
            e_q.append(Rotation.from_matrix(np.einsum("ji,njk->nik", Q_fit[i], Rs)).as_rotvec())
    ep = np.concatenate(e_p)
    pos_rms = float(np.sqrt(np.mean(np.sum(ep**2, axis=1))))
    ori_rms = None
    hold_q = None
    if e_q and Q_fit is not None and meas_R is not None:
        eq = np.concatenate(e_q)
        ori_rms = float(np.sqrt(np.mean(np.sum(eq**2, axis=1))))
        hold_q = float(
            np.max(np.linalg.norm(Rotation.from_matrix(np.einsum("hji,hjk->hik", Q_fit, meas_R)).as_rotvec(), axis=1))
        )
    hold_p = float(np.max(np.linalg.norm(p_fit - meas_p, axis=1)))
    if hold_p > HOLD_WARNING_M:
        warnings.append(
            f"a hold's mean marker position is {1e3 * hold_p:.2f} mm from the fitted model: the arm parameters "
            "(softarm calibrate) or the held pressures may not describe the arm"
        )
    q = rot.as_quat()
    if q[3] < 0:
        q = -q
    return Registration(
        world_to_base=[float(v) for v in (*t, *q)],
        marker_offset=[float(v) for v in o],
        translation_ci95=[float(v) for v in half[3:6]],
        rotation_ci95=[float(v) for v in half[0:3]],
        offset_ci95=[float(v) for v in half[6:9]],
        position_rms=pos_rms,
        orientation_rms=ori_rms,
        position_max_hold=hold_p,
        orientation_max_hold=hold_q,
        n_holds=len(holds.count),
        n_samples=int(np.sum(holds.count)),
        position_noise=float(sp),
        orientation_noise=None if sq is None else float(sq),
        warnings=warnings,
    )


def write_registration(path: str | Path, result: Registration, data: Sequence[str]) -> Path:
    """Write ``sensor.world_to_base`` and ``sensor.marker_offset`` as a ROS parameter file."""
    path = Path(path)
    head = [
        "# Registration fitted by `softarm register` (docs/real-arm.md \"Registration\")",
        "# data: " + " ".join(map(str, data)),
        f"# residual RMS {1e3 * result.position_rms:.4f} mm"
        + ("" if result.orientation_rms is None else f", {math.degrees(result.orientation_rms):.4f} deg")
        + f" over {result.n_samples} samples in {result.n_holds} holds",
    ]
    head += [f"# warning: {w}" for w in result.warnings]
    values = {"sensor.world_to_base": result.world_to_base, "sensor.marker_offset": result.marker_offset}
    return write_parameters(path, head, values)

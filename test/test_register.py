"""softarm register: a known capture-frame transform and marker offset are recovered from an emulated recording.

The recording is built here from the model's static tips (arm/, model/) and a seeded numpy Generator: a y-up
capture frame (the base's z along the capture frame's y), turned 0.3 rad about that vertical, 0.5 m away; a
marker a few mm off the tip section; 0.1 mm and 0.05 deg noise; 120 Hz for 10 s over a dozen held pressure sets.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from softarm_ros import config
from softarm_ros.calibrate.register import load_recording, register, split_holds
from softarm_ros.cli import main
from softarm_ros.control import controller_defaults
from softarm_ros.model import CosseratArm

RATE = 120.0  # Hz
DURATION = 10.0  # s
POSITION_NOISE = 1e-4  # m per axis
ORIENTATION_NOISE = math.radians(0.05)  # rad per axis
# base z along capture y (a y-up capture system), then a 0.3 rad yaw about that vertical
TRUE_ROTATION = Rotation.from_rotvec([0.0, 0.3, 0.0]) * Rotation.from_rotvec([-math.pi / 2, 0.0, 0.0])
TRUE_TRANSLATION = np.array([0.3, 0.0, 0.4])  # m, 0.5 m from the capture origin
TRUE_OFFSET = np.array([0.003, -0.002, 0.008])  # m
HOLDS = [  # Pa: at rest, extension, single chambers, pairs (bends in six directions), mixes
    (0, 0, 0),
    (1e5, 1e5, 1e5),
    (1e5, 0, 0),
    (0, 1e5, 0),
    (0, 0, 1e5),
    (1e5, 1e5, 0),
    (0, 1e5, 1e5),
    (1e5, 0, 1e5),
    (5e4, 0, 0),
    (0, 5e4, 2e4),
    (8e4, 3e4, 6e4),
    (2e4, 7e4, 9e4),
]


def emulated_recording(path: Path, holds=HOLDS, seed: int = 7, quaternions: bool = True) -> Path:
    """Write the registration CSV of the module docstring; return its path."""
    rng = np.random.default_rng(seed)
    arm = CosseratArm.from_config(controller_defaults())
    n = int(round(DURATION * RATE))
    t = np.arange(n) / RATE
    which = np.minimum((t / (DURATION / len(holds))).astype(int), len(holds) - 1)
    tips = [arm.statics(list(map(float, p))).state for p in holds]
    rows = []
    for k in range(n):
        st = tips[which[k]]
        p = TRUE_ROTATION.apply(st.tip_position + st.tip_rotation @ TRUE_OFFSET) + TRUE_TRANSLATION
        p = p + rng.normal(0.0, POSITION_NOISE, 3)
        q = (
            Rotation.from_rotvec(rng.normal(0.0, ORIENTATION_NOISE, 3))
            * TRUE_ROTATION
            * Rotation.from_matrix(st.tip_rotation)
        )
        rows.append([t[k], *holds[which[k]], *p, *(q.as_quat() if quaternions else [])])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "p1", "p2", "p3", "x", "y", "z", *(["qx", "qy", "qz", "qw"] if quaternions else [])])
        w.writerows(rows)
    return path


def _errors(world_to_base, offset):
    t = np.array(world_to_base[:3])
    rot = Rotation.from_quat(world_to_base[3:])
    angle = (rot * TRUE_ROTATION.inv()).magnitude()
    return np.linalg.norm(t - TRUE_TRANSLATION), angle, np.linalg.norm(np.array(offset) - TRUE_OFFSET)


def test_known_transform_recovered_through_the_command(tmp_path, capsys):
    """Acceptance 5: within 0.1 mm and 0.1 deg (the offset within 0.1 mm), and inside the reported intervals."""
    data = emulated_recording(tmp_path / "reg.csv")
    out = tmp_path / "registration.yaml"
    # the emulated holds are static from their first sample: nothing to settle
    assert main(["register", str(data), "--settle", "0", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    dt, dang, do = _errors(s["world_to_base"], s["marker_offset"])
    assert dt < 1e-4 and math.degrees(dang) < 0.1 and do < 1e-4, (dt, math.degrees(dang), do)
    # the truth lies inside the reported 95 % intervals (a generous 3x: 18 coordinates are tested at once)
    t_err = np.abs(np.array(s["world_to_base"][:3]) - TRUE_TRANSLATION)
    o_err = np.abs(np.array(s["marker_offset"]) - TRUE_OFFSET)
    assert np.all(t_err < 3 * np.array(s["translation_ci95_m"])), (t_err, s["translation_ci95_m"])
    assert np.all(o_err < 3 * np.array(s["marker_offset_ci95_m"])), (o_err, s["marker_offset_ci95_m"])
    # the residual is the noise: per-sample RMS of a 3-vector with 0.1 mm per axis is sqrt(3) * 0.1 mm
    assert s["residual_rms_position_m"] == pytest.approx(math.sqrt(3) * POSITION_NOISE, rel=0.1)
    assert s["residual_rms_orientation_rad"] == pytest.approx(math.sqrt(3) * ORIENTATION_NOISE, rel=0.1)
    assert s["position_noise_m"] == pytest.approx(POSITION_NOISE, rel=0.1)
    # the parameter file: the two keys with their sizes; validated by the loader once SPECS declares them
    tree = yaml.safe_load(out.read_text())
    sensor = tree["/**"]["ros__parameters"]["sensor"]
    assert len(sensor["world_to_base"]) == 7 and len(sensor["marker_offset"]) == 3
    known = "sensor.world_to_base" in config.SPECS and "sensor.marker_offset" in config.SPECS
    loaded = config.load_file(out, known_only=known)
    assert loaded["sensor.world_to_base"] == pytest.approx(s["world_to_base"])


def test_text_report(tmp_path, capsys):
    data = emulated_recording(tmp_path / "reg.csv")
    assert main(["register", str(data)]) == 0
    text = capsys.readouterr().out
    assert "world_to_base" in text and "residual RMS" in text and " mm" in text and " deg" in text


def test_positions_only_start_from_align_vectors(tmp_path):
    """Without orientations the closed-form start is align_vectors on the positions; the fit still recovers the
    transform (positions only: the looser tolerance of fewer equations, still well under a millimetre)."""
    data = emulated_recording(tmp_path / "reg.csv", quaternions=False)
    holds = split_holds(load_recording(data), settle=0.0)
    assert holds.rotation is None and len(holds.count) == len(HOLDS)
    r = register(holds, controller_defaults())
    dt, dang, do = _errors(r.world_to_base, r.marker_offset)
    assert dt < 1e-3 and math.degrees(dang) < 0.5 and do < 1e-3, (dt, math.degrees(dang), do)


def _write(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


@pytest.mark.parametrize(
    ("case", "expect"),
    [
        ("missing", "without column(s) z"),
        ("partial_quaternion", "needs all of qx,qy,qz,qw"),
        ("nan", "is not finite"),
        ("one_hold", "held pressure set(s) found"),
        ("two_holds", "too few distinct poses"),
        ("empty", "no data rows"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, case, expect):
    full = emulated_recording(tmp_path / "full.csv")
    header, *rows = list(csv.reader(full.open()))
    if case == "missing":
        header, rows = header[:6] + header[7:], [r[:6] + r[7:] for r in rows]
    elif case == "partial_quaternion":
        header, rows = header[:-1], [r[:-1] for r in rows]
    elif case == "nan":
        rows[5][4] = "nan"
    elif case == "one_hold":
        rows = rows[:100]
    elif case == "two_holds":
        # two holds bent about one axis only (and the rest): the offset along the bending axis is not seen
        keep = [r for r in rows if tuple(float(v) for v in r[1:4]) in {(0, 0, 0), (1e5, 0, 0), (5e4, 0, 0)}]
        rows = keep
    elif case == "empty":
        rows = []
    data = _write(tmp_path / "bad.csv", header, rows)
    assert main(["register", str(data)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("softarm register: error:") and expect in err, err


def test_mcap_recording_gives_the_csv_fit(tmp_path):
    """The same samples as PoseStamped on /softarm/mocap/pose and pressures on /softarm/pressure_cmd give the CSV's
    fit (the rows are the same numbers, so the results agree to round-off)."""
    from softarm_ros.bag import BagWriter
    from softarm_ros.messages import encode
    from softarm_ros.messages.builders import pose_stamped, pressure_array

    data = emulated_recording(tmp_path / "reg.csv")
    rows = np.loadtxt(data, delimiter=",", skiprows=1)
    bag = tmp_path / "reg.mcap"
    with BagWriter(bag) as w:
        w.add_topic("/softarm/mocap/pose", "geometry_msgs/msg/PoseStamped")
        w.add_topic("/softarm/pressure_cmd", "std_msgs/msg/Float64MultiArray")
        last = None
        for r in rows:
            stamp = int(round(r[0] * 1e9))
            if last is None or np.any(r[1:4] != last):
                w.write(
                    "/softarm/pressure_cmd", encode("std_msgs/msg/Float64MultiArray", pressure_array(r[1:4])), stamp
                )
                last = r[1:4]
            pose = pose_stamped(stamp, "mocap_world", r[4:7], r[7:11])
            w.write("/softarm/mocap/pose", encode("geometry_msgs/msg/PoseStamped", pose), stamp + 1000)
    from_csv = register(split_holds(load_recording(data)), controller_defaults())
    from_mcap = register(split_holds(load_recording(bag)), controller_defaults())
    assert from_mcap.n_samples == from_csv.n_samples
    assert np.allclose(from_mcap.world_to_base, from_csv.world_to_base, atol=1e-9)
    assert np.allclose(from_mcap.marker_offset, from_csv.marker_offset, atol=1e-9)


def test_mcap_without_the_pose_topic_says_so(tmp_path, capsys):
    from softarm_ros.bag import BagWriter
    from softarm_ros.messages import encode
    from softarm_ros.messages.builders import pressure_array

    bag = tmp_path / "empty.mcap"
    with BagWriter(bag) as w:
        w.add_topic("/softarm/pressure_cmd", "std_msgs/msg/Float64MultiArray")
        w.write("/softarm/pressure_cmd", encode("std_msgs/msg/Float64MultiArray", pressure_array([0, 0, 0])), 1)
    assert main(["register", str(bag)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no marker poses on /softarm/mocap/pose" in err and "--pose-topic" in err, err


def test_a_wrong_arm_is_a_warning_and_wide_intervals(tmp_path, capsys):
    """A modulus 14 % low moves every static tip by millimetres: the report says the model does not describe the
    arm, and the intervals (from the hold means' scatter) widen to millimetres instead of claiming 0.1 mm."""
    data = emulated_recording(tmp_path / "reg.csv")
    assert main(["register", str(data), "--set", "arm.youngs_modulus=300000", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert any("do not describe" in w or "may not describe" in w for w in s["warnings"]), s["warnings"]
    assert s["residual_max_hold_position_m"] > 1e-3
    assert min(s["translation_ci95_m"]) > 1e-3

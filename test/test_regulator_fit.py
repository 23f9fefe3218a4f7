"""softarm calibrate --regulator: a known time constant and dead time are recovered from commanded against measured
pressures.

The measured pressures are the closed-form response of dp/dt = (p_cmd(t - Td) - p)/tau to a command held between
rows (a sum of delayed steps, each 1 - exp(-(t - t_k - Td)/tau)), built here from the formula alone, plus white
noise from a seeded numpy Generator. The tolerance is derived from the noise: the standard errors of tau and Td
from the closed form's own sensitivities (the Fisher information sigma^-2 S^T S).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from softarm_ros.calibrate.regulator import fit_regulator, load_pressures, respond
from softarm_ros.cli import main

TAU = 0.030  # s
DEAD_TIME = 0.005  # s
NOISE = 300.0  # Pa, white, on the measured pressures


def commands(t: np.ndarray) -> np.ndarray:
    """Steps on chambers 1 and 2, a chirp (0.5 to 15 Hz, updated every row) on chamber 3, Pa."""
    c = np.zeros((len(t), 3))
    c[:, 0] = np.where(t >= 0.2, 60e3, 0.0) - np.where(t >= 0.9, 40e3, 0.0) + np.where(t >= 1.5, 50e3, 0.0)
    c[:, 1] = 10e3 + np.where(t >= 0.45, 70e3, 0.0) - np.where(t >= 1.2, 80e3, 0.0)
    f0, f1, T = 0.5, 15.0, t[-1]
    phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / T * t**2)
    c[:, 2] = 50e3 + 20e3 * np.sin(phase)
    return c


def closed_form(t: np.ndarray, c: np.ndarray, tau: float, td: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The response (n, 3) from rest at c[0], and its derivatives by tau and by Td: every change of the held
    command at t_k is a step that starts at t_k + Td."""
    jumps = np.diff(c, axis=0)  # (n-1, 3), the step at t[1:]
    s = t[:, None] - (t[None, 1:] + td)  # (n, n-1): time since each delayed step
    on = s > 0
    e = np.where(on, np.exp(-np.where(on, s, 0.0) / tau), 0.0)
    p = c[0] + (np.where(on, 1.0 - e, 0.0)) @ jumps
    d_tau = (-e * np.where(on, s, 0.0) / tau**2) @ jumps
    d_td = (-e / tau) @ jumps
    return p, d_tau, d_td


def recording(path: Path, dt: float, seed: int = 3, duration: float = 2.0) -> tuple[Path, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = dt * np.arange(int(round(duration / dt)) + 1)
    c = commands(t)
    p, d_tau, d_td = closed_form(t, c, TAU, DEAD_TIME)
    meas = p + rng.normal(0.0, NOISE, p.shape)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "p1_cmd", "p2_cmd", "p3_cmd", "p1", "p2", "p3"])
        w.writerows(np.column_stack([t, c, meas]).tolist())
    # standard errors from the Fisher information of tau and Td (the initial pressures known: they are at rest)
    S = np.column_stack([d_tau.ravel(), d_td.ravel()])
    se = NOISE * np.sqrt(np.diag(np.linalg.inv(S.T @ S)))
    return path, se, t


def test_recursion_is_the_closed_form_without_noise():
    """The exact recursion (lfilter) against the sum of delayed steps, for a whole and a fractional dead time."""
    for dt, td in ((1e-3, 0.005), (1 / 300, 0.005), (1e-3, 0.0)):
        t = dt * np.arange(int(round(1.0 / dt)) + 1)
        c = commands(t)
        p, _, _ = closed_form(t, c, TAU, td)
        assert np.max(np.abs(respond(c, c[0], dt, TAU, td) - p)) < 1e-6


@pytest.mark.parametrize("rate", [1000.0, 300.0])  # 300 Hz: the dead time is 1.5 rows
def test_known_tau_and_dead_time_recovered(tmp_path, capsys, rate):
    """tau = 30 ms and Td = 5 ms within four standard errors derived from the noise (the Fisher information), and
    the reported 95 % interval is 1.96 standard errors within 15 %."""
    data, se, _ = recording(tmp_path / "p.csv", 1.0 / rate)
    out = tmp_path / "regulator.yaml"
    assert main(["calibrate", "--regulator", str(data), "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    tau = s["parameters"]["regulator.time_constant"]
    td = s["parameters"]["regulator.dead_time"]
    assert abs(tau["value"] - TAU) < 4 * se[0], (tau, se)
    assert abs(td["value"] - DEAD_TIME) < 4 * se[1], (td, se)
    # the tolerance is tight: a few tenths of a millisecond at this noise
    assert 4 * se[0] < 1e-3 and 4 * se[1] < 1e-3, se
    for entry, sigma in ((tau, se[0]), (td, se[1])):
        half = 0.5 * (entry["ci95"][1] - entry["ci95"][0])
        assert half == pytest.approx(1.96 * sigma, rel=0.15), (half, sigma)
    assert s["residual_rms_pa"] == pytest.approx(NOISE, rel=0.05)
    assert s["residual_rms_ideal_pa"] > 3 * NOISE  # the ideal regulator does not describe these data
    assert s["warnings"] == [] and [c["commanded"] for c in s["chambers"]] == [True, True, True]
    tree = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]["regulator"]
    assert tree["time_constant"] == pytest.approx(tau["value"]) and tree["dead_time"] == pytest.approx(td["value"])


def test_uneven_rows_are_resampled(tmp_path):
    data, se, t = recording(tmp_path / "p.csv", 1e-3)
    rows = list(csv.reader(data.open()))
    rng = np.random.default_rng(5)
    for r in rows[1:]:
        r[0] = repr(float(r[0]) + rng.uniform(-5e-5, 5e-5))  # 5 % jitter of the stamps
    with data.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    rec = load_pressures(data)
    assert rec.notes and "resampled" in rec.notes[0]
    r = fit_regulator(rec)
    assert abs(r.time_constant - TAU) < 1e-3 and abs(r.dead_time - DEAD_TIME) < 1e-3


@pytest.mark.parametrize(
    ("case", "expect"),
    [
        ("missing", "without column(s) p3_cmd"),
        ("nan", "is not finite"),
        ("constant", "never change"),
        ("short", "at least 10 rows"),
        ("with_fit", "drop --fit"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, case, expect):
    data, _, _ = recording(tmp_path / "p.csv", 1e-3, duration=0.5)
    header, *rows = list(csv.reader(data.open()))
    extra: list[str] = []
    if case == "missing":
        header, rows = header[:3] + header[4:], [r[:3] + r[4:] for r in rows]
    elif case == "nan":
        rows[7][5] = "nan"
    elif case == "constant":
        for r in rows:
            r[1:4] = ["1000", "1000", "1000"]
    elif case == "short":
        rows = rows[:5]
    elif case == "with_fit":
        extra = ["--fit", "arm.viscosity"]
    with data.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    assert main(["calibrate", "--regulator", str(data), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("softarm calibrate: error:") and expect in err, err


def test_calibrate_without_fit_or_regulator_says_so(tmp_path, capsys):
    data, _, _ = recording(tmp_path / "p.csv", 1e-3, duration=0.5)
    assert main(["calibrate", str(data)]) == 2
    assert "--fit KEY... is required" in capsys.readouterr().err


def test_text_report(tmp_path, capsys):
    data, _, _ = recording(tmp_path / "p.csv", 1e-3)
    assert main(["calibrate", "--regulator", str(data)]) == 0
    text = capsys.readouterr().out
    assert "regulator.time_constant" in text and "regulator.dead_time" in text and "ms" in text
    assert math.isfinite(float(text.split("residual RMS ")[1].split()[0]))


def test_mcap_recording_gives_the_csv_fit(tmp_path):
    """/softarm/pressure_cmd and /softarm/pressure_measured in an MCAP file: each measured message a row at its log
    time with the latest command; the same rows as the CSV give the same fit."""
    from softarm_ros.bag import BagWriter
    from softarm_ros.messages import encode
    from softarm_ros.messages.builders import pressure_array

    data, _, _ = recording(tmp_path / "p.csv", 1e-3)
    rows = np.loadtxt(data, delimiter=",", skiprows=1)
    bag = tmp_path / "p.mcap"
    kind = "std_msgs/msg/Float64MultiArray"
    with BagWriter(bag) as w:
        w.add_topic("/softarm/pressure_cmd", kind)
        w.add_topic("/softarm/pressure_measured", kind)
        for r in rows:
            stamp = int(round(r[0] * 1e9))
            w.write("/softarm/pressure_cmd", encode(kind, pressure_array(r[1:4])), stamp)
            w.write("/softarm/pressure_measured", encode(kind, pressure_array(r[4:7])), stamp + 1)
    a = fit_regulator(load_pressures(data))
    b = fit_regulator(load_pressures(bag))
    assert b.time_constant == pytest.approx(a.time_constant, abs=1e-7)
    assert b.dead_time == pytest.approx(a.dead_time, abs=1e-7)


def test_a_regulator_that_differs_is_a_warning(tmp_path):
    """Chamber 2's regulator at 45 ms: the joint fit is a compromise, chamber 2 alone finds its own time constant
    (within four of its standard errors' worth, 1 ms here) and the report names it."""
    dt = 1e-3
    rng = np.random.default_rng(11)
    t = dt * np.arange(2001)
    c = commands(t)
    p = np.column_stack([closed_form(t, c[:, [j]], tau, DEAD_TIME)[0][:, 0] for j, tau in enumerate((TAU, 0.045, TAU))])
    path = tmp_path / "p.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "p1_cmd", "p2_cmd", "p3_cmd", "p1", "p2", "p3"])
        w.writerows(np.column_stack([t, c, p + rng.normal(0.0, NOISE, p.shape)]).tolist())
    r = fit_regulator(load_pressures(path))
    assert abs(r.chambers[1]["time_constant"] - 0.045) < 1e-3
    assert abs(r.chambers[0]["time_constant"] - TAU) < 1e-3
    assert any(w.startswith("chamber 2's regulator differs: time constant") for w in r.warnings), r.warnings

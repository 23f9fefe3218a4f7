"""Issue 25 (in one process): the twin beside the real-arm loop (docs/model.md, "The twin").

The plant is config/scenarios/real_arm_setpoint.yaml's (emulated capture 120 Hz, 0.1 mm / 0.05 deg, 5 ms; regulators
30 ms + 5 ms dead time; the hardware gains on ``feedback: measured``), with ``twin.enabled``. References: the plant's
own parameters (the mismatch set with ``--set plant.arm.*``, which the controller's nominal model does not see),
the scheduled faults' kinds, chambers and times, and the sensor's noise (``sensor.position_noise``).
"""

from __future__ import annotations

import json
import re
import subprocess

import pytest
from hil_util import SOFTARM

from softarm_ros.bench.real_arm import figures
from softarm_ros.paths import config_path
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import scenario_from_text

SCENARIO = config_path("scenarios/real_arm_setpoint.yaml")
# the mismatch: the plant's stiffness +20 %, viscosity +50 %, tip mass +25 % (nominal 350 kPa, 1500 Pa s,
# 0.2 kg, config/arm.yaml)
MISMATCH = ["plant.arm.youngs_modulus=420000", "plant.arm.viscosity=2250", "plant.arm.tip_mass=0.25"]


def _run(duration: float, faults: str | None = None, sets: tuple[str, ...] = ()):
    text = re.sub(r"^duration: .*$", f"duration: {duration}", SCENARIO.read_text(encoding="utf-8"), flags=re.M)
    if faults:
        text += f"\nfaults: {faults}\n"
    scenario = scenario_from_text(text, SCENARIO, ["twin.enabled=true", *MISMATCH, *sets])
    result = run_scenario(scenario)
    return scenario, result, result.extra["twin"]


def test_the_twin_learns_the_mismatched_arm_and_the_loop_tracks_it():
    """Acceptance 1: RMS <= 0.5 mm from the first step on (0.55 mm without the twin, measured), end-of-hold mean
    error <= 0.05 mm, the stiffness and the tip mass within 3 % of the plant's after 10 s."""
    scenario, result, twin = _run(10.0)
    f = figures(scenario, result)
    print(f"\ntwin, mismatched arm: {f}\n{json.dumps(twin['parameters'])}")
    assert f["rms_mm"] <= 0.5, f
    assert max(abs(e) for e in f["end_of_hold_mean_error_mm"]) <= 0.05, f
    E = twin["parameters"]["arm.youngs_modulus"]
    m = twin["parameters"]["arm.tip_mass"]
    assert abs(E["value"] / 420e3 - 1.0) <= 0.03, E
    assert abs(m["value"] / 0.25 - 1.0) <= 0.03, m
    assert E["ci95"][0] < E["value"] < E["ci95"][1]
    assert twin["parameters"]["arm.viscosity"]["identified"] is False  # said, not handed to the controller
    assert twin["faults"] == [], twin["faults"]  # the mismatch is not a fault


FAULTS = [
    # (faults, kind, chamber, bound on the detection delay, s): acceptance 2
    ("[{t: 4.0, kind: leak, chamber: 2, fraction: 0.2}]", "leak", 2, 0.5),
    ("[{t: 4.0, kind: payload, mass: 0.1}]", "payload", 0, 2.0),
    ("[{t: 4.0, kind: stuck_regulator, chamber: 1}]", "stuck_regulator", 1, 0.5),
    ("[{t: 4.0, kind: sensor_freeze}]", "sensor_freeze", 0, 0.5),
    ("[{t: 4.0, kind: marker_slip, offset: [0.002, 0.0, 0.0]}]", "marker_slip", 0, 0.5),
]


@pytest.mark.parametrize("faults, kind, chamber, bound", FAULTS, ids=[f[1] for f in FAULTS])
def test_each_fault_is_named_with_its_chamber_in_time_and_nothing_else(faults, kind, chamber, bound):
    """Acceptance 2, on the mismatched arm: the fault named (kind, chamber) within its bound after t = 4 s, and no
    other fault named. A payload's mass is what the fit took up within 2 s (0.1 kg: within 30 %); a stuck
    regulator vents the loop."""
    scenario, result, twin = _run(6.0, faults)
    named = twin["faults"]
    print(f"\n{kind}: {named}")
    assert len(named) == 1, named
    (f,) = named
    assert f["kind"] == kind and f.get("chamber", 0) == chamber, f
    assert 4.0 <= f["t_detected"] <= 4.0 + bound, f
    assert f["t_fault"] == 4.0
    assert twin["scheduled"][0]["t_detected"] == f["t_detected"]
    if kind == "payload":
        assert abs(f["value"] - 0.1) <= 0.03, f
    if kind == "stuck_regulator":
        after = [row for row in result.rows if row[0] > f["t_detected"] + 0.01]
        cmd = [result.columns.index(f"p{i}_cmd") for i in (1, 2, 3)]
        assert after and all(row[c] == 0.0 for row in after for c in cmd)  # vented: zero commanded


def test_without_mismatch_or_faults_the_residual_is_at_the_sensor_noise():
    """Acceptance 4: the matched arm, no fault: in the holds the axial residual's RMS is 1 of its own standard
    deviations (0.7-1.5: the sensor's noise, nothing the model leaves), the lateral one within 1.5
    sensor.position_noise (the moves: docs/model.md, "The twin")."""
    text = re.sub(r"^duration: .*$", "duration: 6.0", SCENARIO.read_text(encoding="utf-8"), flags=re.M)
    result = run_scenario(scenario_from_text(text, SCENARIO, ["twin.enabled=true"]))
    twin = result.extra["twin"]
    r = twin["residual"]
    print(f"\nmatched arm: residual {r}")
    assert r["poses_modelled"] > 400  # the holds of 6 s at 120 Hz (the moves are counted apart)
    assert 0.7 <= r["axial_rms_std"] <= 1.5, r
    assert r["lateral_rms_m"] <= 1.5 * r["position_noise_m"], r
    assert twin["faults"] == []


def test_simulate_summary_writes_the_twin_as_json(tmp_path):
    """Item 4: ``softarm simulate --summary F.json`` with ``--set twin.enabled=true``: the parameters with their
    intervals and the faults (kind, chamber, t_fault, t_detected) in the issue's form; a fault is said on stderr."""
    scenario = tmp_path / "leak.yaml"
    text = re.sub(r"^duration: .*$", "duration: 5.0", SCENARIO.read_text(encoding="utf-8"), flags=re.M)
    scenario.write_text(text + "\nfaults: [{t: 4.0, kind: leak, chamber: 2, fraction: 0.2}]\n", encoding="utf-8")
    out = tmp_path / "summary.json"
    proc = subprocess.run(
        [SOFTARM, "simulate", str(scenario), "--set", "twin.enabled=true", "--summary", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "twin: WARN: leak in chamber 2 at t = 4.1" in proc.stderr, proc.stderr
    summary = json.loads(out.read_text(encoding="utf-8"))
    params = summary["twin"]["parameters"]
    assert set(params) >= {"arm.youngs_modulus", "arm.tip_mass"}
    lo, hi = params["arm.youngs_modulus"]["ci95"]
    assert lo < 350e3 < hi or abs(params["arm.youngs_modulus"]["value"] / 350e3 - 1) < 0.03
    (fault,) = summary["twin"]["faults"]
    assert (fault["kind"], fault["chamber"], fault["t_fault"]) == ("leak", 2, 4.0)
    assert 4.0 <= fault["t_detected"] <= 4.5
    assert summary["steps"] == 5000 and summary["feedback"]["fused"] > 500


@pytest.mark.long
def test_120s_of_a_double_sine_with_noise_names_no_fault():
    """Acceptance 3: 120 s of config/scenarios/real_arm_double_sine.yaml on the mismatched arm: no fault named."""
    path = config_path("scenarios/real_arm_double_sine.yaml")
    text = re.sub(r"^duration: .*$", "duration: 120.0", path.read_text(encoding="utf-8"), flags=re.M)
    result = run_scenario(scenario_from_text(text, path, ["twin.enabled=true", *MISMATCH]))
    twin = result.extra["twin"]
    print(f"\n120 s double sine: {twin['parameters']}, residual {twin['residual']}")
    assert twin["faults"] == [], twin["faults"]


@pytest.mark.long  # 8-10 s of runs: make long (make test's 10 minutes)
def test_the_offline_twin_on_a_recording_gives_the_live_runs_parameters_and_faults(tmp_path):
    """Acceptance 5: ``softarm simulate --out`` of the mismatched arm with a leak, live twin in ``--summary``; then
    ``softarm twin RECORDING.mcap --json`` on that file (the same code, fed only what a real arm gives): the same
    parameters (to 1e-9) and the same faults at the same times."""
    scenario = tmp_path / "leak.yaml"
    text = re.sub(r"^duration: .*$", "duration: 5.0", SCENARIO.read_text(encoding="utf-8"), flags=re.M)
    scenario.write_text(text + "\nfaults: [{t: 4.0, kind: leak, chamber: 2, fraction: 0.2}]\n", encoding="utf-8")
    sets = [a for s in ["twin.enabled=true", *MISMATCH] for a in ("--set", s)]
    live = subprocess.run(
        [SOFTARM, "simulate", str(scenario), *sets, "--out", "run.mcap", "--summary", "live.json", "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert live.returncode == 0, live.stderr
    offline = subprocess.run(
        [SOFTARM, "twin", "run.mcap", "--json"], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert offline.returncode == 0, offline.stderr
    a = json.loads((tmp_path / "live.json").read_text(encoding="utf-8"))["twin"]
    b = json.loads(offline.stdout)
    for key, p in a["parameters"].items():
        assert b["parameters"][key]["value"] == pytest.approx(p["value"], rel=1e-9), key
        assert b["parameters"][key]["ci95"] == pytest.approx(p["ci95"], rel=1e-9), key
    assert [(f["kind"], f.get("chamber"), f["t_detected"]) for f in b["faults"]] == [
        (f["kind"], f.get("chamber"), f["t_detected"]) for f in a["faults"]
    ]
    assert [f["kind"] for f in a["faults"]] == ["leak"]
    report = subprocess.run([SOFTARM, "twin", "run.mcap"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert "WARN fault  leak in chamber 2 at t = 4.1" in report.stdout, report.stdout

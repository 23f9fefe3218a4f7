"""``softarm calibrate`` (issue 14, acceptance 2-5): parameters fitted back from data the model made.

Data are generated here with the engine's own calls (``statics``; ``reset``/``step`` with the time-series
CSV's hold semantics written out independently of the loader), with perturbed parameters and 0.05 mm of
Gaussian noise; the fit starts from Table 3's values. Recovery within 2 % (5 % for the viscosity) and 95 %
intervals that contain the truth are what a correct fit gives at this noise; identifiability warnings,
an MCAP round trip through ``softarm simulate``/``compare`` and bad data close the list.
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import t as t_dist

from softarm_ros.bag import BagReader
from softarm_ros.calibrate import evaluate_many, fit, load_data, parse_keys, predict
from softarm_ros.cli import main
from softarm_ros.config import defaults, load_file
from softarm_ros.model import CosseratArm
from softarm_ros.paths import config_path

SOFTARM = str(Path(sys.executable).parent / "softarm")
NOISE = 5e-5  # m, 0.05 mm
STATIC_PRESSURES = [
    [0, 0, 0],
    [30e3, 0, 0],
    [0, 30e3, 0],
    [0, 0, 30e3],
    [0, 40e3, 40e3],
    [20e3, 20e3, 20e3],
    [50e3, 10e3, 0],
    [0, 60e3, 20e3],
]


def _write(path: Path, header: str, rows) -> Path:
    path.write_text(header + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in rows) + "\n")
    return path


def static_csv(tmp_path: Path, truth: dict, pressures=STATIC_PRESSURES, seed: int = 1, name="static.csv") -> Path:
    p = {**defaults(), **truth}
    arm = CosseratArm.from_config(p)
    rng = np.random.default_rng(seed)
    rows = [[*pr, *(arm.statics(pr).state.tip_position + rng.normal(0.0, NOISE, 3))] for pr in pressures]
    return _write(tmp_path / name, "p1,p2,p3,x,y,z", rows)


def series_csv(tmp_path: Path, truth: dict, dt: float, n: int, step_at: int, seed: int = 2) -> Path:
    """A step response: row k = (t_k, the pressure held over t_k -> t_k+1, the tip at t_k); row 0 at rest.

    After the first 20 rows only every second row is kept: the rows are unevenly spaced.
    """
    p = {**defaults(), **truth, "solver.dt": dt}
    arm = CosseratArm.from_config(p)
    rng = np.random.default_rng(seed)

    def pressure(k: int) -> list[float]:
        return [0.0, 0.0, 0.0] if k < step_at else [30e3, 30e3, 30e3]

    res = arm.reset(pressure(0))
    rows = []
    for k in range(n + 1):
        if k < 20 or k % 2 == 0:
            rows.append([k * dt, *pressure(k), *(res.state.tip_position + rng.normal(0.0, NOISE, 3))])
        res = arm.step(pressure(k))
    return _write(tmp_path / "series.csv", "t,p1,p2,p3,x,y,z", rows)


def _fit(paths, keys, sets: dict | None = None, starts: int = 1, workers: int = 1):
    params = {**defaults(), **(sets or {})}
    return fit(load_data(paths, params), parse_keys(keys, params), params, starts=starts, workers=workers)


def _contains(p, true: float, dof: int, level: float = 0.95) -> bool:
    """Is the truth inside the fit's interval, the reported 95 % one rescaled to ``level``?"""
    lo, hi = p.ci95_values()
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * t_dist.ppf(0.5 + level / 2, dof) / t_dist.ppf(0.975, dof)
    return mid - half <= true <= mid + half


def _check_recovery(result, truth: dict, tol: dict) -> None:
    """Within tolerance, and inside the interval. One draw falls outside a correct 95 % interval one time in
    twenty (per parameter), so a single fit is held to the 99.9 % interval (the same standard error, t
    quantile 3.3 instead of 2.0); the 95 % coverage itself is measured over 40 draws in the long test."""
    dof = result.n_residuals - len(result.parameters)
    for p in result.parameters:
        true = truth[p.key.name]
        assert abs(p.value / true - 1.0) < tol.get(p.key.name, 0.02), (p.key.text, p.value, true)
        assert _contains(p, true, dof, 0.999), (p.key.text, p.ci95_values(), true)


STATIC_TRUTH = {"arm.youngs_modulus": 402.5e3, "arm.chamber_offset": 0.027, "arm.tip_mass": 0.25}


def _noise_rms(seed: int, n: int) -> float:
    """RMS over the points of |noise| as drawn by static_csv / series_csv with this seed."""
    rng = np.random.default_rng(seed)
    noise = np.array([rng.normal(0.0, NOISE, 3) for _ in range(n)])
    return float(np.sqrt(np.mean(np.sum(noise**2, axis=1))))


def test_static_recovery_of_e_chamber_offset_and_tip_mass(tmp_path):
    data = static_csv(tmp_path, STATIC_TRUTH, seed=1)
    result = _fit([data], list(STATIC_TRUTH))
    _check_recovery(result, STATIC_TRUTH, {})
    s = result.summary()
    assert s["residual_rms_before_m"] > 10 * s["residual_rms_after_m"]
    # the optimum is at least as good as the truth (whose residual is the noise), and cannot absorb much of
    # the noise with 3 parameters against 24 coordinates
    noise = _noise_rms(1, len(STATIC_PRESSURES))
    assert 0.8 * noise < s["residual_rms_after_m"] <= noise * (1 + 1e-6)
    assert s["n_points"] == len(STATIC_PRESSURES) and not s["warnings"]


@pytest.mark.long
def test_static_intervals_cover_the_truth_95_percent_of_the_time(tmp_path):
    """Coverage of the 95 % intervals over 40 noise draws: 38 expected, at least 34 (3 binomial sigmas)."""
    hits = dict.fromkeys(STATIC_TRUTH, 0)
    for seed in range(100, 140):
        result = _fit([static_csv(tmp_path, STATIC_TRUTH, seed=seed)], list(STATIC_TRUTH))
        dof = result.n_residuals - len(result.parameters)
        for p in result.parameters:
            hits[p.key.name] += _contains(p, STATIC_TRUTH[p.key.name], dof)
    assert all(34 <= h <= 40 for h in hits.values()), hits


def test_time_series_recovery_of_e_and_viscosity(tmp_path):
    truth = {"arm.youngs_modulus": 385e3, "arm.viscosity": 1800.0}
    dt = 0.002  # coarse, for speed: the fit uses the same solver.dt as the data
    data = series_csv(tmp_path, truth, dt=dt, n=60, step_at=2)
    result = _fit([data], list(truth), sets={"solver.dt": dt})
    _check_recovery(result, truth, {"arm.viscosity": 0.05})
    assert result.summary()["residual_rms_after_m"] < 1.2 * np.sqrt(3) * NOISE


def test_e_with_i11_from_pure_bending_is_flagged_and_has_no_tight_interval(tmp_path):
    """A weightless arm bent about x only (P2 = -P3): no extension, so only E * I11 is seen."""
    light = {"arm.gravity": [0.0, 0.0, 0.0], "arm.tip_mass": 0.0}
    data = static_csv(
        tmp_path,
        {**light, "arm.youngs_modulus": 402.5e3},
        pressures=[[0, p, -p] for p in (10e3, 20e3, 30e3, 40e3, -20e3)],
    )
    result = _fit([data], ["arm.youngs_modulus", "arm.second_moment[0]"], sets=light)
    text = " ".join(result.warnings)
    assert "cannot be told apart" in text and "E*I" in text
    for p in result.parameters:
        ci = p.ci95_values()
        assert ci is None or (ci[1] - ci[0]) > abs(p.value), (p.key.text, ci)
    s = result.summary()
    assert abs(s["correlations"]["arm.youngs_modulus"]["arm.second_moment[0]"]) > 0.95


def test_viscosity_from_static_data_is_flagged_not_identified(tmp_path):
    data = static_csv(tmp_path, {"arm.youngs_modulus": 402.5e3}, pressures=STATIC_PRESSURES[:4])
    result = _fit([data], ["arm.youngs_modulus", "arm.viscosity"])
    visc = next(p for p in result.parameters if p.key.name == "arm.viscosity")
    assert visc.ci95 is None and not visc.identified and visc.value == 1500.0
    assert any("arm.viscosity" in w and "time series" in w for w in result.warnings)
    assert result.summary()["parameters"]["arm.viscosity"]["ci95"] is None


def test_evaluate_many_in_spawned_processes_equals_this_process(tmp_path):
    data = load_data([static_csv(tmp_path, {}, pressures=STATIC_PRESSURES[:3])], defaults())
    sets = [{**defaults(), "arm.youngs_modulus": e} for e in (300e3, 350e3, 400e3)]
    import functools

    fn = functools.partial(predict, data)
    here = evaluate_many(fn, sets, workers=1)
    pool = evaluate_many(fn, sets, workers=2)
    with ThreadPoolExecutor(2) as ex:  # the seam a Dask client's get_executor() plugs into
        seam = evaluate_many(fn, sets, executor=ex)
    for a, b, c in zip(here, pool, seam):
        assert np.array_equal(a.positions, b.positions) and np.array_equal(a.positions, c.positions)
    assert here[0].positions[1, 0] > here[2].positions[1, 0] > 0  # a softer arm bends further


def _softarm(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([SOFTARM, *map(str, args)], capture_output=True, text=True, timeout=600)


def test_mcap_recording_is_calibrated_back_and_compare_improves(tmp_path):
    plant_e = 420e3
    scenario = tmp_path / "open.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "duration": 0.1,
                "plant": {"arm.youngs_modulus": plant_e},
                "pressure": [{"t": 0.0, "value": [0.0, 0.0, 0.0]}, {"t": 0.01, "value": [30e3, 10e3, 10e3]}],
            }
        )
    )
    bag = tmp_path / "run.mcap"
    proc = _softarm("simulate", scenario, "--out", bag, "--quiet")
    assert proc.returncode == 0, proc.stderr
    fitted = tmp_path / "fitted.yaml"
    fig = tmp_path / "fit.png"
    proc = _softarm(
        "calibrate", bag, "--fit", "arm.youngs_modulus", "--starts", "1", "--out", fitted, "--report", fig, "--json"
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    e = report["parameters"]["arm.youngs_modulus"]
    assert e["initial"] == 350e3 and abs(e["value"] / plant_e - 1.0) < 1e-3
    assert report["residual_rms_after_m"] < 1e-2 * report["residual_rms_before_m"]
    assert fig.stat().st_size > 10_000
    # a ROS parameter file the package loads (nodes: --params-file; compare/statics: --config)
    doc = yaml.safe_load(fitted.read_text())
    assert set(doc) == {"/**"} and "arm" in doc["/**"]["ros__parameters"]
    assert load_file(fitted)["arm.youngs_modulus"] == pytest.approx(e["value"])

    def rms(config: Path) -> float:
        proc = _softarm("compare", bag, "--config", config, "--json")
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)["rms_m"]

    with_defaults, with_fit = rms(config_path("arm.yaml")), rms(fitted)
    assert with_fit < 1e-2 * with_defaults, (with_fit, with_defaults)
    # softarm simulate --config loads it too (the scenario's plant: section still wins for the plant)
    short = tmp_path / "short.yaml"
    short.write_text(yaml.safe_dump({"duration": 0.005, "pressure": [{"t": 0.0, "value": [0.0, 0.0, 0.0]}]}))
    proc = _softarm("simulate", short, "--config", fitted, "--out", tmp_path / "short.mcap", "--quiet")
    assert proc.returncode == 0, proc.stderr
    with BagReader(tmp_path / "short.mcap") as reader:
        plant = yaml.safe_load(reader.metadata_dict("softarm_plant")["parameters"])
    assert plant["arm.youngs_modulus"] == pytest.approx(e["value"])


# ------------------------------------------------------------------ bad data (acceptance 5)
def _error(capsys, *args: object) -> str:
    status = main(["calibrate", *map(str, args)])
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def good(tmp_path: Path) -> Path:
    return static_csv(tmp_path, {}, pressures=STATIC_PRESSURES[:4], name="good.csv")


def test_bad_data_is_one_line_and_exit_2(tmp_path, capsys, good):
    e = "arm.youngs_modulus"
    missing = tmp_path / "missing.csv"
    missing.write_text("p1,p2,p3,x,z\n0,0,0,0,0.17\n")
    assert "column(s) y" in _error(capsys, missing, "--fit", e)
    nan = tmp_path / "nan.csv"
    nan.write_text(good.read_text() + "1000,0,0,nan,0,0.17\n")
    assert "row 6, column x" in _error(capsys, nan, "--fit", e)
    text = tmp_path / "text.csv"
    text.write_text("p1,p2,p3,x,y,z\n0,0,zero,0,0,0.17\n")
    assert "column p3: 'zero' is not a number" in _error(capsys, text, "--fit", e)
    back = tmp_path / "back.csv"
    back.write_text("t,p1,p2,p3,x,y,z\n0,0,0,0,0,0,0.17\n0.01,0,0,0,0,0,0.17\n0.01,0,0,0,0,0,0.17\n")
    assert "times must increase: row 4" in _error(capsys, back, "--fit", e)
    one = tmp_path / "one.csv"
    one.write_text("p1,p2,p3,x,y,z\n0,0,0,0,0,0.17\n")
    assert "too few points" in _error(capsys, one, "--fit", e, "arm.chamber_offset", "arm.tip_mass", "arm.density")
    assert "only arm.* parameters" in _error(capsys, good, "--fit", "solver.dt")
    assert "only arm.* parameters" in _error(capsys, good, "--fit", "controller.saturation")
    assert "unknown parameter" in _error(capsys, good, "--fit", "arm.stiffness")
    assert "index out of range" in _error(capsys, good, "--fit", "arm.second_moment[3]")
    assert "is a scalar" in _error(capsys, good, "--fit", "arm.youngs_modulus[0]")
    assert "no such file" in _error(capsys, tmp_path / "nope.mcap", "--fit", e)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    assert "junk.mcap" in _error(capsys, junk, "--fit", e)


def test_bad_key_from_the_console_script_is_one_line(good):
    proc = _softarm("calibrate", good, "--fit", "simulator.mode")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("softarm calibrate: error: --fit 'simulator.mode'")


def test_static_csv_with_a_known_tip_force(tmp_path):
    """fx,fy,fz columns are a known tip force on each equilibrium: fitting without it would be biased."""
    from softarm_ros.model import Wrench

    truth = {"arm.youngs_modulus": 402.5e3}
    arm = CosseratArm.from_config({**defaults(), **truth})
    rng = np.random.default_rng(4)
    rows = []
    for pr, f in zip(STATIC_PRESSURES[:5], ([0.5, 0, 0], [0, -0.5, 1.0], [0, 0, -2.0], [1.0, 1.0, 0], [0, 0, 0])):
        r = arm.statics(pr, Wrench(tuple(f))).state.tip_position + rng.normal(0.0, NOISE, 3)
        rows.append([*pr, *r, *f])
    data = _write(tmp_path / "forced.csv", "p1,p2,p3,x,y,z,fx,fy,fz", rows)
    _check_recovery(_fit([data], list(truth)), truth, {})


@pytest.mark.long
def test_static_fit_is_robust_to_a_far_starting_point(tmp_path):
    """Starting at E / 2.3, d x 1.7 and m_t / 2.5 of the truth, the three starts all reach the same optimum."""
    data = static_csv(tmp_path, STATIC_TRUTH, seed=1)
    far = {"arm.youngs_modulus": 175e3, "arm.chamber_offset": 0.045, "arm.tip_mass": 0.1}
    result = _fit([data], list(STATIC_TRUTH), sets=far, starts=3, workers=None)
    _check_recovery(result, STATIC_TRUTH, {})
    costs = [s["cost"] for s in result.starts]
    assert max(costs) < 1.001 * min(costs), costs


def test_calibrate_on_the_sweeps_dask_cluster_gives_the_in_process_fit(tmp_path):
    """``--workers 2`` runs the model evaluations on a local Dask cluster (the sweep's engine, docs/sweep.md)."""
    from softarm_ros.cli import main

    data = static_csv(tmp_path, {"arm.youngs_modulus": 402.5e3}, pressures=STATIC_PRESSURES[:4])
    fits = []
    for workers in ("1", "2"):
        out = tmp_path / f"fitted{workers}.yaml"
        assert (
            main(
                [
                    "calibrate",
                    str(data),
                    "--fit",
                    "arm.youngs_modulus",
                    "--starts",
                    "1",
                    "--workers",
                    workers,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        fits.append(load_file(out)["arm.youngs_modulus"])
    assert fits[0] == pytest.approx(402.5e3, rel=0.02)
    assert fits[1] == fits[0]  # the same evaluations, elsewhere: the same fit to the last bit

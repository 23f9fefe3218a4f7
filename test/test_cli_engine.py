"""The engine's command line: `softarm statics --json` and one-line errors with exit status 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SOFTARM = [str(Path(sys.executable).with_name("softarm"))]


def run(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(SOFTARM + list(args), capture_output=True, text=True, timeout=120, **kw)


def test_statics_json_matches_closed_form_arc():
    p = run(
        "statics",
        "--pressure",
        "0",
        "40000",
        "40000",
        "--set",
        "arm.gravity=[0, 0, 0]",
        "--set",
        "arm.tip_mass=0",
        "--json",
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["converged"] and out["residual"] < 1e-8 and out["iterations"] >= 0
    np.testing.assert_allclose(out["tip_position"], [-5.80722e-3, 0.0, 190.22739e-3], atol=1e-5)
    assert len(out["backbone"]) == 21 and out["backbone"][0] == [0.0, 0.0, 0.0]
    # the arc bends about -y by kappa L0 (docs/model.md number 2): q = [0, -sin(kappa L0 / 2), 0, cos(kappa L0 / 2)]
    half = 0.5 * 0.3590392 * 0.17
    np.testing.assert_allclose(out["tip_quaternion"], [0.0, -np.sin(half), 0.0, np.cos(half)], atol=1e-6)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "arm.youngs_modulus=nan"], ["arm.youngs_modulus", "(0, inf)"]),
        (["--set", "arm.density=.inf"], ["arm.density", "finite"]),
        (["--set", "arm.viscosity=-5"], ["arm.viscosity", "[0, inf)"]),
        (["--set", "arm.length=-0.17"], ["arm.length", "(0, inf)"]),
        (["--set", "solver.n_nodes=1"], ["solver.n_nodes", "[2, 10000]"]),
        (["--set", "solver.alpha=-0.7"], ["solver.alpha", "[-0.5, 0]"]),
        (["--set", "solver.alpha=0.1"], ["solver.alpha", "[-0.5, 0]"]),
        (["--set", "arm.gravity=[0, 0]"], ["arm.gravity", "3 finite numbers"]),
        (["--set", "arm.no_such_key=1"], ["unknown parameter", "arm.no_such_key"]),
        (["--set", "novalue"], ["KEY=VALUE"]),
    ],
)
def test_bad_parameters_one_line_error_exit_2(args, words):
    p = run("statics", "--pressure", "0", "0", "0", *args)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, p.stderr
    for w in words:
        assert w in lines[0]


def test_bad_config_file_names_key_and_range(tmp_path):
    bad = tmp_path / "arm.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    arm:\n      poisson_ratio: 0.7\n")
    p = run("statics", "--pressure", "0", "0", "0", "--config", str(bad))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "arm.poisson_ratio = 0.7" in p.stderr and "(-1, 0.5]" in p.stderr
    bad.write_text("not: [valid")
    p = run("statics", "--pressure", "0", "0", "0", "--config", str(bad))
    assert p.returncode == 2 and "not valid YAML" in p.stderr and "Traceback" not in p.stderr


def test_nan_pressure_is_refused():
    p = run("statics", "--pressure", "0", "nan", "0")
    assert p.returncode == 2 and "--pressure" in p.stderr and "Traceback" not in p.stderr


def test_bench_prints_json_with_real_time_factor():
    env = dict(os.environ)
    p = run("bench", "--case", "arm", "--repeat", "1", "--json", env=env)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["arm"]["real_time_factor"] > 0 and out["arm"]["step_median_s"] > 0 and out["baseline_s"] > 0

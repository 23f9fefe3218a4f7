"""Inverse statics (docs/model.md, "Inverse statics"): the pressures whose static tip is at a point, against the
closed forms of numbers 1 and 2, the issue's published tips, round trips forward(inverse(r)) = r, and
`softarm inverse` (exit 3 on an unreachable point, one line and exit 2 on bad input)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_ros.config import apply_sets
from softarm_ros.control import controller_defaults
from softarm_ros.control.inverse import jacobian, solve, tip_map
from softarm_ros.model import CosseratArm
from softarm_ros.model.cc import ConstantCurvatureArm

SOFTARM = str(Path(sys.executable).with_name("softarm"))
WEIGHTLESS = ["arm.gravity=[0, 0, 0]", "arm.tip_mass=0"]


def _arm(*sets: str, model: type = CosseratArm):
    return model.from_config(apply_sets(controller_defaults(), list(sets)))


ARM = _arm()


def test_number_1_elongation_inverts_to_equal_pressures():
    # number 1: 30 kPa in every chamber, weightless: z_L = 0.1928887 m exactly (the discrete solution is exact)
    res = solve([0.0, 0.0, 0.1928887], _arm(*WEIGHTLESS))
    assert res.reachable and res.residual_m < 1e-9
    np.testing.assert_allclose(res.pressures, [30e3] * 3, atol=2.0)  # 0.1928887 is rounded to 0.1 um: ~1 Pa


def test_number_2_bending_arc_inverts_to_chambers_2_and_3():
    # number 2: P2 = P3 = 40 kPa, P1 = 0, weightless: x = -5.80722 mm, z = 190.22739 mm (closed form). N = 80 puts
    # the discrete tip within 1e-6 m of it; the pressure at 1e-6 m is ~10 Pa (dr/dP ~ 1.5e-7 m/Pa)
    res = solve([-5.80722e-3, 0.0, 190.22739e-3], _arm(*WEIGHTLESS, "solver.n_nodes=80"))
    assert res.residual_m < 1e-6
    np.testing.assert_allclose(res.pressures, [0.0, 40e3, 40e3], atol=50.0)


def test_the_issue_s_published_tips_recover_their_pressures():
    # issue 26 at Table 3: (72, 39, 39) kPa -> (5, 0, 210) mm, (100, 0, 0) kPa -> 14.2 mm sideways at z = 196.8 mm,
    # both rounded to 0.1 mm (about 1 kPa: dr/dP ~ 0.1-0.2 mm/kPa)
    res = solve([5e-3, 0.0, 0.210], ARM)
    assert res.reachable and res.residual_m < 1e-6
    np.testing.assert_allclose(res.pressures, [72e3, 39e3, 39e3], atol=1.0e3)
    # (14.2, 0, 196.8) mm is just outside (the corner (100, 0, 0) kPa is at 14.187, 196.774 mm): the nearest point
    res = solve([14.2e-3, 0.0, 0.1968], ARM)
    assert not res.reachable and res.residual_m < 0.05e-3
    np.testing.assert_allclose(res.pressures, [100e3, 0.0, 0.0], atol=1.0e3)
    np.testing.assert_allclose(res.nearest, [14.2e-3, 0.0, 0.1968], atol=0.05e-3)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.tuples(*[st.floats(2e3, 98e3)] * 3))
def test_round_trip_forward_of_inverse_is_the_target_within_1e_6_m(pressures):
    target = ARM.statics(list(pressures)).state.tip_position
    res = solve(target, ARM)
    assert res.reachable
    back = ARM.statics(list(res.pressures)).state.tip_position
    assert np.linalg.norm(back - target) < 1e-6  # acceptance 1
    np.testing.assert_allclose(res.pressures, pressures, atol=1.0)  # and the map is one to one


def test_constant_curvature_model_round_trip():
    # the CC model's forward map is closed form (Webster & Jones): the same solver inverts it
    cc = _arm(model=ConstantCurvatureArm)
    want = [60e3, 10e3, 35e3]
    res = solve(cc.statics(want).state.tip_position, cc)
    assert res.reachable
    np.testing.assert_allclose(res.pressures, want, atol=1.0)


def test_far_target_is_unreachable_with_the_nearest_point_on_the_boundary():
    # straight above the full-extension tip (248.33 mm at 100 kPa in every chamber): the nearest is that tip
    res = solve([0.0, 0.0, 0.3], ARM)
    assert not res.reachable
    np.testing.assert_allclose(res.pressures, [100e3] * 3, atol=1.0)
    np.testing.assert_allclose(res.nearest, ARM.statics([100e3] * 3).state.tip_position, atol=1e-9)


def test_warm_start_converges_in_fewer_evaluations():
    cold = solve([3e-3, -2e-3, 0.195], ARM)
    warm = solve([3.1e-3, -2e-3, 0.195], ARM, warm_start=cold.pressures)
    assert warm.reachable and warm.residual_m < 1e-9 and warm.evaluations <= 8  # the chord-Newton fast path


def test_jacobian_matches_the_small_bending_closed_form():
    # weightless, at 30 kPa each (number 1): a common pressure step dP stretches the straight arm by 3 A_i dP L0 / (EA)
    arm = _arm(*WEIGHTLESS)
    p = arm.params
    J = jacobian(tip_map(arm), [30e3] * 3, 1.0)
    dz = J[2].sum()  # d z_L / d(common pressure)
    assert dz == pytest.approx(3 * p.chamber_area * p.length / p.axial_stiffness, rel=1e-4)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([SOFTARM, "inverse", *args], capture_output=True, text=True, timeout=120)


def test_cli_json_reachable_and_unreachable_exit_3():
    p = _cli("--tip", "0.005", "0", "0.21", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["reachable"] and out["residual_m"] < 1e-6 and set(out) >= {"pressures", "tip", "nearest"}
    p = _cli("--tip", "0", "0", "0.3")
    assert p.returncode == 3
    (line,) = p.stderr.strip().splitlines()
    assert "nearest reachable point" in line and "248.3296" in line and "100.000" in line


@pytest.mark.parametrize(
    "args, words",
    [
        (["--tip", "0", "nan", "0.2"], ["--tip", "finite"]),
        (["--tip", "0", "0.2"], ["--tip", "three"]),
        ([], ["--tip", "required"]),
        (["--tip", "0", "0", "x"], ["--tip", "three numbers"]),
        (["--tip", "0", "0", "0.2", "--set", "controller.p_max=-1"], ["controller.p_max"]),
    ],
)
def test_cli_bad_input_one_line_exit_2(args, words):
    p = _cli(*args)
    assert p.returncode == 2
    (line,) = p.stderr.strip().splitlines()
    assert all(w in line for w in words), line

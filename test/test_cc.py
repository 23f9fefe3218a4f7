"""The constant-curvature baseline (issue 14, acceptance 1) against the closed form and the Cosserat model.

For a weightless arm under chamber pressure alone the Cosserat statics has a constant body-frame force and
moment, so its backbone is the circular arc of docs/model.md "number 2". The CC model builds that arc in
closed form from the chamber lengths: it must land on the closed form to round-off (1e-12 m). The Cosserat
solver integrates the arc with a second-order scheme at N = 20 and a shooting tolerance of 1e-8: it lands
within its discretisation error, which number 2 bounds by 1e-5 m (measured here: about 1e-7 m). With gravity
(+z: the arm hangs) and the 0.2 kg tip mass the CC tip does not move, the Cosserat tip does: the weight pulls
it along +z and swings the bent arm back towards the vertical through the base (|x| falls).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softarm_ros import config
from softarm_ros.arm import ArmParameters
from softarm_ros.config import defaults
from softarm_ros.model import CosseratArm
from softarm_ros.model.cc import ConstantCurvatureArm, arc_from_lengths, chamber_lengths

SOFTARM = str(Path(sys.executable).parent / "softarm")
NUMBER2_TIP = np.array([-5.80722e-3, 0.0, 190.22739e-3])  # docs/model.md number 2, P2 = P3 = 40 kPa
NUMBER2_KAPPA, NUMBER2_STRETCH = 0.3590392, 1.1196797
COSSERAT_TOL = 1e-5  # m: number 2's bound on a second-order scheme at N = 20
ROUND_OFF = 1e-12  # m


def weightless() -> dict:
    p = defaults()
    p["arm.gravity"] = [0.0, 0.0, 0.0]
    p["arm.tip_mass"] = 0.0
    return p


def closed_form_arc(p: dict, pressure, s: np.ndarray) -> np.ndarray:
    """Number 2 for any pressures: stretch lambda = 1 + sum F/(EA), curvature |M|/(EI), plane from M."""
    rod = config.settings(ArmParameters, p)
    F = np.asarray(pressure) * rod.chamber_area
    lam = 1.0 + F.sum() / (rod.youngs_modulus * rod.area)
    M = sum(F[i] * np.cross(q, [0.0, 0.0, 1.0]) for i, q in enumerate(rod.chamber_positions))
    kappa = np.linalg.norm(M) / (rod.youngs_modulus * rod.second_moment[0])
    if kappa == 0.0:
        return np.stack([0 * s, 0 * s, lam * s], axis=1)
    axis = M / np.linalg.norm(M)  # the arc bends about the moment's axis: towards e3 x axis
    toward = np.cross(axis, [0.0, 0.0, 1.0])
    lateral = (lam / kappa) * (1.0 - np.cos(kappa * s))
    return lateral[:, None] * toward[None, :] + np.outer((lam / kappa) * np.sin(kappa * s), [0.0, 0.0, 1.0])


def test_cc_is_number_2_exactly_and_cosserat_within_its_discretisation_error():
    p = weightless()
    pressure = [0.0, 40e3, 40e3]
    cc = ConstantCurvatureArm.from_config(p).statics(pressure)
    cos = CosseratArm.from_config(p).statics(pressure)
    # the printed closed form (7 significant digits)
    assert np.allclose(cc.state.tip_position, NUMBER2_TIP, atol=1e-8)
    assert abs(np.linalg.norm(cc.state.u[0]) - NUMBER2_KAPPA) < 1e-7
    assert abs(cc.state.v[0, 2] - NUMBER2_STRETCH) < 1e-7
    # the whole backbone against the closed form evaluated here, at every node
    exact = closed_form_arc(p, pressure, cc.state.s)
    assert np.max(np.abs(cc.state.r - exact)) < ROUND_OFF
    err = np.max(np.abs(cos.state.r - exact))
    assert err < COSSERAT_TOL, err
    assert np.max(np.abs(cos.state.R[-1] - cc.state.R[-1])) < 1e-4  # same tip orientation
    assert cos.diagnostics.converged and cc.diagnostics.converged and cc.diagnostics.residual == 0.0


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-30e3, 80e3), min_size=3, max_size=3))
def test_any_pressures_give_the_weightless_cosserat_arc(pressure):
    p = weightless()
    cc = ConstantCurvatureArm.from_config(p).statics(pressure)
    exact = closed_form_arc(p, pressure, cc.state.s)
    assert np.max(np.abs(cc.state.r - exact)) < ROUND_OFF
    cos = CosseratArm.from_config(p).statics(pressure)
    assert np.max(np.abs(cos.state.r - exact)) < COSSERAT_TOL


@settings(max_examples=100, deadline=None)
@given(st.floats(0.05, 0.4), st.floats(0.0, 8.0), st.floats(-np.pi, np.pi))
def test_arc_from_lengths_inverts_the_chamber_lengths(s, kappa, phi):
    """Webster & Jones' mapping: l_i = s (1 - kappa d cos(t_i - phi)) gives back (s, kappa, phi)."""
    rod = config.settings(ArmParameters, defaults())
    P = rod.chamber_positions
    t = np.arctan2(P[:, 1], P[:, 0])
    d = rod.chamber_offset
    lengths = s * (1.0 - kappa * d * np.cos(t - phi))
    arc = arc_from_lengths(lengths, P)
    assert arc.s == pytest.approx(s, rel=1e-12)
    assert arc.kappa == pytest.approx(kappa, rel=1e-9, abs=1e-9)
    if kappa > 1e-6:
        assert np.cos(arc.phi - phi) == pytest.approx(1.0, abs=1e-9)


def test_chamber_lengths_follow_the_cosserat_linear_law():
    """Equal pressures: every chamber (and the centreline) stretches by F/(EA) (number 1's elongation)."""
    p = weightless()
    lengths = chamber_lengths(config.settings(ArmParameters, p), [30e3, 30e3, 30e3])
    assert np.allclose(lengths, 0.1928887, atol=1e-7)  # docs/model.md number 1: z_L = L0 (1 + F/(EA))


def test_gravity_and_tip_mass_move_the_cosserat_tip_not_the_cc_tip():
    pressure = [0.0, 40e3, 40e3]
    loaded, light = defaults(), weightless()
    assert loaded["arm.tip_mass"] == 0.2 and loaded["arm.gravity"] == [0.0, 0.0, 9.81]
    cc_loaded = ConstantCurvatureArm.from_config(loaded).statics(pressure).state.tip_position
    cc_light = ConstantCurvatureArm.from_config(light).statics(pressure).state.tip_position
    assert np.array_equal(cc_loaded, cc_light)
    cos_loaded = CosseratArm.from_config(loaded).statics(pressure).state.tip_position
    cos_light = CosseratArm.from_config(light).statics(pressure).state.tip_position
    # the weight hangs along +z: the tip goes down (+z) by more than the home sag of number 3 ...
    assert cos_loaded[2] - cos_light[2] > 0.172034 - 0.170 - 1e-6
    # ... and the bent arm swings back towards the vertical through the base
    assert cos_light[0] < cos_loaded[0] < 0.0
    assert abs(cos_loaded[0] - cos_light[0]) > 1e-4  # far beyond the discretisation error


def _statics(*args: object) -> dict:
    proc = subprocess.run([SOFTARM, "statics", *map(str, args), "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_statics_model_cc_prints_the_cosserat_json():
    args = ("--pressure", 0, 40000, 40000, "--set", "arm.gravity=[0.0, 0.0, 0.0]", "--set", "arm.tip_mass=0.0")
    cc = _statics(*args, "--model", "cc")
    cos = _statics(*args)
    assert set(cc) == set(cos)
    assert cc["converged"] is True and cc["residual"] == 0.0
    assert np.allclose(cc["tip_position"], NUMBER2_TIP, atol=1e-8)
    assert np.allclose(cc["tip_position"], cos["tip_position"], atol=COSSERAT_TOL)
    assert np.allclose(cc["tip_quaternion"], cos["tip_quaternion"], atol=1e-5)
    assert np.array(cc["backbone"]).shape == np.array(cos["backbone"]).shape
    assert np.allclose(cc["tip_force"], cos["tip_force"], atol=1e-6)
    assert np.allclose(cc["tip_moment"], cos["tip_moment"], atol=1e-6)

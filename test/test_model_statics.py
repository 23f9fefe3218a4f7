"""Statics of the rod engine against closed forms (docs/model.md numbers 1, 2, 3, 6)."""

from __future__ import annotations

import numpy as np
import pytest

from softarm_ros.config import validate
from softarm_ros.model import CosseratArm, Wrench

NO_LOADS = {"arm.gravity": [0.0, 0.0, 0.0], "arm.tip_mass": 0.0}


def arm_with(**over: object) -> CosseratArm:
    return CosseratArm.from_config(validate({**NO_LOADS, **{k.replace("__", "."): v for k, v in over.items()}}))


def arc_tip(
    P23: float,
    E: float = 350e3,
    d: float = 0.03,
    A: float = 0.6e-3,
    I11: float = 3e-6,
    L: float = 0.17,
    r_c: float = 0.01,
) -> np.ndarray:
    """Closed form of number 2: chambers 2 and 3 at P23, a circular arc of stretch lam and curvature kappa."""
    F = P23 * np.pi * r_c**2
    M = d * F  # |M_b| = d/2 (F2 + F3)
    kappa = M / (E * I11)
    lam = 1.0 + 2.0 * F / (E * A)
    return np.array([-(lam / kappa) * (1 - np.cos(kappa * L)), 0.0, (lam / kappa) * np.sin(kappa * L)])


def test_elongation_is_exact_number_1():
    res = arm_with().statics([30e3, 30e3, 30e3])
    F = 3 * 30e3 * np.pi * 0.01**2
    assert F == pytest.approx(28.2743, abs=1e-4)
    z_L = 0.17 * (1 + F / (350e3 * 0.6e-3))
    assert z_L == pytest.approx(0.1928887, abs=1e-7)
    np.testing.assert_allclose(res.state.tip_position, [0.0, 0.0, z_L], atol=1e-12)
    assert res.diagnostics.converged


@pytest.mark.parametrize(
    "P, E, d",
    [(30e3, 350e3, 0.03), (55e3, 350e3, 0.03), (12e3, 200e3, 0.03), (40e3, 800e3, 0.02), (90e3, 350e3, 0.045)],
)
def test_elongation_other_pressures_offsets_stiffnesses(P, E, d):
    res = arm_with(arm__youngs_modulus=E, arm__chamber_offset=d).statics([P, P, P])
    z_L = 0.17 * (1 + 3 * P * np.pi * 1e-4 / (E * 0.6e-3))
    np.testing.assert_allclose(res.state.tip_position, [0.0, 0.0, z_L], atol=1e-12)


def test_bending_arc_number_2():
    res = arm_with().statics([0.0, 40e3, 40e3])
    expected = arc_tip(40e3)
    np.testing.assert_allclose(expected * 1e3, [-5.80722, 0.0, 190.22739], atol=1e-5)  # the note's numbers, mm
    assert np.linalg.norm(res.state.tip_position - expected) < 1e-5
    # the internal moment is constant in the body frame: M_b = (0, -0.376991, 0) N m
    Mb = np.einsum("nji,nj->ni", res.state.R, res.state.m)
    np.testing.assert_allclose(Mb, np.tile([0.0, -0.376991, 0.0], (21, 1)), atol=2e-6)


@pytest.mark.parametrize(
    "P23, E, d", [(20e3, 350e3, 0.03), (60e3, 350e3, 0.03), (40e3, 600e3, 0.025), (80e3, 250e3, 0.04)]
)
def test_bending_arc_other_cases(P23, E, d):
    res = arm_with(arm__youngs_modulus=E, arm__chamber_offset=d).statics([0.0, P23, P23])
    expected = arc_tip(P23, E=E, d=d)
    assert np.linalg.norm(res.state.tip_position - expected) < 1e-5


def test_arc_spatial_convergence_second_order():
    errors = []
    for N in (10, 20, 40, 80):
        res = arm_with(solver__n_nodes=N, solver__tolerance=1e-12).statics([0.0, 60e3, 60e3])
        errors.append(np.linalg.norm(res.state.tip_position - arc_tip(60e3)))
    ratios = [errors[i] / errors[i + 1] for i in range(3)]
    # second order: the error falls 4x per doubling (measured 3.998, 3.999, 3.999: 4 is approached from below)
    assert all(r >= 3.96 for r in ratios), (errors, ratios)
    assert errors[1] < 1e-5


def test_rotations_stay_orthonormal():
    res = arm_with(solver__n_nodes=20).statics([0.0, 100e3, 100e3], Wrench(force=(0.5, 0.3, 0.0)))
    R = res.state.R
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()
    assert err <= 1e-10


def test_home_position_with_gravity_number_3():
    arm = CosseratArm.from_config(validate({}))
    res = arm.statics([0.0, 0.0, 0.0])
    E, A, L, rho, g, mt = 350e3, 0.6e-3, 0.17, 1100.0, 9.81, 0.2
    z_L = L + (mt * g * L + rho * A * g * L**2 / 2) / (E * A)
    assert z_L == pytest.approx(0.1720338, abs=1e-7)
    assert res.state.tip_position[2] == pytest.approx(z_L, abs=1e-9)
    assert abs(res.state.tip_position[0]) < 1e-12


def test_large_deflection_bisshopp_drucker_number_6():
    # Inextensible, unshearable cantilever: EA, GA >> EI/L^2 (area 1e3 m^2 with I kept), PL^2/EI = 1.
    L, E, I = 0.17, 350e3, 3e-6
    arm = arm_with(arm__area=1e3, arm__chamber_radius=0.0, solver__n_nodes=40, solver__tolerance=1e-12)
    res = arm.statics([0.0, 0.0, 0.0], Wrench(force=(E * I / L**2, 0.0, 0.0)))
    x, _, z = res.state.tip_position
    assert x / L == pytest.approx(0.30172, rel=2e-3)
    assert (L - z) / L == pytest.approx(0.05643, rel=2e-3)


def test_plain_rod_any_gravity_direction():
    # A plain rod (no chambers) with gravity along -x: small-deflection cantilever under its own weight,
    # tip deflection w = q L^4 / (8 EI) (Euler-Bernoulli; EA, GA made large).
    E, I, L, rho, A = 200e9, np.pi * 1e-3**4 / 4, 0.5, 8000.0, np.pi * 1e-6
    p = validate(
        {
            "arm.length": L,
            "arm.area": A,
            "arm.second_moment": [I, I, 2 * I],
            "arm.youngs_modulus": E,
            "arm.poisson_ratio": 0.25,
            "arm.density": rho,
            "arm.viscosity": 0.0,
            "arm.chamber_radius": 0.0,
            "arm.tip_mass": 0.0,
            "arm.gravity": [-9.81 * 1e-3, 0.0, 0.0],
            "solver.n_nodes": 40,
            "solver.tolerance": 1e-14,
        }
    )
    res = CosseratArm.from_config(p).statics([0.0, 0.0, 0.0])
    w = rho * A * 9.81e-3 * L**4 / (8 * E * I)
    assert res.state.tip_position[0] == pytest.approx(-w, rel=2e-3)

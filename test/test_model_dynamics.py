"""Dynamics of the rod engine against continuum values (MODEL-NOTES numbers 4, 5, 7, conditioning)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import curve_fit

from softarm_ros.config import validate
from softarm_ros.errors import ConditioningError
from softarm_ros.model import CosseratArm, mechanical_energy


def make(over: dict) -> CosseratArm:
    return CosseratArm.from_config(validate(over))


AXIAL = {"arm.gravity": [0.0, 0.0, 0.0], "arm.viscosity": 300.0, "solver.alpha": -0.5, "solver.dt": 1e-3}


def axial_response(over: dict, T: float, pressure=lambda t: 20e3) -> tuple[np.ndarray, np.ndarray]:
    arm = make(over)
    arm.reset([pressure(0.0)] * 3)
    n = int(round(T / arm.solver.dt))
    t = np.empty(n)
    z = np.empty(n)
    for k in range(n):
        res = arm.step([pressure((k + 1) * arm.solver.dt)] * 3)
        t[k], z[k] = res.t, res.state.tip_position[2]
    return t, z


def _fit_damped_cosine(t: np.ndarray, z: np.ndarray) -> tuple[float, float, float]:
    """Fit z = z_inf + a exp(-zeta w t) cos(w sqrt(1 - zeta^2) t + ph); return (w, zeta, rms misfit / amplitude).

    Started from the data only (the FFT peak, a 10 % damping guess), not from the expected answer.
    """
    zi0 = float(z[-1])
    spec = np.abs(np.fft.rfft(z - z.mean()))
    freqs = 2 * np.pi * np.fft.rfftfreq(len(z), t[1] - t[0])
    w0 = float(freqs[1:][spec[1:].argmax()])
    model = lambda t, a, zt, w, ph, zi: zi + a * np.exp(-zt * w * (t - t[0])) * np.cos(  # noqa: E731
        w * np.sqrt(1 - zt**2) * (t - t[0]) + ph)
    popt, _ = curve_fit(model, t, z, p0=[z[0] - zi0, 0.1, w0, 0.0, zi0], maxfev=20000)
    amp = np.ptp(z)
    return float(popt[2]), float(popt[1]), float(np.sqrt(np.mean((model(t, *popt) - z) ** 2)) / amp)


def test_axial_vibration_frequency_and_damping_number_4():
    # Continuum: beta tan beta = rho A L / m_t, omega = beta sqrt(E/rho)/L, zeta = 3 eta omega / (2E).
    from scipy.optimize import brentq

    rho, A, L, mt, E, eta = 1100.0, 0.6e-3, 0.17, 0.2, 350e3, 300.0
    beta = brentq(lambda b: b * np.tan(b) - rho * A * L / mt, 1e-6, np.pi / 2 - 1e-9)
    omega = beta * np.sqrt(E / rho) / L
    zeta = 3 * eta * omega / (2 * E)
    assert beta == pytest.approx(0.685703, abs=1e-6) and omega == pytest.approx(71.949, abs=1e-3)
    # a step in equal pressures: at rest at 0 Pa, 20 kPa from t = 0+
    t, z = axial_response(AXIAL, 1.0, pressure=lambda t: 20e3 if t > 0 else 0.0)
    m = t > 0.1  # after the higher modes have died
    assert np.ptp(z[m]) > 1e-3  # the tip really oscillates (mm), so the fit has something to fit
    w_fit, zt_fit, misfit = _fit_damped_cosine(t[m], z[m])
    assert misfit < 0.01
    assert w_fit * np.sqrt(1 - zt_fit**2) == pytest.approx(omega * np.sqrt(1 - zeta**2), rel=0.01)
    assert zt_fit == pytest.approx(zeta, rel=0.05)


def test_time_step_convergence_second_order():
    # A smooth pressure ramp (raised cosine over 50 ms); error of tip z over 0.2 s against dt = 0.25 ms.
    ramp = lambda t: 30e3 * (0.5 - 0.5 * np.cos(np.pi * min(t, 0.05) / 0.05))  # noqa: E731
    over = {**AXIAL, "arm.viscosity": 1500.0, "solver.alpha": -0.2, "solver.n_nodes": 10}
    ref_t, ref_z = axial_response({**over, "solver.dt": 2.5e-4}, 0.2, ramp)
    errs = []
    for dt in (4e-3, 2e-3, 1e-3):
        t, z = axial_response({**over, "solver.dt": dt}, 0.2, ramp)
        idx = np.round(t / 2.5e-4).astype(int) - 1
        errs.append(np.abs(z - ref_z[idx]).max())
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(r > 3.0 for r in ratios), (errs, ratios)  # second order: 4x per halving


def swing(dt: float, T: float = 0.5, ramp: float = 0.0):
    over = {"arm.gravity": [0.0, 0.0, 0.0], "arm.youngs_modulus": 100e3, "arm.tip_mass": 0.05,
            "arm.tip_inertia": [1e-4, 1e-4, 2e-4], "arm.viscosity": 1500.0, "solver.dt": dt}
    arm = make(over)
    states = [arm.reset([0.0, 100e3, 100e3]).state]
    for k in range(int(round(T / dt))):
        t = (k + 1) * dt
        f = 0.0 if (ramp == 0.0 or t >= ramp) else 0.5 * (1 + np.cos(np.pi * t / ramp))
        states.append(arm.step([0.0, 100e3 * f, 100e3 * f]).state)
    r = np.array([s.r for s in states])
    R = np.array([s.R for s in states])
    q = np.array([s.q for s in states])
    w = np.array([s.w for s in states])
    vel = np.einsum("tnij,tnj->tni", R, q)
    cd = (r[2:] - r[:-2]) / (2 * dt)  # central time difference of r ...
    e_v = np.linalg.norm(cd - vel[1:-1], axis=2).max() / np.linalg.norm(vel, axis=2).max()  # ... against R q
    Om = np.einsum("tnji,tnjk->tnik", R[1:-1], (R[2:] - R[:-2]) / (2 * dt))  # R^T dR/dt = hat(omega)
    wv = 0.5 * np.stack([Om[..., 2, 1] - Om[..., 1, 2], Om[..., 0, 2] - Om[..., 2, 0],
                         Om[..., 1, 0] - Om[..., 0, 1]], axis=-1)
    e_w = np.linalg.norm(wv - w[1:-1], axis=2).max() / np.linalg.norm(w, axis=2).max()
    swing_mm = 1e3 * (r[:, -1, 0].max() - r[:, -1, 0].min())
    return e_v, e_w, swing_mm


def test_kinematic_consistency_large_swing_number_5():
    """The velocities the solver carries are those of the backbone it produces.

    Guards against the printed compatibility signs of eq. 3a/13 (w' = u_t + u x w, q' = v_t + u x q - w x v):
    with them R q and omega drift away from the time derivatives of r and R as soon as the arm rotates
    (an independent implementation blows up on this swing).
    """
    ev2, ew2, swing2 = swing(2e-3)
    ev1, ew1, _ = swing(1e-3)
    assert swing2 > 90.0  # the tip swings through about 100 mm
    # MODEL-NOTES bounds of an independent implementation: omega 5.9 % (2 ms) and 2.9 % (1 ms)
    assert ew2 <= 0.059 and ew1 <= 0.029
    # velocity: measured 2.8 % and 2.1 % (the note's reference: 2.1 % and 0.8 %; see README), dominated by the
    # first central difference after the abrupt release; it must still fall with dt
    assert ev2 <= 0.03 and ev1 <= 0.022
    assert ev1 < ev2 and ew1 < ew2


def _bdf_alpha_rate(x: np.ndarray, dt: float, alpha: float) -> np.ndarray:
    """Eq. 28 applied to a recorded history x(t_0..t_n) from rest (x(-1) = x(0), x_t(0) = 0), in this test only."""
    c0, c1 = (1.5 + alpha) / (dt * (1 + alpha)), -2.0 / dt
    c2, d1 = (0.5 + alpha) / (dt * (1 + alpha)), alpha / (1 + alpha)
    D = np.zeros_like(x)
    for i in range(1, len(x)):
        D[i] = c0 * x[i] + c1 * x[i - 1] + c2 * x[max(i - 2, 0)] + d1 * D[i - 1]
    return D


def swing_rate_consistency(dt: float, N: int, T: float = 0.2, alpha: float = -0.2) -> tuple[float, float]:
    over = {"arm.gravity": [0.0, 0.0, 0.0], "arm.youngs_modulus": 100e3, "arm.tip_mass": 0.05,
            "arm.tip_inertia": [1e-4, 1e-4, 2e-4], "arm.viscosity": 1500.0, "solver.dt": dt,
            "solver.alpha": alpha, "solver.n_nodes": N}
    arm = make(over)
    states = [arm.reset([0.0, 100e3, 100e3]).state]
    states += [arm.step([0.0, 0.0, 0.0]).state for _ in range(int(round(T / dt)))]
    r = np.array([s.r for s in states])
    R = np.array([s.R for s in states])
    vel = np.einsum("tnij,tnj->tni", R, np.array([s.q for s in states]))
    w = np.array([s.w for s in states])
    e_v = np.linalg.norm(_bdf_alpha_rate(r, dt, alpha) - vel, axis=2).max() / np.linalg.norm(vel, axis=2).max()
    Om = np.einsum("tnji,tnjk->tnik", R, _bdf_alpha_rate(R, dt, alpha))
    wv = 0.5 * np.stack([Om[..., 2, 1] - Om[..., 1, 2], Om[..., 0, 2] - Om[..., 2, 0],
                         Om[..., 1, 0] - Om[..., 0, 1]], axis=-1)
    e_w = np.linalg.norm(wv - w, axis=2).max() / np.linalg.norm(w, axis=2).max()
    return e_v, e_w


def test_carried_velocities_are_the_time_rate_of_the_backbone_under_eq_28():
    """R q and omega equal eq. 28's own rate of the produced r(t) and R(t), up to the spatial error only.

    The central-difference check above mixes in the time-truncation difference between a central difference
    and BDF-alpha on an abrupt release (> 2 % on the first steps). Applying eq. 28 itself to the recorded
    backbone removes that: what is left is the consistency of the compatibility equations (q' = v_t - u x q +
    w x v, w' = u_t - u x w) with r' = R v, R' = R u^. With the printed signs of eq. 3a/13 this is O(1).
    Measured: 0.09 % / 0.13 % at N = 20 for dt = 2 ms and 1 ms alike, 0.03 % / 0.03 % at N = 40.
    """
    ev2, ew2 = swing_rate_consistency(2e-3, 20)
    ev1, ew1 = swing_rate_consistency(1e-3, 20)
    ev40, ew40 = swing_rate_consistency(1e-3, 40)
    assert max(ev2, ew2, ev1, ew1) < 0.003, (ev2, ew2, ev1, ew1)
    assert ev40 < 0.6 * ev1 and ew40 < 0.6 * ew1, (ev1, ev40, ew1, ew40)  # a spatial error: falls with N


def test_kinematic_consistency_converges_on_a_smooth_release():
    # The same swing released over 50 ms (raised cosine): the consistency error is second order in dt.
    ev2, ew2, _ = swing(2e-3, T=0.3, ramp=0.05)
    ev1, ew1, _ = swing(1e-3, T=0.3, ramp=0.05)
    assert ev2 / ev1 > 3.0 and ew2 / ew1 > 3.0
    assert ev1 < 0.002 and ew1 < 0.002


def test_energy_drift_falls_with_N():
    # eta = 0, alpha = -0.5: release the bent shape of number 2 (Table 3 tip mass and inertia), dt = 5 ms, 1 s.
    drifts = []
    for N in (20, 40, 80):
        arm = make({"arm.gravity": [0.0, 0.0, 0.0], "arm.viscosity": 0.0, "solver.alpha": -0.5,
                    "solver.dt": 5e-3, "solver.n_nodes": N})
        E0 = mechanical_energy(arm.params, arm.reset([0.0, 40e3, 40e3]).state)["total"]
        for _ in range(200):
            state = arm.step([0.0, 0.0, 0.0]).state
        drifts.append(abs(mechanical_energy(arm.params, state)["total"] - E0) / E0)
    assert drifts[0] > drifts[1] > drifts[2], drifts
    assert drifts[0] < 0.12  # an independent implementation loses 12 % at N = 20


@pytest.mark.parametrize("P", [[0.0, 0.0, 0.0], [10e3, 20e3, 30e3], [0.0, 100e3, 100e3]])
def test_dynamics_at_rest_equal_statics_number_7(P):
    arm = make({})
    static = arm.statics(P).state
    arm.reset(P)
    for _ in range(200):
        state = arm.step(P).state
    assert np.abs(state.r - static.r).max() < 1e-8
    assert np.abs(state.q).max() < 1e-8


def test_every_step_reports_lambda_L():
    arm = make({})
    arm.reset([0.0, 0.0, 0.0])
    d = arm.step([10e3] * 3).diagnostics
    # alpha = -0.2, dt = 1 ms: c0 = 1.625 / dt; shear family lambda = c0 sqrt(rho / (G + c0 eta))
    c0 = 1.3 / (1e-3 * 0.8)
    expected = c0 * np.sqrt(1100.0 / (350e3 / 2.96 + c0 * 1500.0)) * 0.17
    assert d.lambda_L == pytest.approx(expected, rel=1e-9) and 5.0 < d.lambda_L < 7.0
    assert d.converged and d.iterations >= 1 and d.residual <= 1e-8 and d.wall_time > 0


def test_ill_conditioned_case_converges_by_multiple_shooting_and_matches_number_4():
    """eta = 150, dt = 0.5 ms (lambda L = 26.6, where single shooting stalls): the robust solver converges
    every step, and the axial vibration of number 4 at this viscosity still matches the continuum."""
    from scipy.optimize import brentq

    over = {**AXIAL, "arm.viscosity": 150.0, "solver.dt": 5e-4}
    arm = make(over)
    arm.reset([0.0] * 3)
    d = arm.step([20e3] * 3).diagnostics
    assert d.lambda_L > 20 and "multiple shooting" in d.message and d.residual <= arm.solver.tolerance
    rho, A, L, mt, E, eta = 1100.0, 0.6e-3, 0.17, 0.2, 350e3, 150.0
    beta = brentq(lambda b: b * np.tan(b) - rho * A * L / mt, 1e-6, np.pi / 2 - 1e-9)
    omega = beta * np.sqrt(E / rho) / L
    zeta = 3 * eta * omega / (2 * E)
    t, z = axial_response(over, 1.0, pressure=lambda t: 20e3 if t > 0 else 0.0)
    m = t > 0.1
    w_fit, zt_fit, misfit = _fit_damped_cosine(t[m], z[m])
    assert misfit < 0.01 and np.ptp(z[m]) > 1e-3
    assert w_fit * np.sqrt(1 - zt_fit**2) == pytest.approx(omega * np.sqrt(1 - zeta**2), rel=0.01)
    assert zt_fit == pytest.approx(zeta, rel=0.05)


def test_multiple_shooting_solves_the_same_discrete_equations():
    # Where single shooting works (the paper's arm, lambda L ~ 6), forcing multiple shooting changes nothing
    # beyond the solver tolerance: it is a different solver of the same equations, not a different model.
    a1, a2 = make({}), make({"solver.shooting": "multiple"})
    a1.reset([0.0] * 3)
    a2.reset([0.0] * 3)
    diff = 0.0
    for _ in range(100):
        s1, s2 = a1.step([40e3, 10e3, 20e3]), a2.step([40e3, 10e3, 20e3])
        assert "multiple shooting" in s2.diagnostics.message and s2.diagnostics.residual <= 1e-8
        diff = max(diff, np.abs(s1.state.r - s2.state.r).max())
    assert diff < 1e-9, diff


def test_extreme_case_fails_cleanly_with_conditioning_error():
    # eta = 0 at dt = 0.2 ms: lambda L ~ 160, far beyond double precision for single shooting.
    arm = make({"arm.viscosity": 0.0, "solver.dt": 2e-4, "solver.alpha": -0.5, "solver.max_iterations": 10})
    arm.reset([0.0, 0.0, 0.0])
    with pytest.raises(ConditioningError, match="Remedy") as err:
        for _ in range(50):
            arm.step([60e3, 0.0, 0.0])
    assert "solver.dt" in str(err.value) and "viscosity" in str(err.value) and "n_nodes" in str(err.value)
    assert np.all(np.isfinite(arm.state.r))

"""Dynamics of the rod engine against continuum values (docs/model.md numbers 4, 5, 7, conditioning)."""

from __future__ import annotations

import functools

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
    model = lambda t, a, zt, w, ph, zi: (
        zi
        + a
        * np.exp(-zt * w * (t - t[0]))
        * np.cos(  # noqa: E731
            w * np.sqrt(1 - zt**2) * (t - t[0]) + ph
        )
    )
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


# docs/model.md number 5: the arm of the large swing (released from the static shape at P2 = P3 = 100 kPa)
SWING = {
    "arm.gravity": [0.0, 0.0, 0.0],
    "arm.youngs_modulus": 100e3,
    "arm.tip_mass": 0.05,
    "arm.tip_inertia": [1e-4, 1e-4, 2e-4],
    "arm.viscosity": 1500.0,
}


def swing(dt: float, T: float = 0.5, ramp: float = 0.0):
    arm = make({**SWING, "solver.dt": dt})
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
    wv = 0.5 * np.stack(
        [Om[..., 2, 1] - Om[..., 1, 2], Om[..., 0, 2] - Om[..., 2, 0], Om[..., 1, 0] - Om[..., 0, 1]], axis=-1
    )
    e_w = np.linalg.norm(wv - w[1:-1], axis=2).max() / np.linalg.norm(w, axis=2).max()
    swing_mm = 1e3 * (r[:, -1, 0].max() - r[:, -1, 0].min())
    return e_v, e_w, swing_mm


def test_kinematic_consistency_large_swing_number_5():
    """The velocities the solver carries are those of the backbone it produces.

    Guards against the printed compatibility signs of eq. 3a/13 (w' = u_t + u x w, q' = v_t + u x q - w x v):
    with them R q and omega drift away from the time derivatives of r and R as soon as the arm rotates
    (an independent implementation blows up on this swing). Bounds: docs/model.md number 5 (an independent
    implementation at N = 20). Measured: velocity 1.81 % / 0.798 %, omega 5.44 % / 2.35 % (dt = 2 / 1 ms):
    the velocity at 1 ms is at the bound, not below it with margin (0.79-0.81 % over alpha in [-0.5, 0]).
    Without the start-up sub-steps (solver.startup_steps = 0) it is 2.82 % / 2.05 %.
    """
    ev2, ew2, swing2 = swing(2e-3)
    ev1, ew1, _ = swing(1e-3)
    assert swing2 > 90.0  # the tip swings through about 100 mm
    assert ev2 <= 0.021 and ew2 <= 0.059, (ev2, ew2)
    assert ev1 <= 0.008 and ew1 <= 0.029, (ev1, ew1)
    assert ev1 < ev2 and ew1 < ew2


def release(dt: float, N: int, startup: int, T: float = 0.025) -> tuple[np.ndarray, np.ndarray]:
    """Number 5's release: r and R q at every node and step."""
    arm = make({**SWING, "solver.dt": dt, "solver.n_nodes": N, "solver.startup_steps": startup})
    states = [arm.reset([0.0, 100e3, 100e3]).state]
    states += [arm.step([0.0, 0.0, 0.0]).state for _ in range(int(round(T / dt)))]
    r = np.array([s.r for s in states])
    return r, np.einsum("tnij,tnj->tni", np.array([s.R for s in states]), np.array([s.q for s in states]))


@functools.cache
def converged_release() -> tuple[np.ndarray, np.ndarray]:
    """The converged solution of number 5's release, every 50 us: N = 80 (lambda*ds <= 0.46), and the plain
    eq. 28 start (no start-up sub-steps) at 25 and 50 us Richardson-extrapolated (its error is first order
    in dt from the abrupt release: 39 um between the two)."""
    r25, v25 = release(2.5e-5, 80, 0)
    r50, v50 = release(5e-5, 80, 0)
    return 2 * r25[::2] - r50, 2 * v25[::2] - v50


def test_converged_release_agrees_with_the_start_up_scheme():
    # two independent routes to the same limit: the extrapolated plain scheme and the start-up at 50 us
    r, v = converged_release()
    rs, vs = release(5e-5, 80, 4)
    assert np.linalg.norm(rs - r, axis=2).max() < 2e-6  # m (measured 0.7 um)
    assert np.linalg.norm(vs - v, axis=2).max() < 3e-3 * np.linalg.norm(v, axis=2).max()  # (0.15 %)


def test_first_central_difference_of_the_converged_solution_exceeds_the_note_bounds():
    """What number 5's measure means at its first sample (the central difference reaching back to t = 0).

    The converged solution of the same model (N = 80, see converged_release), sampled at 2 ms and 1 ms, differs from
    its own velocity there by 2.44 % and 1.16 % of the peak speed: above the note's 2.1 % and 0.8 %. The
    release puts a kink into r(t) at t = 0, and a central difference across it is in error however exact
    the solution; an engine can score below that only by errors of its own that partly cancel it (this one
    does: 1.81 % and 0.798 %). From the second central difference on the converged solution is at 1.28 %
    and 0.55 %. So the first sample of this measure is not a measure of accuracy: see the next test.
    """
    r, vel = converged_release()
    peak = np.linalg.norm(vel, axis=2).max()
    assert 3.0 < peak < 3.3  # m/s, reached at 16 ms
    out = []
    for dt in (2e-3, 1e-3):
        k = int(round(dt / 5e-5))
        cd = (r[2 * k :: k][:3] - r[: -2 * k : k][:3]) / (2 * dt)  # central differences at t = dt, 2dt, 3dt
        out.append(np.linalg.norm(cd - vel[k::k][:3], axis=2).max(axis=1) / peak)
    e2, e1 = out
    assert e2[0] > 0.021 and e1[0] > 0.008, (e2, e1)  # the note's bounds, at the first central difference
    assert e2[1:].max() < 0.021 and e1[1:].max() < 0.008, (e2, e1)  # and below them after it


def test_start_up_follows_the_converged_solution_on_the_abrupt_release():
    """The start-up sub-steps (rod.py, START_SUBSTEPS) against the converged solution of number 5's release.

    A plain BDF-alpha first step from the rest history (y(-1) = y(0), y_t(0) = 0) starts the arm late:
    measured 3.26 mm / 1.61 mm off the converged tip path at dt = 2 / 1 ms, first order in dt. With the
    start-up (4 sub-steps): 0.096 mm / 0.053 mm at N = 20. At dt = 0.25 ms, where dt/4 sub-steps would
    not be resolved by 20 nodes, one implicit-Euler step: 0.033 mm (plain: 0.41 mm).
    """
    r_ref, _ = converged_release()
    errs = {}
    for dt in (2e-3, 1e-3, 2.5e-4):
        for startup in (4, 0):
            r, _ = release(dt, 20, startup)
            errs[dt, startup] = np.linalg.norm(r[:, -1] - r_ref[:: int(round(dt / 5e-5)), -1], axis=1).max()
    assert errs[2e-3, 4] < 1.2e-4 and errs[1e-3, 4] < 7e-5 and errs[2.5e-4, 4] < 5e-5, errs
    assert all(errs[dt, 0] > 8 * errs[dt, 4] for dt in (2e-3, 1e-3, 2.5e-4)), errs
    assert 1.6 < errs[2e-3, 0] / errs[1e-3, 0] < 2.5, errs  # the plain start: first order


def test_a_jump_later_in_a_run_restarts_the_scheme():
    """Number 5's release 10 ms into a run (held at the static pressures until then) follows the converged
    release as closely as one from t = 0: the engine restarts eq. 28 at the jump by itself (_input_key)."""
    r_ref, _ = converged_release()
    errs = {}
    for startup in (4, 0):
        arm = make({**SWING, "solver.dt": 1e-3, "solver.startup_steps": startup})
        arm.reset([0.0, 100e3, 100e3])
        held = [arm.step([0.0, 100e3, 100e3]) for _ in range(10)]
        assert all(h.diagnostics.substeps == 1 for h in held)  # a hold is no jump
        steps = [arm.step([0.0, 0.0, 0.0]) for _ in range(25)]
        if startup:
            assert [s.diagnostics.substeps for s in steps[:6]] == [4, 4, 4, 4, 1, 1]
        tips = np.array([held[-1].state.tip_position] + [s.state.tip_position for s in steps])
        errs[startup] = np.linalg.norm(tips - r_ref[::20, -1][: len(tips)], axis=1).max()
    assert errs[4] < 7e-5 and errs[0] > 20 * errs[4], errs


def test_inputs_that_change_every_step_restart_only_once():
    arm = make({})
    arm.reset([0.0, 0.0, 0.0])
    d = [arm.step([3e3 * (k + 1)] * 3).diagnostics.substeps for k in range(12)]  # a ramp: 3 MPa/s
    assert d == [4, 4, 4, 4] + [1] * 8
    # a disturbance pulse's edges are jumps too
    from softarm_ros.model import Wrench

    pulse = Wrench(force=(0.0, 0.0, 2.0))
    d = [arm.step([36e3] * 3, pulse if 2 <= k < 8 else None).diagnostics.substeps for k in range(12)]
    assert d == [1, 1, 4, 4, 4, 4, 1, 1, 4, 4, 4, 4], d


def test_a_small_change_of_a_held_pressure_is_no_jump_and_its_plain_step_is_accurate():
    """solver.startup_jump (2 kPa): a held command that changes by less is taken by the plain scheme (a realtime
    controller's answer held for a period, then changed a little, is nearly every period); by more, it restarts.

    The plain step's first-order error is proportional to the jump (docs/model.md): a 2 kPa release from 20 kPa,
    against the converged solution (dt = 0.1 ms with the start-up), is off by about 10 um of tip path (measured
    9.95 um), a 20 kPa one would be ten times that, so the threshold bounds what the plain step costs. Made to
    restart at every change (startup_jump = 0) the same 2 kPa release is 0.6 um off (the test asks for 5x closer:
    the restart is what buys the accuracy, and the threshold is where it stops being worth four sub-stepped steps)."""

    def tip_path(jump: float, dt: float, over: dict) -> tuple[np.ndarray, list[int]]:
        arm = make({"solver.dt": dt, **over})
        arm.reset([20e3] * 3)
        for _ in range(int(round(0.005 / dt))):  # held 5 ms
            arm.step([20e3] * 3)
        res = [arm.step([20e3 + jump, 20e3, 20e3]) for _ in range(int(round(0.04 / dt)))]
        return np.array([r.state.tip_position for r in res]), [r.diagnostics.substeps for r in res]

    for jump in (2e3, 20e3):
        ref, _ = tip_path(jump, 1e-4, {"solver.startup_jump": 0.0})
        ref = ref[9::10]
        plain, subs = tip_path(jump * 0.999, 1e-3, {})  # just below the threshold for 2 kPa
        restarted, subs_r = tip_path(jump * 0.999, 1e-3, {"solver.startup_jump": 0.0})
        err, err_r = (float(np.abs(x - ref).max()) for x in (plain, restarted))
        print(f"{jump / 1e3:g} kPa: plain {err * 1e6:.2f} um, restarted {err_r * 1e6:.2f} um, sub-steps {subs[:5]}")
        assert subs_r[:5] == [4, 4, 4, 4, 1]
        if jump < 2e3 * 1.01:
            assert subs[:5] == [1] * 5 and err < 12e-6 and err > 5 * err_r
        else:
            assert subs[:5] == [4, 4, 4, 4, 1] and err == err_r


def test_start_up_steps_are_reported():
    arm = make({"solver.dt": 2.5e-4})  # 20 nodes cannot resolve dt/4 here: one implicit-Euler step
    arm.reset([0.0, 0.0, 0.0])
    d = [arm.step([30e3] * 3).diagnostics for _ in range(3)]
    assert d[0].message.startswith("start-up: one implicit-Euler step") and d[1].message == ""
    arm = make({})
    arm.reset([0.0, 0.0, 0.0])
    d = [arm.step([30e3] * 3).diagnostics for _ in range(6)]
    assert [x.substeps for x in d] == [4, 4, 4, 4, 1, 1] and "implicit Euler" in d[0].message
    arm.restart()
    assert arm.step([0.0] * 3).diagnostics.substeps == 4  # a caller-marked input jump
    arm = make({"solver.startup_steps": 0})
    arm.reset([0.0, 0.0, 0.0])
    assert arm.step([30e3] * 3).diagnostics.substeps == 1


def _bdf_alpha_rate(x: np.ndarray, dt: float, alpha: float) -> np.ndarray:
    """Eq. 28 applied to a recorded history x(t_0..t_n) from rest (x(-1) = x(0), x_t(0) = 0), in this test only."""
    c0, c1 = (1.5 + alpha) / (dt * (1 + alpha)), -2.0 / dt
    c2, d1 = (0.5 + alpha) / (dt * (1 + alpha)), alpha / (1 + alpha)
    D = np.zeros_like(x)
    for i in range(1, len(x)):
        D[i] = c0 * x[i] + c1 * x[i - 1] + c2 * x[max(i - 2, 0)] + d1 * D[i - 1]
    return D


def swing_rate_consistency(dt: float, N: int, T: float = 0.2, alpha: float = -0.2) -> tuple[float, float]:
    arm = make({**SWING, "solver.dt": dt, "solver.alpha": alpha, "solver.n_nodes": N, "solver.startup_steps": 0})
    states = [arm.reset([0.0, 100e3, 100e3]).state]
    states += [arm.step([0.0, 0.0, 0.0]).state for _ in range(int(round(T / dt)))]
    r = np.array([s.r for s in states])
    R = np.array([s.R for s in states])
    vel = np.einsum("tnij,tnj->tni", R, np.array([s.q for s in states]))
    w = np.array([s.w for s in states])
    e_v = np.linalg.norm(_bdf_alpha_rate(r, dt, alpha) - vel, axis=2).max() / np.linalg.norm(vel, axis=2).max()
    Om = np.einsum("tnji,tnjk->tnik", R, _bdf_alpha_rate(R, dt, alpha))
    wv = 0.5 * np.stack(
        [Om[..., 2, 1] - Om[..., 1, 2], Om[..., 0, 2] - Om[..., 2, 0], Om[..., 1, 0] - Om[..., 0, 1]], axis=-1
    )
    e_w = np.linalg.norm(wv - w, axis=2).max() / np.linalg.norm(w, axis=2).max()
    return e_v, e_w


def test_carried_velocities_are_the_time_rate_of_the_backbone_under_eq_28():
    """R q and omega equal eq. 28's own rate of the produced r(t) and R(t), up to the spatial error only.

    The central-difference check above mixes in the time-truncation difference between a central difference
    and BDF-alpha on an abrupt release (> 2 % on the first steps). Applying eq. 28 itself to the recorded
    backbone removes that (with the plain eq. 28 start, solver.startup_steps = 0, so that the recorded
    history is all eq. 28's): what is left is the consistency of the compatibility equations (q' = v_t - u x q +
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
        arm = make(
            {
                "arm.gravity": [0.0, 0.0, 0.0],
                "arm.viscosity": 0.0,
                "solver.alpha": -0.5,
                "solver.dt": 5e-3,
                "solver.n_nodes": N,
            }
        )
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
    diags = [arm.step([10e3] * 3).diagnostics for _ in range(5)]
    # alpha = -0.2, dt = 1 ms: c0 = 1.625 / dt; shear family lambda = c0 sqrt(rho / (G + c0 eta))
    lam_L = lambda c0: c0 * np.sqrt(1100.0 / (350e3 / 2.96 + c0 * 1500.0)) * 0.17  # noqa: E731
    c0 = 1.3 / (1e-3 * 0.8)
    d = diags[4]  # after the 4 start-up steps
    assert d.lambda_L == pytest.approx(lam_L(c0), rel=1e-9) and 5.0 < d.lambda_L < 7.0
    assert d.converged and d.iterations >= 1 and d.residual <= 1e-8 and d.wall_time > 0 and d.substeps == 1
    for d in diags[:4]:  # the start-up's sub-steps of dt/4 report their own (larger) lambda L
        assert d.substeps == 4 and "start-up" in d.message and d.lambda_L == pytest.approx(lam_L(4 * c0), rel=1e-9)
        assert d.converged and d.residual <= 1e-8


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

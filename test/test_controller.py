"""The PID sliding-mode controller against closed forms: a point-mass plant, limits, allocation, estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from softarm_ros.arm import ArmParameters
from softarm_ros.config import settings, validate
from softarm_ros.control import (
    ChamberMap,
    ControllerSettings,
    SlidingModeController,
    TipMeasurement,
    TipWrenchEstimator,
    controller_defaults,
)
from softarm_ros.control.smc import _sat_clip, _sat_printed
from softarm_ros.errors import ConfigError

AREA = math.pi * 0.01**2
EA = 350e3 * 0.6e-3
L0 = 0.17


def _params(**over):
    p = controller_defaults()
    p.update({f"controller.{k}": v for k, v in over.items()})
    return p


def _meas(t, z, vz=0.0, force=None, R=None):
    return TipMeasurement(
        t=t,
        position=np.array([0.0, 0.0, z]),
        rotation=np.eye(3) if R is None else R,
        velocity=np.array([0.0, 0.0, vz]),
        angular_velocity=np.zeros(3),
        force=None if force is None else np.array([0.0, 0.0, force]),
        moment=np.zeros(3),
    )


class PointMass:
    """A tip mass on a linear Kelvin-Voigt spring (the rod reduced to n_L = k (z - L0) + c z'), along z."""

    def __init__(self, m=0.2, k=EA / L0, c=3 * 1500 * 0.6e-3 / L0, g=9.81, z0=None):
        self.m, self.k, self.c, self.g = m, k, c, g
        self.z = L0 + m * g / k if z0 is None else z0
        self.v = 0.0

    def n_L(self, z=None, v=None):
        z = self.z if z is None else z
        v = self.v if v is None else v
        return self.k * (z - L0) + self.c * v

    def step(self, pressure, dt):
        F = AREA * float(np.sum(pressure))

        def f(z, v):
            return v, (F + self.m * self.g - self.n_L(z, v)) / self.m

        z, v = self.z, self.v
        k1 = f(z, v)
        k2 = f(z + dt / 2 * k1[0], v + dt / 2 * k1[1])
        k3 = f(z + dt / 2 * k2[0], v + dt / 2 * k2[1])
        k4 = f(z + dt * k3[0], v + dt * k3[1])
        self.z = z + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        self.v = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])


def _closed_form_error(t, e0, c1, c2, c3, K):
    """e1(t) when sigma' = -K sigma exactly: x = int e1 obeys (D + K)(c2 D^2 + c1 D + c3) x = 0."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-K * c3 / c2, -(K * c1 + c3) / c2, -(K * c2 + c1) / c2]])
    return np.array([(expm(A * ti) @ np.array([0.0, e0, 0.0]))[1] for ti in t])


@pytest.mark.parametrize(("saturation", "K"), [("printed", 1000.0), ("clip", 500.0 + 500.0 / 10.0)])
def test_point_mass_error_follows_the_sliding_closed_form(saturation, K):
    # sigma' = -k1 sigma - k2 sat(sigma/phi) is linear for small sigma: printed sat gives K = k1 + k2,
    # clip gives K = k1 + k2/phi (docs/model.md errata on eq. 21). The error then solves a linear ODE.
    dt = 1e-5
    ctl = SlidingModeController.from_config(_params(rate=1 / dt, slew_rate=1e10, saturation=saturation))
    plant = PointMass()
    z_des = L0 + 0.02
    plant.z = z_des - 1e-3  # start 1 mm short of the set-point, at rest
    plant.v = 0.0
    times = np.arange(0.0, 0.25, dt)
    err = np.empty_like(times)
    for i, t in enumerate(times):
        out = ctl.update(_meas(t, plant.z, plant.v, plant.n_L()), np.array([0, 0, z_des]), np.zeros(3), np.zeros(3))
        err[i] = out.e1[2]
        assert not out.saturated
        plant.step(out.pressure, dt)
    ref = _closed_form_error(times, -1e-3, 5.0, 0.1, 1.0, K)
    assert np.max(np.abs(err - ref)) < 1e-3 * 1e-3  # within 0.1 % of the initial error (ZOH at 100 kHz)
    # the slow pole of the surface (c1/c3 = 5 s) leaves e1 = -0.40 % of the step after the fast transient
    assert err[-1] / -1e-3 == pytest.approx(ref[-1] / -1e-3, abs=2e-5)


def test_saturation_functions():
    x = np.array([3.0, 12.0, -15.0, -9.99])
    np.testing.assert_array_equal(_sat_printed(x, 10.0), [3.0, 1.0, -1.0, -9.99])  # eq. 21 as printed
    np.testing.assert_array_equal(_sat_clip(x, 10.0), [0.3, 1.0, -1.0, -0.999])


def test_pressure_limits_and_anti_windup():
    dt = 1e-3
    ctl = SlidingModeController.from_config(_params(p_max=20e3))
    plant = PointMass()
    z_far = L0 + 0.03  # needs about 33 kPa: beyond p_max = 20 kPa
    frozen = None
    for k in range(600):
        out = ctl.update(
            _meas(k * dt, plant.z, plant.v, plant.n_L()), np.array([0, 0, z_far]), np.zeros(3), np.zeros(3)
        )
        assert np.all(out.pressure <= 20e3) and np.all(out.pressure >= 0.0)
        if k > 50:
            assert out.saturated
            if frozen is None:
                frozen = out.integral.copy()
            np.testing.assert_array_equal(out.integral, frozen)  # no wind-up while saturated
        plant.step(out.pressure, dt)
    # the arm sits where 20 kPa puts it: F = 3 A p_max balances the spring and the weight
    assert plant.z == pytest.approx(L0 + (3 * AREA * 20e3 + 0.2 * 9.81) / (EA / L0), abs=2e-6)


def test_slew_rate_bounds_every_change():
    dt = 1e-3
    ctl = SlidingModeController.from_config(_params(slew_rate=2e6))
    plant = PointMass()
    prev = np.zeros(3)
    for k in range(300):
        z_des = L0 + (0.02 if k >= 10 else 0.002)
        out = ctl.update(
            _meas(k * dt, plant.z, plant.v, plant.n_L()), np.array([0, 0, z_des]), np.zeros(3), np.zeros(3)
        )
        assert np.all(np.abs(out.pressure - prev) <= 2e6 * dt * (1 + 1e-12))
        prev = out.pressure
        plant.step(out.pressure, dt)


def test_slew_step_is_the_rate_times_the_real_update_interval():
    """Updates every 3 ms (a mocap-rate loop) with a 1 kHz controller: each command may move by slew_rate x 3 ms =
    6000 Pa, not by one nominal period's 2000 Pa (docs/model.md, "The control law in one frame": every command is
    limited by controller.slew_rate). A far set-point keeps the command on the slew limit: it ramps by exactly
    6000 Pa an update (and an update off the 1 kHz schedule is held, not counted as an interval).

    With the step computed from the nominal period (1 ms) it failed: 2000 Pa an update."""
    slew, dt = 2e6, 3e-3
    ctl = SlidingModeController.from_config(_params(slew_rate=slew, rate=1000.0))
    z, far = L0 + 0.2 * 9.81 / (EA / L0), np.array([0.0, 0.0, L0 + 0.05])
    prev = np.zeros(3)
    for k in range(6):
        out = ctl.update(_meas(k * dt, z, 0.0, 0.2 * 9.81), far, np.zeros(3), np.zeros(3))
        assert out.updated
        step = (slew * dt) if k else (slew * 1e-3)  # the first update has no interval: one nominal period
        np.testing.assert_allclose(out.pressure - prev, step, rtol=1e-9)
        prev = out.pressure
    out = ctl.update(_meas(5 * dt + 0.5e-3, z, 0.0, 0.2 * 9.81), far, np.zeros(3), np.zeros(3))
    assert not out.updated  # 0.5 ms is not on the 1 kHz schedule: held
    out = ctl.update(_meas(6 * dt, z, 0.0, 0.2 * 9.81), far, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(out.pressure - prev, slew * dt, rtol=1e-9)


def test_reset_forgets_the_integral_and_runs_as_a_fresh_controller():
    """After reset() the controller is a new one: integral zero, schedule restarted, and the same commands as a
    controller just built, update for update, to the bit.

    With reset() keeping its integral it failed: the integral of the first run was still there."""
    z = L0 + 0.2 * 9.81 / (EA / L0)
    target = np.array([0, 0, z + 0.005])
    used = SlidingModeController.from_config(_params())
    for k in range(50):
        out = used.update(_meas(k * 1e-3, z, 0.0, 1.962), target, np.zeros(3), np.zeros(3))
    assert out.integral[2] < -1e-5  # 5 mm below the set-point for 50 ms: the error integrated
    used.reset()
    np.testing.assert_array_equal(used.integral, np.zeros(3))
    np.testing.assert_array_equal(used.last.pressure, np.zeros(3))
    fresh = SlidingModeController.from_config(_params())
    for k in range(20):
        t = 1.0 + k * 1e-3
        a = used.update(_meas(t, z, 0.0, 1.962), target, np.zeros(3), np.zeros(3))
        b = fresh.update(_meas(t, z, 0.0, 1.962), target, np.zeros(3), np.zeros(3))
        np.testing.assert_array_equal(a.data, b.data)
        assert a.updated == b.updated


def test_non_finite_input_holds_the_last_good_command():
    ctl = SlidingModeController.from_config(_params())
    z = L0 + 0.2 * 9.81 / (EA / L0)
    good = ctl.update(_meas(0.0, z, 0.0, 0.2 * 9.81), np.array([0, 0, z + 0.005]), np.zeros(3), np.zeros(3))
    for k, bad in enumerate(
        [_meas(0.001, math.nan, 0.0, 1.962), _meas(0.002, z, math.inf, 1.962), _meas(0.003, z, 0.0, math.nan)], start=1
    ):
        out = ctl.update(bad, np.array([0, 0, z + 0.005]), np.zeros(3), np.zeros(3))
        np.testing.assert_array_equal(out.pressure, good.pressure)
        assert out.nonfinite == k and np.all(np.isfinite(out.pressure))
    nan_sp = ctl.update(_meas(0.004, z, 0.0, 1.962), np.array([0, 0, math.nan]), np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(nan_sp.pressure, good.pressure)
    after = ctl.update(_meas(0.005, z, 0.0, 1.962), np.array([0, 0, z + 0.005]), np.zeros(3), np.zeros(3))
    assert after.nonfinite == 4 and not np.array_equal(after.pressure, good.pressure)


def test_own_rate_holds_between_periods():
    ctl = SlidingModeController.from_config(_params(rate=250.0))
    z = L0 + 0.2 * 9.81 / (EA / L0)
    updated = [
        ctl.update(_meas(k * 1e-3, z, 0.0, 1.962), np.array([0, 0, z + 1e-3 * k]), np.zeros(3), np.zeros(3)).updated
        for k in range(13)
    ]
    assert [k for k, u in enumerate(updated) if u] == [0, 4, 8, 12]


def test_equal_allocation_is_eq27():
    cmap = ChamberMap.of(settings(ArmParameters, {}))  # A_i = AREA, d = 0.03 m
    a = cmap.equal(28.2743, np.zeros(3), np.full(3, 1e5))
    np.testing.assert_allclose(a.pressure, 28.2743 / (3 * AREA))
    assert a.fz_met and a.fz == pytest.approx(28.2743)


def _wrench_by_eq5(pressure, d=0.03):
    """Tip force and moment of the chambers, body frame: F = sum P_i A_i e3, M = sum p_i x F_i (eq. 5, 10)."""
    p = [np.array([-d, 0, 0]), np.array([d / 2, math.sqrt(3) / 2 * d, 0]), np.array([d / 2, -math.sqrt(3) / 2 * d, 0])]
    F = sum(P * AREA * np.array([0, 0, 1.0]) for P in pressure)
    M = sum(np.cross(pi, P * AREA * np.array([0, 0, 1.0])) for pi, P in zip(p, pressure))
    return F[2], M


def test_orientation_allocation_solves_the_chamber_map():
    cmap = ChamberMap.of(settings(ArmParameters, {}))  # A_i = AREA, d = 0.03 m
    a = cmap.with_moment(30.0, np.array([0.05, -0.2]), np.zeros(3), np.full(3, 1e5))
    fz, M = _wrench_by_eq5(a.pressure)
    assert fz == pytest.approx(30.0, rel=1e-12)
    np.testing.assert_allclose(M, [0.05, -0.2, 0.0], atol=1e-12)
    assert a.moment_fraction == 1.0 and a.fz_met
    # docs/model.md: a couple dM_y needs dP1 = +2 D, dP2 = dP3 = -D with D = dM_y / (3 d A_i)
    b = cmap.with_moment(30.0, np.array([0.0, 0.1]), np.zeros(3), np.full(3, 1e5))
    D = 0.1 / (3 * 0.03 * AREA)
    np.testing.assert_allclose(b.pressure - 30.0 / (3 * AREA), [2 * D, -D, -D], rtol=1e-10)


def test_orientation_allocation_keeps_the_force_and_says_when_the_moment_does_not_fit():
    cmap = ChamberMap.of(settings(ArmParameters, {}))  # A_i = AREA, d = 0.03 m
    fz = 3 * AREA * 15.4e3  # the disturbance case: pressures already lowered for the pull
    a = cmap.with_moment(fz, np.array([0.0, 1.0]), np.zeros(3), np.full(3, 1e5))
    assert a.fz_met and a.fz == pytest.approx(fz, rel=1e-12)
    assert 0.0 < a.moment_fraction < 1.0
    np.testing.assert_allclose(a.pressure, [3 * 15.4e3, 0.0, 0.0], atol=1e-6)  # chamber 1 up, 2 and 3 down
    assert _wrench_by_eq5(a.pressure)[1][1] == pytest.approx(AREA * 0.03 * 3 * 15.4e3, rel=1e-9)
    # an axial force beyond the limits is clipped and reported
    c = cmap.equal(3 * AREA * 150e3, np.zeros(3), np.full(3, 1e5))
    assert not c.fz_met and np.all(c.pressure == 1e5)


def test_estimator_is_exact_for_a_straight_arm_at_rest():
    p = controller_defaults()
    est = TipWrenchEstimator.from_config(p)
    # docs/model.md number 3: home z_L = L0 + (m_t g L0 + rho A g L0^2 / 2) / (EA) with n_L = m_t g
    z_home = L0 + (0.2 * 9.81 * L0 + 1100 * 0.6e-3 * 9.81 * L0**2 / 2) / EA
    n, m = est.estimate(np.array([0, 0, z_home]), np.eye(3), np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(n, [0, 0, 0.2 * 9.81], atol=1e-9)
    np.testing.assert_allclose(m, 0.0, atol=1e-15)
    # number 1 (no gravity): z_L = L0 (1 + F / EA), n_L = F
    est0 = TipWrenchEstimator.from_config(validate({"arm.gravity": [0.0, 0.0, 0.0]}, base=p))
    F = 3 * AREA * 30e3
    n, _ = est0.estimate(np.array([0, 0, L0 * (1 + F / EA)]), np.eye(3), np.zeros(3), np.zeros(3))
    assert n[2] == pytest.approx(F, rel=1e-12)


def test_estimator_viscous_term_is_the_kelvin_voigt_axial_damping_3_eta_a():
    """A straight arm (no gravity) under a known uniform strain history eps(t) = eps0 sin(w t): the estimate is the
    integral of eq. 12's axial law along the arm (docs/model.md, "The equations": V_l[2] = 3 eta A) over L0,
    N = E A eps + 3 eta A eps' + rho A L0 a / 3 (control/estimator.py, the tip velocity L0 eps', the velocity
    growing linearly to the tip, a = L0 eps''), from the raw Table 3 values, not the estimator's constants.

    With eta A in place of 3 eta A in the estimator it failed: the viscous term one third of the closed form."""
    p = validate({"arm.gravity": [0.0, 0.0, 0.0]}, base=controller_defaults())
    est = TipWrenchEstimator.from_config(p)
    E, eta, A, rho, L = (
        float(p[k]) for k in ("arm.youngs_modulus", "arm.viscosity", "arm.area", "arm.density", "arm.length")
    )
    eps0, w = 0.05, 2 * math.pi * 3.0  # 5 % strain at 3 Hz: strain rates up to 0.94 1/s
    for t in np.linspace(0.0, 0.5, 26):
        eps, eps_rate, eps_acc = eps0 * math.sin(w * t), eps0 * w * math.cos(w * t), -eps0 * w**2 * math.sin(w * t)
        r, v, a = (np.array([0.0, 0.0, x]) for x in (L * (1 + eps), L * eps_rate, L * eps_acc))
        n, m = est.estimate(r, np.eye(3), v, np.zeros(3), a)
        N = E * A * eps + 3 * eta * A * eps_rate + rho * A * L * (L * eps_acc) / 3
        assert n[2] == pytest.approx(N, rel=1e-12, abs=1e-12), t
        np.testing.assert_array_equal(n[:2], 0.0)
        # the viscous term alone: the same pose at rest and moving
        n_rest, _ = est.estimate(r, np.eye(3), np.zeros(3), np.zeros(3), a)
        assert n[2] - n_rest[2] == pytest.approx(3 * eta * A * eps_rate, rel=1e-9, abs=1e-12), t


def test_estimator_against_the_engine_statics():
    from softarm_ros.model import CosseratArm

    p = controller_defaults()
    arm = CosseratArm.from_config(p)
    est = TipWrenchEstimator.from_config(p)
    st = arm.statics(pressure=[30e3, 30e3, 30e3]).state
    n, _ = est.estimate(st.tip_position, st.tip_rotation, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(n, st.tip_force, rtol=1e-6, atol=1e-6)
    # bending (number 2): the constant-curvature moment estimate within 1 % of the engine's m(L)
    p0 = validate({"arm.gravity": [0.0, 0.0, 0.0], "arm.tip_mass": 0.0}, base=p)
    st = CosseratArm.from_config(p0).statics(pressure=[0.0, 40e3, 40e3]).state
    _, m = TipWrenchEstimator.from_config(p0).estimate(st.tip_position, st.tip_rotation, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(m, st.tip_moment, rtol=0.01, atol=0.01 * abs(st.tip_moment[1]))


def test_paper_gains_are_the_defaults_and_bad_gains_are_refused():
    s = ControllerSettings.from_config(controller_defaults())
    assert (s.c1, s.c2, s.c3, s.k1, s.k2, s.phi) == (5.0, 0.1, 1.0, 500.0, 500.0, 10.0)
    assert (s.saturation, s.rate, s.p_min, s.p_max) == ("printed", 1000.0, 0.0, 100e3)
    for key, value in (
        ("controller.c2", 0.0),
        ("controller.k1", -1.0),
        ("controller.phi", math.nan),
        ("controller.saturation", "tanh"),
        ("controller.allocation", "magic"),
    ):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            validate({key: value}, base=controller_defaults())
    with pytest.raises(ConfigError, match="p_min"):
        ControllerSettings.from_config(_params(p_min=50e3, p_max=40e3))


@pytest.mark.parametrize(
    "over",
    [
        {},
        {"allocation": "orientation_hold"},
        {"force_source": "estimate"},
        {"projection": "tip_axis", "saturation": "clip"},
    ],
)
def test_quaternion_and_matrix_inputs_give_the_same_command_bit_for_bit(over):
    """The runner hands the tip quaternion, the controller node the matrix it rebuilt from the pose message's
    quaternion: both must feed the law identical numbers (the lockstep graph equals the one-process run)."""
    from scipy.spatial.transform import Rotation

    from softarm_ros.arm.rotations import quaternion_to_matrix

    rng = np.random.default_rng(3)
    a, b = SlidingModeController.from_config(_params(**over)), SlidingModeController.from_config(_params(**over))
    for k in range(20):
        q = Rotation.from_rotvec(rng.normal(0.0, 0.2, 3)).as_quat()
        r, v, w, n, m = (rng.normal(s, 0.01, 3) for s in (0.0, 0.0, 0.0, 2.0, 0.0))
        r[2] += 0.18
        sp = (np.array([0.0, 0.0, 0.19]), np.zeros(3), np.zeros(3))
        by_q = a.update(TipMeasurement(k * 1e-3, r, None, v, w, n, m, quaternion=q), *sp)
        by_R = b.update(TipMeasurement(k * 1e-3, r, quaternion_to_matrix(q), v, w, n, m), *sp)
        np.testing.assert_array_equal(by_q.data, by_R.data)
        assert by_q.updated and by_q.nonfinite == 0 and np.all(np.isfinite(by_q.pressure))
    np.testing.assert_array_equal(a.integral, b.integral)


def test_hold_commands_zero_keeps_the_integral_and_resumes_from_it():
    """The estop's hold (docs/graph.md): zero pressure, the integral neither reset nor integrated over the hold."""
    ctl = SlidingModeController.from_config(_params())
    z = L0 + 0.2 * 9.81 / (EA / L0)
    target = np.array([0, 0, z + 0.005])
    for k in range(20):
        out = ctl.update(_meas(k * 1e-3, z, 0.0, 1.962), target, np.zeros(3), np.zeros(3))
    before = ctl.integral.copy()
    assert np.all(out.pressure > 0) and before[2] < 0  # below the set-point: pushing, error integrated
    for k in range(20, 520):  # half a second of estop
        held = ctl.hold(k * 1e-3)
        np.testing.assert_array_equal(held.pressure, np.zeros(3))
        assert not held.updated
    np.testing.assert_array_equal(held.integral, before)
    np.testing.assert_array_equal(ctl.integral, before)
    resumed = ctl.update(_meas(0.52, z, 0.0, 1.962), target, np.zeros(3), np.zeros(3))
    assert resumed.updated
    # at most one period's worth of integration after the release (none while the command slews), not 0.5 s of it
    assert abs(resumed.integral[2] - before[2]) <= 0.005 * 1e-3 * (1 + 1e-9)
    # and the command slews up from the held zero, one slew step (slew_rate x period) at most
    assert np.all(resumed.pressure <= float(_params()["controller.slew_rate"]) * 1e-3 * (1 + 1e-9))

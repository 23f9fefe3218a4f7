"""Issue 3's acceptance 1-5 on the full paper arm (engine + controller + trajectory in lockstep).

Each run's numbers are printed (``pytest -s``) for the README's results table.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from softarm_ros.arm import ArmParameters
from softarm_ros.config import settings
from softarm_ros.control import ControllerSettings, SlidingModeController
from softarm_ros.sim import Lockstep, load_scenario, make_arm, parse_scenario, run_scenario
from softarm_ros.sim.metrics import disturbance_metrics, step_metrics, tracking_metrics

P_MIN, P_MAX = 0.0, 100e3
ROBUST_PLANT = {"arm.youngs_modulus": 1.2 * 350e3, "arm.viscosity": 0.7 * 1500.0, "arm.tip_mass": 1.25 * 0.2}


def _scenario(repo, name, sets=()):
    return load_scenario(repo / "config" / "scenarios" / f"{name}.yaml", list(sets))


def _assert_commands_in_limits(result, p_min=P_MIN, p_max=P_MAX):
    """Acceptance 5: every command of the run is finite and inside [p_min, p_max]; none was held for NaN."""
    for col in ("p1_cmd", "p2_cmd", "p3_cmd", "p1", "p2", "p3"):
        p = result.column(col)
        assert np.all(np.isfinite(p)), col
        assert p.min() >= p_min and p.max() <= p_max, (col, p.min(), p.max())
    assert result.nonfinite == 0


def _steps(sc, result):
    traj = sc.make_trajectory(np.array([0.0, 0.0, result.column("tip_z")[0]]))
    return step_metrics(
        result.column("t"), result.column("tip_z"), traj.events(), traj.start[2], [p[2] for p in traj.points]
    )


def _assert_setpoint_acceptance(steps, label):
    for m in steps:
        print(
            f"{label}: step {1e3 * m.z_from:.2f} -> {1e3 * m.z_to:.2f} mm: overshoot {m.overshoot_percent:.4f} %, "
            f"end-of-hold error {1e3 * m.end_error:.6f} mm, settled in {m.settling_time:.3f} s"
        )
        assert m.overshoot_percent <= 1.0
        assert m.end_error <= 0.02e-3
        assert m.settling_time < 1.0


def test_setpoint_acceptance_1(repo):
    sc = _scenario(repo, "setpoint")
    result = run_scenario(sc)
    steps = _steps(sc, result)
    assert len(steps) == 3
    _assert_setpoint_acceptance(steps, "set-point, n_L from the plant")
    _assert_commands_in_limits(result)
    # equal pressures (eq. 27)
    np.testing.assert_array_equal(result.column("p1_cmd"), result.column("p2_cmd"))
    np.testing.assert_array_equal(result.column("p1_cmd"), result.column("p3_cmd"))


def test_setpoint_acceptance_1_with_the_estimated_force(repo):
    sc = _scenario(repo, "setpoint", ["controller.force_source=estimate"])
    result = run_scenario(sc)
    _assert_setpoint_acceptance(_steps(sc, result), "set-point, n_L estimated")
    _assert_commands_in_limits(result)
    # the estimate is what the controller used: its axial command differs from the plant-force run
    plant = run_scenario(_scenario(repo, "setpoint"))
    diff = np.abs(result.column("fz_cmd") - plant.column("fz_cmd"))
    assert diff.max() > 1e-4
    print(f"estimated vs plant n_L: axial command differs by at most {diff.max():.2e} N")


def test_double_sine_acceptance_2(repo):
    sc = _scenario(repo, "double_sine")
    result = run_scenario(sc)
    traj = sc.make_trajectory(np.array([0.0, 0.0, result.column("tip_z")[0]]))
    rms, peak = tracking_metrics(result.column("t"), result.column("e1"), traj.sine_start)
    print(f"double sine after the positioning move: RMS {1e3 * rms:.4f} mm, peak {1e3 * peak:.4f} mm")
    assert rms <= 0.1e-3
    _assert_commands_in_limits(result)
    # it really tracked the paper's curve: z_des spans 0.175 .. 0.2205 m
    z_des = result.column("z_des")[result.column("t") >= traj.sine_start]
    assert z_des.min() == pytest.approx(0.175, abs=1e-6) and z_des.max() > 0.22


def _disturbance_run(repo, allocation):
    sc = _scenario(repo, "disturbance", [f"controller.allocation={allocation}"])
    result = run_scenario(sc)
    (pulse,) = sc.disturbance.pulses
    P = np.stack([result.column(f"p{i}_cmd") for i in (1, 2, 3)], axis=1)
    m = disturbance_metrics(
        result.column("t"),
        result.column("tip_z"),
        result.column("z_des"),
        result.column("tilt_deg"),
        P,
        pulse.t,
        pulse.t + pulse.duration,
    )
    print(
        f"disturbance, {allocation}: deviation {1e3 * m.deviation:.3f} mm, max error from 0.5 s after the pulse "
        f"{1e3 * m.after:.3f} mm, peak tilt {m.peak_tilt_deg:.2f} deg, mean pressure change during the pulse "
        f"{np.round(m.pressure_change / 1e3, 2).tolist()} kPa"
    )
    _assert_commands_in_limits(result)
    return m, result


def test_disturbance_acceptance_3(repo):
    eq, _ = _disturbance_run(repo, "equal")
    oh, result = _disturbance_run(repo, "orientation_hold")
    for m in (eq, oh):
        assert m.deviation <= 2.5e-3
        assert m.after <= 0.25e-3
    # docs/model.md: the 1 N m couple on the printed tip inertia tilts the equal-pressure arm about 18 deg
    assert 15.0 <= eq.peak_tilt_deg <= 21.0
    assert oh.peak_tilt_deg <= 0.7 * eq.peak_tilt_deg
    print(f"orientation hold lowers the peak tilt by {100 * (1 - oh.peak_tilt_deg / eq.peak_tilt_deg):.1f} %")
    # Fig. 15: chamber 1 up, chambers 2 and 3 down while the pulse acts
    assert oh.pressure_change[0] > 0.0 and oh.pressure_change[1] < 0.0 and oh.pressure_change[2] < 0.0
    # equal pressures all fall together (the pull needs 21.2 kPa less, docs/model.md)
    assert np.all(eq.pressure_change < 0.0)
    # the allocation said when it could not meet the moment command
    assert result.column("moment_fraction").min() < 1.0


def _fit_final_error(t, e, t_from):
    m = t >= t_from
    (a, b, lam), _ = curve_fit(
        lambda x, a, b, lam: a + b * np.exp(-lam * (x - t_from)), t[m], e[m], p0=[0.0, e[m][0], 0.2]
    )
    return a, b, lam


def test_robustness_acceptance_4():
    # the plant's E +20 %, eta -30 %, tip mass +25 %; the controller keeps the nominal model
    doc = {
        "duration": 9.0,
        "controller": {},
        "plant": ROBUST_PLANT,
        "trajectory": {"type": "setpoints", "t0": 0.5, "blend": 0.3, "points": [{"z": 0.2, "hold": 8.5}]},
    }
    sc = parse_scenario(doc)
    result = run_scenario(sc)
    _assert_commands_in_limits(result)
    (step,) = _steps(sc, result)
    assert step.settling_time < 1.0 and step.overshoot_percent <= 1.0
    t, e = result.column("t"), result.column("e1")
    a, b, lam = _fit_final_error(t, e, 2.0)
    # zero steady-state error: the error decays to 0 with the surface's slow pole, the root of
    # c2 s^2 + c1 s + c3 = 0 nearest 0 (the integral term's time constant, about 5 s)
    slow = (-5.0 + math.sqrt(25.0 - 0.4)) / 0.2
    print(
        f"robustness: settled in {step.settling_time:.3f} s, overshoot {step.overshoot_percent:.3f} %, error fit "
        f"{a:.2e} + {b:.2e} exp(-{lam:.4f} t) m (slow pole {-slow:.4f} 1/s), error at {t[-1]:.1f} s "
        f"{1e3 * e[-1]:.5f} mm"
    )
    assert abs(a) < 1e-7
    assert lam == pytest.approx(-slow, rel=0.02)
    # without the integral the same mismatch leaves the closed-form offset
    # e = dm g c2 / (m_nominal (k1 + k2) c1) (the weight the nominal model misses, divided by the gain)
    short = parse_scenario({**doc, "duration": 4.0}, sets=["controller.c3=0"])
    e0 = run_scenario(short).column("e1")
    expected = 0.05 * 9.81 * 0.1 / (0.2 * 1000.0 * 5.0)
    print(f"robustness without the integral: steady error {1e3 * e0[-1]:.5f} mm (closed form {1e3 * expected:.5f})")
    assert e0[-1] == pytest.approx(expected, rel=0.01)


class _FaultyController(SlidingModeController):
    """The real controller, fed a corrupted measurement (NaN tip position) at chosen steps (1 ms each)."""

    def __init__(self, params: dict, bad_steps: set[int]) -> None:
        super().__init__(ControllerSettings.from_config(params), settings(ArmParameters, params))
        self.bad_steps = bad_steps

    def update(self, meas, r_des, v_des, a_des):
        if round(meas.t * 1000) in self.bad_steps:
            meas.position = np.array([np.nan, 0.0, np.nan])
        return super().update(meas, r_des, v_des, a_des)


def test_nan_never_reaches_a_pressure_acceptance_5():
    doc = {
        "duration": 2.0,
        "controller": {},
        "trajectory": {"type": "setpoints", "t0": 0.2, "blend": 0.3, "points": [{"z": 0.19, "hold": 1.8}]},
    }
    sc = parse_scenario(doc)
    bad = {300, 301, 302, 900}
    ctl = _FaultyController(sc.params, bad)
    loop = Lockstep(make_arm(sc.plant_params), controller=ctl, trajectory=sc.make_trajectory)
    sample = loop.start()
    applied = []
    for _ in range(sc.n_steps):
        sample = loop.advance()
        applied.append(sample.pressure)
    applied = np.array(applied)
    assert ctl.nonfinite == len(bad)
    assert np.all(np.isfinite(applied)) and applied.min() >= P_MIN and applied.max() <= P_MAX
    # a held command is the last good one
    assert sample.state.tip_position[2] == pytest.approx(0.19, abs=1e-6)


def test_bench_closed_loop_json_shape():
    """`softarm bench --case closed_loop` reports both scenarios, the step split into engine and controller+runner."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    softarm = str(Path(sys.executable).with_name("softarm"))
    p = subprocess.run(
        [softarm, "bench", "--case", "closed_loop", "--repeat", "1", "--closed-loop-duration", "0.02", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["baseline_s"] > 0  # the baseline measured in the same command
    cl = out["closed_loop"]
    assert cl["target_real_time_factor"] == 50.0
    for name in ("setpoint", "double_sine"):
        run = cl[name]
        assert run["simulated_s"] == pytest.approx(0.02) and run["nonfinite"] == 0
        for key in (
            "wall_s",
            "real_time_factor",
            "real_time_factor_median_step",
            "step_median_s",
            "engine_step_median_s",
            "real_time_factor_engine_only",
        ):
            assert run[key] > 0, key
        assert 0 < run["engine_step_median_s"] < run["step_median_s"]
        assert run["control_runner_step_median_s"] > 0 and 0 < run["control_runner_share"] < 1
        assert len(run["real_time_factor_runs"]) == 1
    bad = subprocess.run(
        [softarm, "bench", "--case", "closed_loop", "--closed-loop-duration", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--closed-loop-duration" in bad.stderr and "Traceback" not in bad.stderr


def test_step_metrics_of_a_step_the_run_never_reached_are_nan():
    """A run shorter than its trajectory (``softarm demo --duration 2``): the unreached steps are measured as NaN,
    not an error (np.max of an empty window raised ValueError)."""
    t = np.arange(0.0, 1.0, 0.01)
    z = np.full_like(t, 0.2)
    first, second = step_metrics(t, z, [(0.0, 1.0), (1.0, 2.0)], 0.18, [0.2, 0.22])
    assert first.end_error == 0.0 and math.isfinite(first.overshoot_percent)
    assert all(math.isnan(v) for v in (second.overshoot_percent, second.end_error, second.settling_time))


class _FusedSpy(SlidingModeController):
    """Counts the fused updates (its update() is the base one, so the runner's samples go through update_state)."""

    fused = 0

    def update_state(self, *args):
        self.fused += 1
        return super().update_state(*args)


@pytest.mark.parametrize(
    "controller", [{"allocation": "orientation_hold"}, {"allocation": "equal"}, {"force_source": "estimate"}]
)
def test_fused_update_gives_the_bits_of_measurement_and_update(controller):
    """Lockstep's fused path (update_state: the tip row read in the kernel, R from the quaternion) against a twin
    controller fed measurement() + update() with the same states: the same output data, held or new, the same tip
    values, and a non-finite tip row rejected and counted by both (the plant's own state stays good)."""
    from softarm_ros.model import RodState
    from softarm_ros.model.state import NODE_LAYOUT
    from softarm_ros.sim import measurement

    doc = {
        "duration": 0.4,
        "controller": {"rate": 500.0, **controller},  # 500 Hz at dt = 1 ms: every other step is held
        "trajectory": {"type": "setpoints", "t0": 0.02, "blend": 0.2, "points": [{"z": 0.19, "hold": 0.2}]},
        # a body-frame pulse: the tip tilts and turns, so R, omega and the quaternion are not trivial
        "disturbance": [
            {"t": 0.05, "duration": 0.2, "force": [2.0, 0.0, 5.0], "moment": [0.0, -1.0, 0.3], "frame": "body"}
        ],
    }
    sc = parse_scenario(doc)
    ctl, twin = (
        _FusedSpy(ControllerSettings.from_config(sc.params), settings(ArmParameters, sc.params)),
        SlidingModeController.from_config(sc.params),
    )
    loop = Lockstep(make_arm(sc.plant_params), sc.disturbance, controller=ctl, trajectory=sc.make_trajectory)
    bad = {101, 150, 152, 153}  # due at the even steps: 150 and 152 are rejected, 101 and 153 held (not read)
    step = loop.plant.step

    def poisoned_step(pressure):  # the sample's state gets a NaN in its tip row; the engine keeps its own
        res = step(pressure)
        if loop.plant.k in bad:
            Y = res.state.Y.copy()
            Y[-1, NODE_LAYOUT[1] + loop.plant.k % 3] = math.nan  # r_x, r_y or r_z of the tip
            res.state = RodState(res.state.t, res.state.s, Y, res.state.S)
        return res

    loop.plant.step = poisoned_step
    sample = loop.start()
    held = 0
    for k in range(sc.n_steps + 1):
        if k:
            sample = loop.advance()
        tip = sample.state.tip_values()
        meas = measurement(sample.state, sample.pressure, tip)
        meas.t = sample.t  # the loop's time, as the runner's measurement had it
        ref = twin.update(meas, *sample.setpoint)
        np.testing.assert_array_equal(sample.tip, tip)
        out = sample.control
        assert out.data.tobytes() == ref.data.tobytes(), k
        assert (out.t, out.updated, out.nonfinite) == (ref.t, ref.updated, ref.nonfinite), k
        held += not out.updated
    assert ctl.fused == sc.n_steps + 1  # every sample through the fused path
    assert held >= sc.n_steps // 2 - 1  # the steps between the controller's periods
    assert ctl.nonfinite == twin.nonfinite == 2  # the bad rows of the due steps 150 and 152
    assert np.all(np.isfinite(sample.control.pressure)) and np.isfinite(sample.state.Y).all()

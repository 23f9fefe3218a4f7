"""The loop as on a real arm, in one process (docs/model.md and docs/validation.md, "Control from a measured pose").

The controller is fed only the emulated motion capture (120 Hz, 0.1 mm and 0.05 deg of noise, 5 ms late) through the
tip estimator and drives regulators with a 30 ms lag and 5 ms of dead time (config/scenarios/real_arm_*.yaml,
config/controller_hardware.yaml). The figures are the true tip's against the set-point; the targets are the ones the
loop must meet on hardware (docs/validation.md). `softarm bench --case real_arm` prints the same figures.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softarm_ros import config
from softarm_ros.arm import ArmParameters
from softarm_ros.arm.hardware import RegulatorSettings, SensorSettings
from softarm_ros.bench.real_arm import dropout_figures, run_figures
from softarm_ros.control.feedforward import SetpointFeedforward
from softarm_ros.control.measured import FeedbackState, MeasuredTip
from softarm_ros.control.smc import ControllerSettings
from softarm_ros.control.tip_estimator import EstimatorSettings
from softarm_ros.paths import config_path
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import load_scenario

# the realtime gain set with n_L from the measured tip (the paper's law, fed the estimate)
PAPER_LAW_ON_THE_ESTIMATE = (
    "controller.force_source=estimate",
    "controller.k1=20",
    "controller.k2=20",
    "controller.c1=5",
    "controller.c2=0.1",
    "controller.c3=0.5",
    "controller.rate=1000",
)


@pytest.fixture(scope="module")
def setpoint():
    return run_figures("real_arm_setpoint")[0]


def test_setpoint_acceptance_1(setpoint):
    f = setpoint
    assert f["rms_mm"] <= 0.3, f
    assert max(abs(e) for e in f["end_of_hold_mean_error_mm"]) <= 0.05, f
    assert max(f["overshoot_percent"]) <= 3.0, f
    assert f["command_above_10hz_kpa"] <= 0.5, f
    assert f["nonfinite"] == 0
    # the law ran on the estimate (not the state): every update after the first pose tracked
    states = f["steps_by_feedback_state"]
    assert states["tracking"] > 0.99 * sum(states.values()) and states["degraded"] == states["vent"] == 0, states
    assert f["feedback"]["fused"] > 0.99 * 120 * 8.0 * 0.99, f["feedback"]


def test_double_sine_acceptance_1():
    f = run_figures("real_arm_double_sine")[0]
    assert f["rms_mm"] <= 0.5, f


def test_a_100ms_dropout_in_a_hold_rises_the_error_by_at_most_0_3mm_and_recovers():
    f = dropout_figures((4.4, 4.5))
    d = f["dropout"]
    assert d["rise_mm"] <= 0.3, d
    assert d["error_at_hold_end_mm"] <= 0.1, d  # recovered by the hold's end
    assert f["feedback"]["fused"] < 120 * 8.0  # the dropout took samples


def test_a_1s_dropout_degrades_without_a_kick():
    f = dropout_figures((4.0, 5.0))
    d, states = f["dropout"], f["steps_by_feedback_state"]
    # beyond estimator.max_horizon (0.25 s) the law is fed the set-point: about 0.75 s of the 1 s at 1 kHz steps
    assert 600 <= states["degraded"] <= 800 and states["vent"] == 0, states
    assert f["feedback"]["stale_episodes"] == 1, f["feedback"]
    assert d["rise_mm"] <= 0.3 and d["error_at_hold_end_mm"] <= 0.1, d
    assert d["largest_command_step_kpa"] <= 1.0, d  # no kick: the command moves smoothly through and after it


def test_stable_with_20ms_latency_and_0_3mm_noise_acceptance_3():
    f = run_figures("real_arm_setpoint", ["sensor.latency=0.02", "sensor.position_noise=3e-4"])[0]
    assert f["rms_mm"] <= 0.3, f
    assert max(abs(e) for e in f["end_of_hold_mean_error_mm"]) <= 0.05, f
    assert f["command_above_10hz_kpa"] <= 0.5, f  # no limit cycle in the pressures


def test_a_10_percent_stiffer_arm_is_corrected_by_the_integral():
    f = run_figures("real_arm_setpoint", ["plant.arm.youngs_modulus=385000"])[0]
    assert f["rms_mm"] <= 0.5, f
    assert max(abs(e) for e in f["end_of_hold_mean_error_mm"]) <= 0.05, f


def _margins(sets=()):
    from softarm_ros.control.margins import measured_loop_margins

    p = load_scenario(config_path("scenarios/real_arm_setpoint.yaml"), list(sets)).params
    return measured_loop_margins(
        ControllerSettings.from_config(p),
        config.settings(ArmParameters, p),
        config.settings(RegulatorSettings, p),
        config.settings(SensorSettings, p),
    )


def test_the_margins_say_what_the_simulation_shows():
    """The hardware set keeps wide margins; the paper's law on the estimate through the same regulators keeps a few
    dB, and the simulated loop then rings at 1.5 mm RMS (the figure measured before this set existed)."""
    hw = _margins()
    assert hw.stable and hw.phase_margin_deg >= 60.0 and hw.gain_margin_db >= 12.0, hw
    assert hw.delay_margin > 10 * hw.delay_budget, hw
    paper = _margins(PAPER_LAW_ON_THE_ESTIMATE)
    assert paper.gain_margin_db < 6.0, paper
    f = run_figures("real_arm_setpoint", PAPER_LAW_ON_THE_ESTIMATE)[0]
    assert f["rms_mm"] > 1.0, f


def test_the_feedforward_inverts_the_lag_exactly_on_a_ramp():
    """Closed form (docs/model.md, "Control from a measured pose"): a straight arm moving along its axis at a constant
    v has N = [EA(l - L0) + 3 eta A v]/L0 - rho A L0 g/2 (estimator.py), so N is linear in time and the lag's inverse
    N(t + Td) + tau dN/dt = N(z + v Td) + tau EA v / L0 holds exactly."""
    params = config.package_defaults()
    arm = config.settings(ArmParameters, params)
    tau, td, v = 0.03, 0.005, 0.05
    ff = SetpointFeedforward(arm, RegulatorSettings(tau, td, 0.0, 0.0, 0), 0.004)
    z = 0.19
    n, _ = ff.force(np.array([0.0, 0.0, z]), np.array([0.0, 0.0, v]), np.zeros(3))
    EA, VA, rhoA, L0 = arm.axial_stiffness, arm.axial_damping, arm.mass_per_length, arm.length
    g = float(arm.gravity[2])

    def axial(zz: float) -> float:
        return (EA * (zz - L0) + VA * v) / L0 - rhoA * L0 * g / 2

    expected = axial(z + v * td) + tau * EA * v / L0
    assert n[2] == pytest.approx(expected, rel=1e-9), (n, expected)
    assert abs(n[0]) < 1e-12 and abs(n[1]) < 1e-12


def _tip(sensor_sets=()):
    params = config.validate(
        {"sensor.position_noise": 1e-4, "sensor.orientation_noise": 1e-3, **dict(sensor_sets)},
        base=config.package_defaults(),
    )
    return MeasuredTip(config.settings(EstimatorSettings, params), config.settings(SensorSettings, params))


def test_a_frozen_pose_is_detected_then_degrades_then_vents():
    tip = _tip()
    s = tip.settings
    r_des, v_des = np.array([0.0, 0.0, 0.18]), np.zeros(3)
    p, q = np.array([0.0, 0.0, 0.18]), np.array([0.0, 0.0, 0.0, 1.0])
    assert tip.measurement(0.0, r_des, v_des)[1] is FeedbackState.WAITING
    assert tip.take(0.0, p, q)
    t = 0.0
    while t < s.max_horizon + s.vent_after + 0.1:  # a driver repeating its last pose at 120 Hz
        t += 1 / 120
        assert not tip.take(t, p, q)
    assert tip.estimator.counters.frozen > 100
    meas, state = tip.measurement(s.max_horizon + 0.01, r_des, v_des)
    assert state is FeedbackState.DEGRADED and np.array_equal(meas.position, r_des)
    meas, state = tip.measurement(s.max_horizon + s.vent_after + 0.01, r_des, v_des)
    assert state is FeedbackState.VENT and meas is None
    summary = tip.summary()
    assert summary["frozen"] == tip.estimator.counters.frozen and summary["stale_episodes"] == 1


def test_a_malformed_pose_is_refused_with_a_clear_error():
    tip = _tip()
    with pytest.raises(ValueError, match="not finite"):
        tip.take(0.0, [0.0, math.nan, 0.18], [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="zero quaternion"):
        tip.take(0.0, [0.0, 0.0, 0.18], [0.0, 0.0, 0.0, 0.0])
    assert not tip.estimator.started


def test_measured_feedback_without_a_sensor_is_a_config_error():
    from softarm_ros.errors import ConfigError

    sc = load_scenario(config_path("scenarios/setpoint.yaml"), ["controller.feedback=measured", "sensor.rate=0"])
    with pytest.raises(ConfigError, match="feedback = measured needs the emulated motion capture"):
        run_scenario(sc)


def test_a_3s_dropout_vents_then_the_loop_recovers_when_the_poses_return():
    """Beyond max_horizon + vent_after (2.25 s) without a pose the command is zero (the arm sinks home); the first
    poses after restart the track (the stale one, then outliers in a row: estimator.outlier_restart) and the tip is
    back on its set-point within 0.5 s."""
    from softarm_ros.sim.scenario import scenario_from_text

    text = (
        config_path("scenarios/real_arm_setpoint.yaml").read_text(encoding="utf-8").split("trajectory:")[0]
        + "trajectory: {type: setpoints, t0: 0.5, blend: 0.3, points: [{z: 0.18, hold: 5.5}]}\n"
        + "sensor: {dropouts: [[2.0, 5.0]]}\n"
    ).replace("duration: 8.0", "duration: 6.0")
    scenario = scenario_from_text(text, config_path("scenarios/real_arm_setpoint.yaml"))
    result = run_scenario(scenario)
    t, z, z_des = (result.column(c) for c in ("t", "tip_z", "z_des"))
    state, p_cmd = result.column("feedback_state"), result.column("p1_cmd")
    vent = state == 3.0
    assert vent.any() and np.all(p_cmd[vent] == 0.0)
    assert t[vent][0] == pytest.approx(2.0 + 0.25 + 2.0, abs=0.01)  # the last pose stamped before 2.0 s
    assert z[(t > 4.9) & (t < 5.0)].max() < 0.1725  # vented: the arm sank home (0.17203 m)
    fb = result.extra["feedback"]
    assert fb["stale_episodes"] == 1 and fb["restarts"] >= 1, fb
    after = t >= 5.5
    assert np.abs(z - z_des)[after].max() < 0.3e-3

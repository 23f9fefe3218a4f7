"""3-D tip position control (controller.mode: position3d; docs/model.md, "3-D position control"): the shipped circle
and 3-D set-point scenarios against issue 26's acceptance 3, the law's parts, and extension mode untouched."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from softarm_ros import contract
from softarm_ros.control import ControllerSettings, SlidingModeController, TipMeasurement, controller_defaults
from softarm_ros.control.position3d import Position3DController
from softarm_ros.graph import run_graph
from softarm_ros.model import CosseratArm
from softarm_ros.paths import config_path
from softarm_ros.sim.controllers import controller_for
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import load_scenario


@pytest.fixture(scope="module", autouse=True)
def _cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("SOFTARM_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def _run(name: str):
    sc = load_scenario(config_path(f"scenarios/{name}.yaml"))
    res = run_scenario(sc)
    c = {n: res.column(n) for n in ("t", "tip_x", "tip_y", "tip_z", "x_des", "y_des", "z_des")}
    tip = np.stack([c["tip_x"], c["tip_y"], c["tip_z"]], axis=1)
    des = np.stack([c["x_des"], c["y_des"], c["z_des"]], axis=1)
    pressures = np.stack([res.column(f"p{i}_cmd") for i in (1, 2, 3)], axis=1)
    return sc, res, c["t"], tip, des, pressures


def test_circle_tracking_acceptance_3():
    # radius 5 mm at z = 0.21 m, period 4 s, two cycles, ideal sensing: after the blend-in RMS <= 0.05 mm, peak <= 0.2
    sc, res, t, tip, des, pressures = _run("circle")
    traj = sc.make_trajectory(tip[0])
    after = t >= traj.circle_start + traj.blend
    err = np.linalg.norm(tip - des, axis=1)[after]
    rms, peak = float(np.sqrt(np.mean(err**2))), float(err.max())
    assert rms <= 0.05e-3 and peak <= 0.2e-3, (rms, peak)
    assert rms < 0.01e-3  # measured 0.0031 mm RMS, 0.0053 mm peak: far inside the acceptance
    assert pressures.min() >= 0.0 and pressures.max() <= 100e3  # within [p_min, p_max] at every step
    assert res.nonfinite == 0
    # the set-point really is the circle: 5 mm about the axis at 0.21 m
    np.testing.assert_allclose(np.hypot(des[after, 0], des[after, 1]), 0.005, atol=1e-12)


def test_circle_on_the_emulated_real_arm_acceptance_4():
    # 120 Hz capture, 0.1 mm noise, 5 ms latency, via the estimator; regulators tau = 30 ms, Td = 5 ms: RMS <= 0.5 mm
    sc, res, t, tip, des, pressures = _run("real_arm_circle")
    traj = sc.make_trajectory(tip[0])
    after = t >= traj.circle_start + traj.blend
    err = np.linalg.norm(tip - des, axis=1)[after]
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms <= 0.5e-3, rms
    assert rms < 0.1e-3 and float(err.max()) < 0.3e-3  # measured 0.055 mm RMS, 0.153 mm peak
    assert pressures.min() >= 0.0 and pressures.max() <= 100e3 and res.nonfinite == 0


def test_3d_setpoint_steps_acceptance_3():
    # overshoot <= 5 % of the step, end-of-hold error <= 0.01 mm, pressures within bounds at every step
    sc, res, t, tip, des, pressures = _run("waypoints3d")
    traj = sc.make_trajectory(tip[0])
    prev = traj.start
    for (t_start, t_end), target in zip(traj.events(), traj.points):
        step = target - prev
        length = float(np.linalg.norm(step))
        during = (t >= t_start) & (t < t_end)
        along = (tip[during] - prev) @ (step / length)
        overshoot = max(0.0, float(along.max()) - length) / length
        end = int(np.searchsorted(t, t_end - 1e-9)) - 1
        assert overshoot <= 0.05, (target, overshoot)
        assert np.linalg.norm(tip[end] - target) <= 0.01e-3, (target, tip[end])
        prev = target
    assert pressures.min() >= 0.0 and pressures.max() <= 100e3


def test_extension_mode_builds_the_paper_s_controller_unchanged():
    params = controller_defaults()
    ctl = controller_for(params)
    assert type(ctl) is SlidingModeController  # the default, as before: the fused kernel path
    assert type(controller_for({**params, "controller.mode": "position3d"})) is Position3DController


def test_at_a_static_equilibrium_the_command_is_the_inverse_statics():
    # the tip at rest on the set-point: e = e' = 0, so the command is the feedforward, the model's exact inverse
    params = {**controller_defaults(), "controller.mode": "position3d", "controller.position3d.lead": [0.0] * 3}
    arm = CosseratArm.from_config(params)
    ctl = controller_for(params)
    want = np.array([60e3, 20e3, 40e3])
    st = arm.statics(list(want)).state
    r = st.tip_position
    meas = TipMeasurement(0.0, r, st.tip_rotation, np.zeros(3), np.zeros(3))
    out = ctl.update(meas, r, np.zeros(3), np.zeros(3))
    # the first update slews from p_min by at most slew_rate / rate = 10 kPa; later ones reach the answer
    for k in range(1, 12):
        meas.t = k * 1e-3
        out = ctl.update(meas, r, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(out.pressure, want, atol=0.5)
    assert not out.saturated and np.allclose(out.e1, 0.0)


def test_integral_is_frozen_while_a_chamber_is_clipped():
    params = {**controller_defaults(), "controller.mode": "position3d"}
    ctl = controller_for(params)
    arm = CosseratArm.from_config(params)
    st = arm.statics([0.0, 0.0, 0.0]).state
    target = st.tip_position + np.array([0.0, 0.0, -0.002])  # 2 mm above home: needs pressure below p_min = 0
    meas = TipMeasurement(0.0, st.tip_position, st.tip_rotation, np.zeros(3), np.zeros(3))
    for k in range(50):
        meas.t = k * 1e-3
        out = ctl.update(meas, target, np.zeros(3), np.zeros(3))
    assert out.saturated and np.all(out.pressure == 0.0)
    np.testing.assert_array_equal(out.integral, 0.0)  # never integrated: no windup


SHORT_CIRCLE = """
duration: 1.5
overrides: {controller.mode: position3d}
controller: {}
trajectory: {type: circle, start: home, t0: 0.1, move: 0.5, center: [0.0, 0.0, 0.2], radius: 0.004, period: 1.0,
             cycles: 1, blend: 0.3}
"""


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_position3d_lockstep_over_dds_equals_the_one_process_run(tmp_path, ros_domain):
    # acceptance 6 for the 3-D law: simulator, controller (position3d, its own static model) and trajectory nodes in
    # lockstep record the same tip, to the bit, as the one-process runner
    scenario = tmp_path / "circle.yaml"
    scenario.write_text(SHORT_CIRCLE, encoding="utf-8")
    bag = tmp_path / "lockstep.mcap"
    result = run_graph(
        scenario, record=bag, mode="lockstep", echo=None, env=ros_domain, sets=["simulator.lockstep_timeout=300.0"]
    )
    assert result.status == 0, result.reason
    ref = run_scenario(load_scenario(scenario))
    ref_xyz = np.column_stack([ref.column("tip_x"), ref.column("tip_y"), ref.column("tip_z")])
    got = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == contract.topic("tip_pose").name]
        for c, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            k = round((m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) / 1e6)
            got[k] = (m.pose.position.x, m.pose.position.y, m.pose.position.z)
    steps = sorted(got)
    assert len(steps) >= 0.95 * len(ref_xyz) and steps[-1] == len(ref_xyz) - 1
    assert np.max(np.abs(ref_xyz[steps, 0])) > 3e-3  # the tip really went round (4 mm circle)
    np.testing.assert_array_equal(np.array([got[k] for k in steps]), ref_xyz[steps])


def test_plot_xy_draws_a_3d_run(tmp_path):
    softarm = str(Path(sys.executable).with_name("softarm"))
    scenario = tmp_path / "circle.yaml"
    scenario.write_text(SHORT_CIRCLE, encoding="utf-8")
    csv_path, png = tmp_path / "c.csv", tmp_path / "c.png"
    p = subprocess.run([softarm, "simulate", str(scenario), "--csv", str(csv_path), "--quiet"], capture_output=True)
    assert p.returncode == 0, p.stderr
    header = csv_path.read_text().splitlines()[0].split(",")
    assert header[-10:] == [
        "vx_des",
        "vy_des",
        "ax_des",
        "ay_des",
        "ex",
        "ey",
        "vex",
        "vey",
        "integral_x",
        "integral_y",
    ]
    p = subprocess.run([softarm, "plot", str(csv_path), "--xy", "--out", str(png)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert png.stat().st_size > 10_000


def test_retuned_keeps_the_integral_and_the_linearisation():
    params = {**controller_defaults(), "controller.mode": "position3d"}
    ctl = controller_for(params)
    arm = CosseratArm.from_config(params)
    st = arm.statics([40e3, 40e3, 40e3]).state
    meas = TipMeasurement(0.0, st.tip_position, st.tip_rotation, np.zeros(3), np.zeros(3))
    target = st.tip_position + np.array([1e-3, 0.0, 0.0])
    for k in range(20):
        meas.t = k * 1e-3
        ctl.update(meas, target, np.zeros(3), np.zeros(3))
    new = ctl.retuned(ControllerSettings.from_config({**params, "controller.slew_rate": 2e7}))
    assert isinstance(new, Position3DController) and new.settings.slew_rate == 2e7
    assert new._int3 == ctl._int3 and new._Ji == ctl._Ji and new.updates == ctl.updates
    np.testing.assert_array_equal(new.last.pressure, ctl.last.pressure)
    meas.t = 20e-3
    a = ctl.update(meas, target, np.zeros(3), np.zeros(3))
    b = new.update(meas, target, np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(a.pressure, b.pressure)  # (no slew limit reached: the same command)

"""The controller node's core without ROS (``softarm_ros.control.node_core``): which tip state gets an answer, with
which set-point, and what the answer is (docs/graph.md "The loop", "Workspace", "Estop", "Diagnostics")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import settings as settings_
from hypothesis import strategies as st

from softarm_ros import config
from softarm_ros.control import SlidingModeController, TipMeasurement
from softarm_ros.control.node_core import SETPOINT_LEAD, TIP_KEYS, ControllerCore, Sync, step_time
from softarm_ros.messages import builders as M
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import scenario_from_text, with_duration

DT = 1e-3
MS = 1_000_000  # ns a step at DT
POSE = [0.001, -0.002, 0.172, 0.0, 0.0, 0.0, 1.0]  # position, quaternion x y z w
TWIST = [0.0, 0.0, 0.01, 0.0, 0.0, 0.0]
WRENCH = [0.0, 0.0, -2.0, 0.0, 0.0, 0.0]
R_DES, V0 = np.array([0.0, 0.0, 0.18]), np.zeros(3)


class Out:
    """The node's side: what the core asks it to publish."""

    def __init__(self) -> None:
        self.answers: list[tuple[float, np.ndarray, float]] = []  # (t, pressure, z_des)
        self.diagnostics: list[tuple[int, dict]] = []

    def publish_answer(self, out, z_des, t):
        self.answers.append((t, np.array(out.pressure), z_des))

    def publish_diagnostics(self, ns, status):
        self.diagnostics.append((ns, status))


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def _add(self, level, msg, **_):
        self.lines.append((level, msg))

    def info(self, msg, **kw):
        self._add("info", msg, **kw)

    def warning(self, msg, **kw):
        self._add("warning", msg, **kw)

    def error(self, msg, **kw):
        self._add("error", msg, **kw)


@pytest.fixture
def params():
    return config.package_defaults()


def _core(params, sync, ready=None):
    out, log = Out(), Log()
    return ControllerCore.from_config(params, sync, DT, out, log, ready), out, log


def _state(core, k, keys=TIP_KEYS) -> bool:
    complete = False
    for key in keys:
        values = {"tip_pose": POSE, "tip_twist": TWIST, "tip_wrench": WRENCH}[key]
        complete = core.take_tip(key, k * MS, values) or complete
    return complete


def _setpoint(core, k, r=R_DES):
    core.take_setpoint(k * MS, np.array(r, dtype=float), V0.copy(), V0.copy())


def test_step_time_is_the_runners_k_dt_on_the_grid():
    for k in (0, 1, 7, 999, 123_456):
        assert step_time(k * MS, DT) == k * DT  # bit for bit
    assert step_time(1_500_000, DT) == 1_500_000 * 1e-9  # off the grid: the stamp itself


def test_exact_sync_answers_each_state_with_its_own_setpoint_once(params):
    core, out, _ = _core(params, Sync.EXACT)
    assert not _state(core, 0, TIP_KEYS[:2]) and _state(core, 0, TIP_KEYS[2:])  # the third message completes it
    core.serve()
    assert out.answers == []  # the set-point of t_0 is not in yet
    _setpoint(core, 0)
    core.serve()
    assert len(out.answers) == 1 and out.answers[0][0] == 0.0 and out.answers[0][2] == R_DES[2]
    assert not _state(core, 0)  # republished: never a second answer
    core.serve()
    _setpoint(core, 1, [0.0, 0.0, 0.175])  # set-point first, state after
    _state(core, 1)
    core.serve()
    assert [a[0] for a in out.answers] == [0.0, DT] and out.answers[1][2] == 0.175
    assert core.answered == 2 and core.skipped == 0


def test_the_answer_is_the_controllers_update_bit_for_bit(params):
    core, out, _ = _core(params, Sync.EXACT)
    reference = SlidingModeController.from_config(params)
    for k in range(5):
        _setpoint(core, k)
        _state(core, k)
        core.serve()
        meas = TipMeasurement(
            t=k * DT,
            position=np.array(POSE[:3]),
            rotation=None,
            quaternion=np.array(POSE[3:]),
            velocity=np.array(TWIST[:3]),
            angular_velocity=np.array(TWIST[3:]),
            force=np.array(WRENCH[:3]),
            moment=np.array(WRENCH[3:]),
            pressure=reference.last.pressure,
        )
        expected = reference.update(meas, R_DES, V0, V0).pressure
        assert out.answers[-1][1].tobytes() == np.asarray(expected).tobytes()


def test_exact_sync_drops_a_state_whose_setpoint_will_not_come(params):
    core, out, _ = _core(params, Sync.EXACT)
    _state(core, 0)
    _state(core, 1)
    _setpoint(core, 1)  # t_0's set-point was lost: a newer one is in
    core.serve()
    assert [a[0] for a in out.answers] == [DT]
    assert core.skipped == 0  # the loop check counts the states skipped between two answers


def test_latest_sync_answers_only_the_newest_complete_state(params):
    core, out, _ = _core(params, Sync.LATEST)
    _setpoint(core, 0)
    _state(core, 0)
    core.serve()
    _state(core, 1, TIP_KEYS[:2])  # never completed
    _state(core, 2)
    _state(core, 3)
    core.serve()  # a backlog: S_2 and S_3 complete, only S_3 is answered
    assert [a[0] for a in out.answers] == [0.0, 3 * DT]
    assert not _state(core, 1, TIP_KEYS[2:])  # S_1 was dropped when S_2 completed, and is older than S_3 anyway
    assert core.skipped == 2  # S_1 and S_2 never answered
    _setpoint(core, 9, [0.0, 0.0, 0.174])  # the newest set-point, whatever its stamp
    _state(core, 4)
    core.serve()
    assert out.answers[-1][0] == 4 * DT and out.answers[-1][2] == 0.174


def test_states_wait_until_ready(params):
    ready = [False]
    core, out, _ = _core(params, Sync.EXACT, ready=lambda: ready[0])
    _setpoint(core, 0)
    _state(core, 0)
    core.serve()
    assert out.answers == []
    ready[0] = True
    core.serve()
    assert len(out.answers) == 1


def test_setpoints_outside_the_workspace_are_clamped_and_nonfinite_ones_ignored(params):
    core, out, log = _core(params, Sync.EXACT)
    core.take_setpoint(0, np.array([0.0, 0.0, np.nan]), V0, V0)
    assert any("non-finite set-point" in m for lvl, m in log.lines if lvl == "warning")
    _setpoint(core, 0, [0.0, 0.0, 5.0])
    _state(core, 0)
    core.serve()
    assert core.clamped == 1 and out.answers[0][2] == params["workspace.z_max"]
    assert any("outside the workspace" in m for lvl, m in log.lines if lvl == "warning")


def test_estop_commands_zero_and_release_resumes(params):
    core, out, log = _core(params, Sync.EXACT)
    core.set_estop(True)
    assert log.lines[-1][0] == "warning"
    for k in range(3):
        _setpoint(core, k)
        _state(core, k)
        core.serve()
    assert all(not np.any(p) for _, p, _ in out.answers) and core.estop_answers == 3
    assert core.diagnostic_status()["level"] == "warn"
    core.set_estop(False)
    assert log.lines[-1] == ("info", "estop released: control resumes")
    _setpoint(core, 3)
    _state(core, 3)
    core.serve()
    assert np.any(out.answers[-1][1]) and core.estop_answers == 3


def test_measured_pressures_feed_the_update_unless_nonfinite(params):
    core, _, _ = _core(params, Sync.EXACT)
    core.take_measured(np.array([1.0, np.inf, 0.0]))
    assert core.measured is None
    core.take_measured(np.array([1e3, 2e3, 3e3]))
    assert core.measured is not None and core.measured.tolist() == [1e3, 2e3, 3e3]


def test_diagnostics_every_tenth_of_a_second_and_the_status_file(params, tmp_path):
    core, out, log = _core(params, Sync.EXACT)
    for k in range(250):
        _setpoint(core, k)
        _state(core, k)
        core.serve()
    assert [ns for ns, _ in out.diagnostics] == [99 * MS, 199 * MS]
    status = out.diagnostics[0][1]
    assert status["name"] == "softarm/controller" and status["values"]["answered"] == 100
    assert status["values"]["loop_over"] == "newest 1000 periods"
    path = tmp_path / "controller.json"
    core.close(str(path))
    written = json.loads(path.read_text())
    assert written["node"] == "controller" and written["answered"] == 250 and written["persistent_error"] is False
    assert set(written) == {
        "node",
        "level",
        "message",
        "answered",
        "skipped_states",
        "clamped_setpoints",
        "rejected_inputs",
        "rejected",
        "loop",
        "loop_problems",
        "persistent_error",
    }
    assert any(m.startswith("answered 250 states") for _, m in log.lines)


def test_retune_keeps_the_integral_and_takes_the_new_gains(params):
    core, _, _ = _core(params, Sync.EXACT)
    for k in range(3):
        _setpoint(core, k)
        _state(core, k)
        core.serve()
    integral = core.controller.integral
    core.retune({**params, "controller.k1": 20.0, "controller.k2": 20.0})
    assert core.controller.settings.k1 == 20.0
    assert core.controller.integral.tobytes() == integral.tobytes()
    assert core.loop.tolerated == core.tolerated > 0.0


# ---------------------------------------------------------------------- measured feedback (a pose stream)
REPO = Path(__file__).resolve().parent.parent
NS = 1_000_000_000


class MeasuredOut(Out):
    """The node's side on measured feedback: the estimates too."""

    def __init__(self) -> None:
        super().__init__()
        self.estimates: list[tuple[int, object]] = []

    def publish_estimate(self, ns, estimate):
        self.estimates.append((ns, estimate))


class Keep:
    """A sample sink that keeps what the one-process loop's measured update saw and did."""

    def __init__(self) -> None:
        self.samples: list = []

    def add(self, s) -> None:
        self.samples.append((s.t, s.mocap, s.setpoint, s.control, s.estimate, s.feedback))


def test_a_pose_stream_gives_the_one_process_loops_commands_bit_for_bit():
    """The same poses (stamped when true, delivered late, with a dropout long enough to degrade) and set-points
    handed to the core give the commands and estimates of ``Lockstep``'s measured update, update for update."""
    path = REPO / "config" / "scenarios" / "real_arm_setpoint.yaml"
    text = path.read_text(encoding="utf-8") + "\nsensor: {dropouts: [[0.55, 0.95]]}\n"
    scenario = with_duration(scenario_from_text(text, path), 1.3)
    keep = Keep()
    result = run_scenario(scenario, [keep], keep_rows=False)
    ref = [(t, c, est, fb) for t, _, _, c, est, fb in keep.samples if c.updated]
    assert result.extra["feedback"]["updates_degraded"] > 10 and result.extra["feedback"]["updates_tracking"] > 100
    out, log = MeasuredOut(), Log()
    core = ControllerCore.from_config(scenario.params, Sync.LATEST, scenario.dt, out, log)
    assert core.measured_tip is not None
    for t, mocap, sp, _, _, _ in keep.samples:
        for m in mocap:
            core.take_pose(M.seconds_to_ns(m.stamp), m.position, m.quaternion)
        core.take_setpoint(M.seconds_to_ns(t), sp.position, sp.velocity, sp.acceleration)
        core.tick(M.seconds_to_ns(t))
    assert len(out.answers) == len(ref) > 300
    for (t, p, _), (t_ref, c, _est, fb) in zip(out.answers, ref):
        assert t == t_ref and p.tobytes() == c.pressure.tobytes(), (t, p, c.pressure, fb)
    # the estimate published at each update is the one the loop fed (from the first pose on)
    fed = [(M.seconds_to_ns(t), est) for t, _, est, _ in ref if est is not None and est.t == t]
    assert len(out.estimates) == len(fed) > 300
    for (ns, est), (ns_ref, est_ref) in zip(out.estimates, fed):
        assert ns == ns_ref and est.position.tobytes() == est_ref.position.tobytes()
        assert est.velocity.tobytes() == est_ref.velocity.tobytes()
    assert core.feedback_summary()["updates_degraded"] == result.extra["feedback"]["updates_degraded"]
    assert any(level == "warning" and m.startswith("degraded") for level, m in log.lines)


def _measured_params() -> dict:
    return {
        **config.package_defaults(),
        "controller.feedback": "measured",
        "controller.force_source": "setpoint",
        "controller.rate": 250.0,
        "sensor.position_noise": 1e-4,
        "sensor.orientation_noise": 8.7e-4,
    }


def _pose_stream(core, t0: float, t1: float, t_end: float, period: float = 1 / 120, tick: float = 0.004):
    """Ticks every ``tick`` s up to t_end, with a pose every ``period`` s stamped in [t0, t1) (5 ms late)."""
    stamps = [t0 + i * period for i in range(int((t1 - t0) / period))]
    rng = np.random.default_rng(3)  # noisy poses: a repeated one is frozen (rejected)
    n = int(round(t_end / tick))
    published = []
    for k in range(n + 1):
        t = k * tick
        while stamps and stamps[0] + 0.005 <= t:
            s = stamps.pop(0)
            core.take_pose(int(round(s * NS)), [0.0, 0.0, 0.1725] + rng.normal(0.0, 1e-4, 3), [0.0, 0.0, 0.0, 1.0])
        published.append(core.tick(int(round(t * NS))))
    return published


def test_measured_feedback_degrades_after_max_horizon_then_vents_and_says_so():
    out, log = MeasuredOut(), Log()
    core = ControllerCore.from_config(_measured_params(), Sync.LATEST, DT, out, log)
    core.take_setpoint(0, R_DES.copy(), V0.copy(), V0.copy())
    s = core.measured_tip.settings
    published = _pose_stream(core, 0.0, 0.5, 0.5 + s.max_horizon + s.vent_after + 0.5)
    tick = 0.004
    last_pose = int((0.5 - 1e-9) * 120) / 120
    degraded_at = last_pose + s.max_horizon
    vent_at = degraded_at + s.vent_after
    # commands on every tick until the vent, none after it
    times = [k * tick for k in range(len(published))]
    assert all(p for t, p in zip(times, published) if t < vent_at - tick)
    assert not any(p for t, p in zip(times, published) if t > vent_at + tick)
    assert core.measured_tip.state.value == "vent"
    errors = [m for level, m in log.lines if level == "error"]
    assert len(errors) == 1 and errors[0].startswith("vent:") and "watchdog" in errors[0]
    assert any(level == "warning" and m.startswith("degraded") for level, m in log.lines)
    # diagnostics: OK while tracking, WARN degraded, ERROR venting; the counts ride along
    by_t = [(ns / NS, st) for ns, st in out.diagnostics]
    assert all(st["level"] == "ok" for t, st in by_t if 0.05 < t < degraded_at - 0.01)
    assert any(st["level"] == "warn" and st["values"]["feedback"] == "degraded" for t, st in by_t)
    final = by_t[-1][1]
    assert final["level"] == "error" and final["values"]["feedback"] == "vent"
    assert final["values"]["fused"] > 50 and final["values"]["updates_vent"] > 0
    # degraded: the law was fed the set-point: zero error, the integral held
    deg = [st for t, st in by_t if degraded_at + 0.01 < t < vent_at - 0.01]
    assert deg and all(st["values"]["feedback"] == "degraded" for st in deg)
    status = core.final_status()
    assert status["level"] == "error" and status["feedback"]["updates_vent"] > 0


def test_a_malformed_pose_is_counted_and_dropped():
    out, log = MeasuredOut(), Log()
    core = ControllerCore.from_config(_measured_params(), Sync.LATEST, DT, out, log)
    core.take_setpoint(0, R_DES.copy(), V0.copy(), V0.copy())
    core.take_pose(0, [0.0, 0.0, 0.1725], [0.0, 0.0, 0.0, 1.0])
    core.take_pose(1 * MS, [float("nan"), 0.0, 0.17], [0.0, 0.0, 0.0, 1.0])
    core.take_pose(2 * MS, [0.0, 0.0, 0.17], [0.0, 0.0, 0.0, 0.0])  # not a rotation
    core.take_pose(3 * MS, [0.0, 0.0], [0.0, 0.0, 0.0, 1.0])  # too short
    core.reject_pose("not a PoseStamped")  # what the node counts when a message does not decode
    assert core.tick(4 * MS)
    summary = core.feedback_summary()
    assert summary["bad_poses"] == 4 and summary["fused"] == 1 and summary["state"] == "tracking"
    ((_, status),) = out.diagnostics  # the tick's: WARN, the malformed poses seen since the previous status
    assert status["level"] == "warn" and status["values"]["bad_poses"] == 4, status
    assert core.diagnostic_status()["level"] == "ok"  # none since
    assert "4 malformed poses dropped" in core.diagnostic_status(final=True)["message"]
    assert sum(level == "warning" and "malformed" in m for level, m in log.lines) >= 1


def test_measured_feedback_ignores_tip_states_and_waits_for_poses_ahead_of_its_clock():
    out, log = MeasuredOut(), Log()
    core = ControllerCore.from_config(_measured_params(), Sync.LATEST, DT, out, log)
    assert not _state(core, 0)  # no tip state is ever awaited or answered
    core.take_setpoint(0, R_DES.copy(), V0.copy(), V0.copy())
    core.take_pose(10 * MS, [0.0, 0.0, 0.1725], [0.0, 0.0, 0.0, 1.0])  # stamped 10 ms ahead
    assert core.tick(4 * MS) and core.feedback_summary()["fused"] == 0
    assert core.feedback_summary()["poses_waiting"] == 1
    assert core.tick(12 * MS) and core.feedback_summary()["fused"] == 1
    assert core.measured_tip.state.value == "tracking"
    assert not core.tick(12 * MS)  # the same instant twice: one update


def test_measured_feedback_needs_a_wrench_source_and_a_noise():
    from softarm_ros.errors import ConfigError

    with pytest.raises(ConfigError, match="force_source"):
        ControllerCore.from_config(
            {**_measured_params(), "controller.force_source": "plant"}, Sync.LATEST, DT, MeasuredOut(), Log()
        )
    with pytest.raises(ConfigError, match="noise"):
        ControllerCore.from_config(
            {**_measured_params(), "sensor.position_noise": 0.0}, Sync.LATEST, DT, MeasuredOut(), Log()
        )


def test_state_feedback_with_measured_pressures_still_answers_its_states(params):
    """The measured chamber pressures and the measured-feedback estimator are two things: taking the first never
    turns the core away from the tip states."""
    core, out, _ = _core(params, Sync.EXACT)
    core.take_measured(np.array([1e3, 2e3, 3e3]))
    assert core.measured_tip is None
    for k in range(3):
        _setpoint(core, k)
        _state(core, k)
        core.serve()
    assert len(out.answers) == 3


def test_set_points_of_another_frame_or_outside_the_runs_time_are_rejected_and_counted(params):
    """Issue 27: a set-point in frame 'map', or stamped in 2038, is not the run's: rejected, counted (diagnostics,
    final status, WARN), and the newest-set-point slot stays the run's (a 2038 stamp would hold it for good)."""
    core, out, log = _core(params, Sync.LATEST)
    core.frame = "softarm_base"
    assert _state(core, 0)
    far = np.array([0.0, 0.0, 0.24])
    core.take_setpoint(0, far, V0.copy(), V0.copy(), "map")
    core.take_setpoint(2_145_916_800 * 10**9, far, V0.copy(), V0.copy(), "softarm_base")
    core.take_setpoint(-MS, far, V0.copy(), V0.copy(), "softarm_base")
    core.take_setpoint(0, R_DES.copy(), V0.copy(), V0.copy(), "softarm_base")
    core.serve()
    assert core.rejected == {"setpoint_wrong_frame": 1, "setpoint_stamp_outside_run": 2, "state_foreign": 0}
    assert out.answers and out.answers[-1][2] == pytest.approx(0.18)  # controlled to the run's own 0.18 m
    for k in range(1, 400):  # later set-points of the run are taken (the 2038 one holds nothing)
        _setpoint(core, k, [0.0, 0.0, 0.19])
        assert _state(core, k)
        core.serve()
    assert out.answers[-1][2] == pytest.approx(0.19)
    status = core.final_status()
    assert status["rejected_inputs"] == 3 and status["rejected"]["setpoint_stamp_outside_run"] == 2
    assert status["level"] == "warn" and "rejected inputs not of this run" in status["message"]
    values = core.diagnostic_status()["values"]
    assert values["rejected_setpoint_wrong_frame"] == 1 and values["rejected_inputs"] == 3
    assert sum("rejected a set-point" in m for _, m in log.lines) == 3


@settings_(max_examples=60, deadline=None)
@given(lead=st.floats(min_value=-5.0, max_value=5.0, allow_nan=False))
def test_a_set_point_is_taken_exactly_when_its_stamp_is_within_the_lead_of_the_run(lead):
    """Property: with the run at t = 1 s, a set-point stamped 1 s + lead is taken iff 0 <= stamp <= 1 s + 1 s."""
    core, _, _ = _core(config.package_defaults(), Sync.LATEST)
    core.frame = "softarm_base"
    assert _state(core, 1000)
    ns = int(round((1.0 + lead) * 1e9))
    core.take_setpoint(ns, R_DES.copy(), V0.copy(), V0.copy(), "softarm_base")
    taken = sum(core.rejected.values()) == 0
    assert taken == (0 <= ns <= 1000 * MS + int(SETPOINT_LEAD * 1e9))

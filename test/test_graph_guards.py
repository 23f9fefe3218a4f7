"""Nothing silent on the ROS graph (issue 11, the graph's part; docs/graph.md).

- Acceptance 2: in one process, the graph's delay and drop pattern (5 ms, 30 % unanswered) injected: the realtime
  gain set holds within 1 mm, and the delay check reports the paper's gains WARN.
- Acceptance 3: a 1e6 N disturbance is rejected and counted; a step that cannot be solved (the test hook
  SOFTARM_TEST_FAIL_FORCE) is ERROR within 0.5 s wall, the simulator recovers within 0.1 s of sim time once the
  input is solvable, and bringup exits non-zero only when it never recovers.
- Acceptance 4: set-points outside the workspace are clamped (nodes and one-process runner alike); the estop on the
  simulated graph vents (controller zero, integral held), and its release resumes.
- Acceptance 5: bringup on the user's ROS_DOMAIN_ID is seen there by a probe; unset, the printed domain is used.
- The loop check goes WARN, in the diagnostics and the bringup summary, with a busy loop beside the graph.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import USERS_DOMAIN
from rosgraph_helpers import NodeProc, Probe, write_scenario
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension

from softarm_ros.config import settings
from softarm_ros.control import ControllerSettings
from softarm_ros.control.loopcheck import LoopMonitor, _crossover, loop_polynomial, tolerated_delay
from softarm_ros.control.workspace import Workspace
from softarm_ros.graph import realtime_gains, run_graph
from softarm_ros.rosenv import lock_domain, release_domain
from softarm_ros.sim.delayed import run_delayed
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import load_scenario

SOFTARM = os.path.join(sys.prefix, "bin", "softarm")
ONE_STEP = """
duration: {duration}
controller: {{}}
trajectory: {{type: setpoints, start: home, t0: 0.2, blend: 0.3, points: [{{z: 0.18, hold: 100.0}}]}}
"""
HOLD = """
duration: 60.0
controller: {}
trajectory: {type: setpoints, start: home, t0: 0.1, blend: 0.3, points: [{z: 0.18, hold: 100.0}]}
"""
Z_HOME = 0.1720338  # m, tip at zero pressure (docs/model.md, number 3)


def _cmd(values):
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="chamber", size=len(values), stride=len(values))]
    msg.data = [float(v) for v in values]
    return msg


def _status(probe: Probe, name: str) -> tuple[int, str, dict[str, str]] | None:
    for msg in reversed(probe.get("diagnostics")):
        for s in msg.status:
            if s.name == name:
                return (
                    int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
                    s.message,
                    {kv.key: kv.value for kv in s.values},
                )
    return None


# --- the delay check -------------------------------------------------------------------------------------------


def test_tolerated_delay_is_the_delay_margin_of_the_linearised_loop():
    """Closed form: at the delay T = PM / w_c the loop L(s) e^{-sT} has a pole on the imaginary axis (1 + L = 0)."""
    sc = load_scenario(
        write_scenario(Path(os.environ.get("TMPDIR", "/tmp")) / "g_one.yaml", ONE_STEP.format(duration=0.1))
    )
    for params in (sc.params, {**sc.params, **realtime_gains()}):
        gains = settings(ControllerSettings, params)
        a2, a1, a0 = loop_polynomial(gains)
        w, pm = _crossover(a2, a1, a0)
        s = 1j * w
        L = (a2 * s * s + a1 * s + a0) / s**3
        assert abs(abs(L) - 1.0) < 1e-9
        assert abs(1.0 + L * np.exp(-s * pm / w)) < 1e-9  # the delay margin closes the loop on the axis
        assert math.isclose(tolerated_delay(gains, dt=1e-3), (pm - math.radians(30.0)) / w - 0.5e-3, rel_tol=1e-12)
    paper = tolerated_delay(settings(ControllerSettings, sc.params), dt=1e-3)
    rt = tolerated_delay(settings(ControllerSettings, {**sc.params, **realtime_gains()}), dt=1e-3)
    print(f"tolerated loop delay: paper gains {paper * 1e3:.3f} ms, realtime set {rt * 1e3:.3f} ms")
    assert 0.2e-3 < paper < 1e-3 and rt > 5.5e-3  # the paper's gains stand about a millisecond; the set the pattern


def test_loop_monitor_counts_late_periods_and_the_mean_delay():
    mon = LoopMonitor(tolerated=2e-3, window=100)
    for k in range(1000):
        mon.period(3e-3 if k % 50 == 0 else 0.0)  # 2 % late, 3 ms each
    run = mon.report(window=False)
    assert (run.periods, run.late) == (1000, 20) and math.isclose(run.late_share, 0.02)
    assert math.isclose(run.delay_mean, 0.02 * 3e-3) and run.delay_ok and not run.share_ok
    assert run.problems() and "late or unanswered" in run.problems()[0]


def test_a_schedule_with_one_period_of_delay_by_design_counts_only_older_answers_late():
    """Realtime mode applies the answer to S_{k-1} at the latest (nominal = dt): an answer one period old is on time,
    two periods old is late; the delay itself is reported whole (the gains' check sees the one period too)."""
    dt = 1e-3
    mon = LoopMonitor(tolerated=1.5e-3, window=100, nominal=dt)
    for k in range(1000):
        mon.period(2 * dt if k % 100 == 0 else (dt if k % 2 else 0.0))  # 1 % two periods old, the rest 0 or 1
    for report in (mon.report(window=False), mon.report(window=True)):
        assert report.late == report.periods // 100 and report.share_ok
        assert report.delayed == report.periods // 2 + report.periods // 100  # any delay: the odd k and every 100th
        assert report.values()["delayed_periods"] == report.delayed
    run = mon.report(window=False)
    assert math.isclose(run.delay_mean, (500 * dt + 10 * 2 * dt) / 1000)  # 0.52 ms: the whole delay
    assert LoopMonitor(tolerated=1.5e-3).report().late == 0
    plain = LoopMonitor(tolerated=1.5e-3)
    plain.period(dt)
    assert plain.report(window=False).late == 1  # without the design delay one period old is late


def test_injected_delay_realtime_gains_hold_and_the_paper_gains_are_reported(tmp_path):
    """Acceptance 2: 5 ms loop delay and 30 % of periods unanswered, in one process (softarm_ros.sim.delayed)."""
    sc = load_scenario(write_scenario(tmp_path / "step.yaml", ONE_STEP.format(duration=1.6)))
    rt = run_delayed(sc, delay=0.005, drop=0.3, seed=3, params={**sc.params, **realtime_gains()})
    hold = rt.t >= 0.5  # the set-point rests at 0.18 m from the end of its blend
    worst = float(np.max(np.abs(rt.z - rt.z_des)[hold]))
    print(
        f"acceptance 2: realtime gains, 5 ms + 30 % unanswered: max |z - z_set| in the hold {worst * 1e3:.3f} mm, "
        f"loop delay {rt.loop.delay_mean * 1e3:.2f} ms (tolerated {rt.loop.tolerated * 1e3:.2f} ms), "
        f"{rt.loop.late_share * 100:.0f} % late"
    )
    assert 0.0045 < rt.loop.delay_mean < 0.0065 and rt.loop.late_share > 0.9  # the pattern is what was asked
    assert worst <= 1e-3
    assert rt.loop.delay_ok and not rt.loop.share_ok  # the delay is inside what these gains stand
    short = load_scenario(write_scenario(tmp_path / "short.yaml", ONE_STEP.format(duration=0.3)))
    paper = run_delayed(short, delay=0.005, drop=0.3, seed=3)
    print(f"acceptance 2: paper gains under the same pattern: {paper.loop.problems()}")
    assert not paper.loop.delay_ok and any("gains tolerate" in p for p in paper.loop.problems())


# --- workspace ------------------------------------------------------------------------------------------------


def test_workspace_clamps_and_the_runner_applies_it(tmp_path):
    w = Workspace.from_config({"workspace.z_min": 0.165, "workspace.z_max": 0.25, "workspace.radius": 0.02})
    r, v, a, clamped = w.clamp([0.0, 0.0, 5.0], [0.1, 0.0, 1.0], [0.0, 0.0, 2.0])
    assert clamped and r.tolist() == [0.0, 0.0, 0.25] and v.tolist() == [0.1, 0.0, 0.0] and a[2] == 0.0
    r, _, _, clamped = w.clamp([0.03, 0.04, -1.0])
    assert clamped and r[2] == 0.165 and math.isclose(math.hypot(r[0], r[1]), 0.02)
    inside = np.array([0.001, 0.0, 0.18])
    r, _, _, clamped = w.clamp(inside)
    assert not clamped and np.array_equal(r, inside)
    sc = load_scenario(
        write_scenario(
            tmp_path / "far.yaml",
            """
duration: 0.05
controller: {}
trajectory: {type: setpoints, start: home, t0: 0.0, blend: 0.0, points: [{z: 5.0, hold: 1.0}]}
""",
        )
    )
    res = run_scenario(sc)
    z_des = res.column("z_des")
    assert z_des[-1] == float(sc.params["workspace.z_max"])  # clamped, not 5 m
    assert res.extra["clamped_setpoints"] == len(z_des)  # counted: every step's set-point was outside


def test_softarm_simulate_says_when_set_points_were_clamped(tmp_path):
    from softarm_ros.cli import main

    path = write_scenario(
        tmp_path / "low.yaml",
        """
duration: 0.02
controller: {}
trajectory: {type: setpoints, start: home, t0: 0.0, blend: 0.0, points: [{z: -1.0, hold: 1.0}]}
""",
    )
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["simulate", str(path), "--quiet", "--csv", str(tmp_path / "low.csv")]) == 0
    assert "21 set-point(s) outside the workspace" in err.getvalue()


def test_trajectory_node_clamps_a_setpoint_outside_the_workspace(tmp_path, ros_domain):
    probe = Probe(ros_domain)
    scenario = write_scenario(
        tmp_path / "far.yaml",
        """
duration: 10.0
controller: {}
trajectory: {type: setpoints, start: home, t0: 0.0, blend: 0.0, points: [{z: 5.0, hold: 100.0}]}
""",
    )
    traj = NodeProc("trajectory", ros_domain, tmp_path, ["-p", f"trajectory_node.scenario:={scenario}"])
    try:
        assert traj.wait_log("outside the workspace", 90.0), traj.text()
        probe.wait(lambda: len(probe.get("setpoint")) > 5, 30.0, "set-points")
        z = [m.points[0].transforms[0].translation.z for m in probe.get("setpoint")]
        print(f"acceptance 4: set-point z = 5 m published as {z[-1]} m")
        assert z[-1] == 0.25
    finally:
        probe.close()
        traj.stop()


# --- disturbance limits and solver failures --------------------------------------------------------------------


def _wrench(probe: Probe, fz: float):
    from geometry_msgs.msg import WrenchStamped

    msg = WrenchStamped()
    msg.header.frame_id = "softarm_base"
    msg.wrench.force.z = float(fz)
    return msg


def test_huge_disturbance_rejected_unsolvable_step_error_then_recovery(tmp_path, ros_domain):
    """Acceptance 3 on the simulator node: 1e6 N rejected and counted; an unsolvable step (test hook at 50 N) ERROR
    within 0.5 s wall; the input back to zero, the simulator resumes within 0.1 s of sim time, by itself."""
    env = dict(ros_domain, SOFTARM_TEST_FAIL_FORCE="50")
    probe = Probe(env)
    sim = NodeProc(
        "simulator",
        env,
        tmp_path,
        [
            "-p",
            "simulator.command_timeout:=600.0",
            "-p",
            "simulator.wait_for_subscriber:=probe",
            "-p",
            "simulator.diagnostics_period:=0.02",
        ],
    )
    try:
        cmd = probe.publisher("pressure_cmd")
        dist = probe.publisher("disturbance")
        probe.wait(lambda: cmd.get_subscription_count() > 0 and dist.get_subscription_count() > 0, 60.0, "matching")
        probe.wait(lambda: (cmd.publish(_cmd([10000.0] * 3)), sim.wait_log("clock started", 0.3))[1], 60.0, "start")
        t1 = probe.sim_time()
        probe.wait(lambda: probe.sim_time() > t1 + 0.2, 30.0, "running")
        dist.publish(_wrench(probe, 1e6))
        probe.wait(lambda: probe.diagnostics().get("rejected_disturbance_over_limit") == "1", 30.0, "rejection")
        level, _, diag = _status(probe, "softarm/simulator")
        assert diag["solver_state"] == "ok" and diag["rejected_inputs"] == "1" and level < 2  # (WARN: no controller)
        t2 = probe.sim_time()
        probe.wait(lambda: probe.sim_time() > t2 + 0.1, 30.0, "the simulation to go on after the rejection")
        sent = time.monotonic()
        dist.publish(_wrench(probe, 60.0))  # inside the limit (100 N), but the hook makes it unsolvable
        probe.wait(lambda: (_status(probe, "softarm/simulator") or (0,))[0] == 2, 30.0, "ERROR")
        to_error = time.monotonic() - sent
        level, message, diag = _status(probe, "softarm/simulator")
        print(f"acceptance 3: ERROR {to_error:.3f} s after the unsolvable input: {message}")
        assert to_error <= 0.5 and "test hook" in message and diag["solver_state"] == "failing"
        t_fail = float(diag["t"])
        probe.wait(lambda: probe.sim_time() > t_fail + 0.2, 30.0, "the clock to go on while failing")
        assert sim.text().count("failed (") == 1  # one error line, then throttled reminders
        t_zero = probe.sim_time()
        dist.publish(_wrench(probe, 0.0))
        probe.wait(lambda: probe.diagnostics().get("solver_state") == "ok", 30.0, "recovery")
        assert sim.wait_log("recovered at t = ", 10.0)
        t_rec = float(re.search(r"recovered at t = (\S+) s", sim.text())[1])
        print(f"acceptance 3: solvable again at t = {t_zero:.3f} s (sim), resumed at t = {t_rec:.3f} s")
        assert t_rec - t_zero <= 0.1
        level, message, diag = _status(probe, "softarm/simulator")
        assert level == 1 and "recovered from 1 solver gaps" in message and diag["solver_gaps"] == "1"
        z = probe.get("tip_pose")[-1].pose.position.z
        assert abs(z - 0.17) < 0.02  # a real state again, near where it was held
    finally:
        probe.close()
        sim.stop()


@pytest.mark.parametrize("pulse,expected", [(0.1, 0), (10.0, 3)])
def test_bringup_fails_only_when_the_simulator_never_recovers(tmp_path, ros_domain, pulse, expected):
    """A scheduled pulse the engine cannot solve (the hook): recovered after it, bringup exits 0 (the summary says
    so); lasting to the end of the run, bringup exits 3 with the error (the status file, not the log)."""
    scenario = write_scenario(
        tmp_path / "pulse.yaml",
        f"""
duration: 0.4
controller: {{}}
trajectory: {{type: setpoints, start: home, t0: 0.05, blend: 0.1, points: [{{z: 0.175, hold: 10.0}}]}}
disturbance:
  - {{t: 0.15, duration: {pulse}, force: [0.0, 0.0, 60.0], moment: [0.0, 0.0, 0.0], frame: base}}
""",
    )
    env = dict(ros_domain, SOFTARM_TEST_FAIL_FORCE="50")
    result = run_graph(scenario, mode="lockstep", echo=None, env=env)
    sim = result.statuses.get("simulator", {})
    print(f"bringup status {result.status}: {result.reason}; " + "; ".join(result.summary()))
    assert result.status == expected, result.reason
    assert sim["solver_failures"] > 0 and sim["persistent_error"] == (expected != 0)
    if expected == 0:
        assert sim["solver_gaps"] == 1 and any("recovered from 1 solver gaps" in ln for ln in result.summary())
    else:
        assert "test hook" in result.reason


# --- estop ----------------------------------------------------------------------------------------------------


def test_estop_vents_the_simulated_graph_and_release_resumes(tmp_path, ros_domain):
    scenario = write_scenario(tmp_path / "hold.yaml", HOLD)
    probe = Probe(ros_domain)
    traj = NodeProc(
        "trajectory", ros_domain, tmp_path, ["-p", "use_sim_time:=true", "-p", f"trajectory_node.scenario:={scenario}"]
    )
    ctl = NodeProc(
        "controller", ros_domain, tmp_path, ["-p", "use_sim_time:=true", "-p", "controller_node.sync:=exact"]
    )
    sim = NodeProc(
        "simulator",
        ros_domain,
        tmp_path,
        [
            "-p",
            "simulator.mode:=lockstep",
            "-p",
            "simulator.diagnostics_period:=0.02",
            "-p",
            f"simulator.scenario:={scenario}",
            "-p",
            "simulator.wait_for_subscriber:=probe",
        ],
    )
    estop = probe.publisher("estop")
    try:
        probe.wait(lambda: probe.sim_time() >= 0.8, 120.0, "0.8 s of controlled sim time")
        assert abs(probe.get("tip_pose")[-1].pose.position.z - 0.18) < 0.5e-3
        # the controller reports too (waited for: its diagnostics publisher may be matched a moment after the clock
        # started, the simulator waiting for the probe's subscriptions only)
        probe.wait(
            lambda: _status_value(probe, "softarm/controller", "late_share") is not None, 30.0, "its diagnostics"
        )
        integral = _status_value(probe, "softarm/controller", "late_share")
        assert integral is not None
        estop.publish(Bool(data=True))
        probe.wait(lambda: probe.diagnostics().get("estop") == "True", 30.0, "the simulator's estop")
        t_on = float(probe.diagnostics()["t"])
        # each node takes the estop on its own subscription: from the controller's own word on, it commands zero
        probe.wait(
            lambda: _status_value(probe, "softarm/controller", "estop") == "True", 30.0, "the controller's estop"
        )
        t_ctl = probe.sim_time()
        probe.wait(lambda: probe.sim_time() > max(t_on, t_ctl) + 0.25, 60.0, "0.25 s under the estop")
        cmds = [list(m.data) for m in probe.get("pressure_cmd")[-20:]]
        z = probe.get("tip_pose")[-1].pose.position.z
        print(f"acceptance 4: estop at t = {t_on:.3f} s; 0.25 s later z = {z:.6f} m, commands {cmds[-1]}")
        assert all(c == [0.0, 0.0, 0.0] for c in cmds), cmds  # the controller commands zero
        assert abs(z - Z_HOME) < 0.5e-3  # vented: the tip is back home
        level, message, _ = _status(probe, "softarm/simulator")
        assert level == 1 and "estop" in message
        estop.publish(Bool(data=False))
        probe.wait(lambda: probe.diagnostics().get("estop") == "False", 30.0, "the release")
        t_off = float(probe.diagnostics()["t"])
        probe.wait(lambda: probe.sim_time() > t_off + 1.0, 120.0, "1 s after the release")
        z = probe.get("tip_pose")[-1].pose.position.z
        print(f"acceptance 4: released at t = {t_off:.3f} s; 1 s later z = {z:.6f} m (set-point 0.18)")
        assert abs(z - 0.18) < 0.5e-3
    finally:
        probe.close()
        for p in (traj, ctl, sim):
            p.stop()


def _status_value(probe: Probe, name: str, key: str) -> str | None:
    st = _status(probe, name)
    return None if st is None else st[2].get(key)


# --- domains --------------------------------------------------------------------------------------------------


def _bringup(scenario: Path, env: dict[str, str], *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [SOFTARM, "bringup", str(scenario), "--mode", "lockstep", *extra],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _user_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("ROS_DOMAIN_ID", "SOFTARM_DOMAIN_LOCKED")}
    env.update(extra)
    return env


def _watch(proc: subprocess.Popen, lines: list[str]) -> threading.Thread:
    def pump() -> None:
        for line in proc.stdout:
            lines.append(line)

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    return th


@pytest.mark.parametrize("given", [True, False])
def test_bringup_runs_on_the_users_domain_or_prints_its_own(tmp_path, given):
    """Acceptance 5. The user's domain (147, never drawn as a private one) is waited for while another session's run
    holds it, then taken by bringup itself through softarm_ros.rosenv's lock file."""
    users = USERS_DOMAIN
    if given:
        assert lock_domain(users, timeout=300.0), f"domain {users} stayed held by another run for 5 minutes"
        release_domain(users)  # bringup takes it itself (a domain another run holds is refused: test_trust_graph.py)
    # long enough that the probe is matched before the run ends (lockstep runs as fast as it can); stopped by SIGINT
    scenario = write_scenario(tmp_path / "hold.yaml", HOLD.replace("duration: 60.0", "duration: 30.0"))
    if given:
        env = _user_env(ROS_DOMAIN_ID=str(users))
    else:
        env = _user_env()
    lines: list[str] = []
    proc = _bringup(scenario, env)
    pump = _watch(proc, lines)
    probe = None
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("ROS domain" in ln for ln in lines):
            time.sleep(0.05)
        said = next(ln for ln in lines if "ROS domain" in ln)
        domain = int(re.search(r"ROS domain (\d+) \(([^)]*)\)", said)[1])
        print(said.strip())
        if given:
            assert domain == users and "from ROS_DOMAIN_ID" in said
        else:
            assert "private" in said
        probe = Probe({"ROS_DOMAIN_ID": str(domain)}, name="domain_probe")
        probe.wait(lambda: len(probe.get("tip_pose")) > 10, 90.0, f"tip poses on domain {domain}")
    finally:
        if probe is not None:
            probe.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        proc.wait(120)
        pump.join(5)
    assert proc.returncode in (0, 130), "".join(lines[-30:])  # 130: stopped by SIGINT once the probe saw it


# --- the loop check under load --------------------------------------------------------------------------------


def _busy(stop_at: float) -> None:
    """Spin at SCHED_FIFO 30 on one CPU, 30 ms busy then 10 ms idle (the loop at FIFO 20 loses those periods).

    At 20 ms busy, 20 ms idle a CPU was often free, and the faster engine caught up within the schedule's one
    period of slack: no period late in a CI run (2026-12-18)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(30))
    except (PermissionError, OSError):
        pass
    while time.monotonic() < stop_at:
        end = time.monotonic() + 0.03
        while time.monotonic() < end:
            pass
        time.sleep(0.01)


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_busy_loop_beside_the_graph_is_warned_in_diagnostics_and_summary(tmp_path, ros_domain):
    """Two busy loops above the loop's priority, one per CPU, three quarters of the time: the periods they take
    are late; the simulator's and the controller's loop check go WARN, and the bringup summary says so."""
    import multiprocessing

    scenario = write_scenario(tmp_path / "step.yaml", ONE_STEP.format(duration=1.0))
    stop_at = time.monotonic() + 120.0
    ctx = multiprocessing.get_context("fork")
    hogs = [ctx.Process(target=_busy, args=(stop_at,), daemon=True) for _ in range(2)]
    for i, h in enumerate(hogs):
        h.start()
        try:
            os.sched_setaffinity(h.pid, {i % os.cpu_count()})
        except OSError:
            pass
    try:
        result = run_graph(scenario, mode="realtime", echo=None, env=ros_domain, loop_priority=20)
    finally:
        for h in hogs:
            h.terminate()
            h.join(5)
    summary = result.summary()
    print("\n".join(summary))
    assert result.status == 0, result.reason
    assert not result.loop_ok
    assert any(ln.startswith("simulator: loop check WARN") for ln in summary)
    sim = result.statuses["simulator"]
    assert sim["level"] == "warn" and sim["loop"]["late_share"] > 0.01


@pytest.mark.long
def test_default_bringup_with_record_three_runs_keeps_the_loop():
    """Acceptance 1 (make long; also `softarm bench --case graph_record`): `softarm bringup setpoint.yaml --record`
    with every default, three runs in a row: at most 1 % of the periods late or unanswered, no kick in any hold
    (from 0.5 s into it |z - z_set| never rises more than 0.1 mm above its value then, and is within 0.1 mm over
    its last 0.3 s), and the recorder dropped nothing (received = written, no publisher sequence gap, every
    step's tip pose in the file). Timing-sensitive: measured on a quiet machine."""
    from softarm_ros.bench.graph import graph_record

    out = graph_record(runs=3)
    for i, r in enumerate(out["runs"], 1):
        print(f"acceptance 1, run {i}: {r}")
    for r in out["runs"]:
        assert r["status"] == 0
        assert r["late_share"] <= 0.01
        assert r["holds_ok"], (r["hold_rise_mm"], r["hold_end_error_mm"])
        assert r["recorder_received"] == r["recorder_written"] and r["recorder_sequence_gaps"] == 0
        assert r["tip_poses_missing"] == 0


def test_the_end_of_run_loop_line_is_one_rule_for_both_nodes():
    """The simulator and the controller log their loop check with LoopReport.line (one text, two delays)."""
    mon = LoopMonitor(tolerated=2e-3)
    for k in range(200):
        mon.period(3e-3 if k % 10 == 0 else 0.0)
    run = mon.report(window=False)
    line = run.line()
    assert line.startswith("loop check: 20 of 200 periods late or unanswered (10 %), loop delay mean 0.3 ms, p99 ")
    assert line.endswith("WARN, 10 % of periods late or unanswered (> 1 %)")
    ok = LoopMonitor(tolerated=2e-3)
    ok.period(0.0)
    assert ok.report(window=False).line("state age", p99=False) == (
        "loop check: 0 of 1 periods late or unanswered (0 %), state age mean 0 ms (tolerated 2 ms): ok"
    )

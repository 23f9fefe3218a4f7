"""Single nodes and faults over real DDS (issue 4, acceptance 4 and 5).

- Bad pressure commands over the wire (NaN, inf, wrong length, negative, over-limit) are rejected and
  counted in /diagnostics; the last good command stays; nothing non-finite is published.
- Killing the controller mid-run: the simulator holds the last command, vents after the timeout;
  a restarted controller resumes control. Killing the simulator makes bringup stop the rest and report.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosgraph_helpers import NodeProc, Probe, all_finite, children_of, cmdline, pressure_command, write_scenario

HOLD = """
duration: 60.0
controller: {}
trajectory: {type: setpoints, start: home, t0: 0.1, blend: 0.3, points: [{z: 0.18, hold: 100.0}]}
"""


Z_HOME = 0.1720338  # m, tip at zero pressure with gravity and the tip mass (docs/model.md, number 3)


def stamp_to_s(stamp) -> float:
    """Return a header stamp in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def test_bad_commands_are_rejected_counted_and_the_last_good_one_stays(tmp_path, ros_domain):
    probe = Probe(ros_domain)
    sim = NodeProc(
        "simulator",
        ros_domain,
        tmp_path,
        [
            "-p",
            "simulator.command_timeout:=600.0",
            "-p",
            "simulator.wait_for_subscriber:=probe",
            "-p",
            "simulator.diagnostics_period:=0.05",
        ],
    )
    try:
        pub = probe.publisher("pressure_cmd")
        good = [20000.0, 21000.0, 22000.0]
        probe.wait(lambda: pub.get_subscription_count() > 0, 60.0, "the simulator's subscription")
        probe.wait(lambda: (pub.publish(pressure_command(good)), sim.wait_log("clock started", 0.3))[1], 60.0, "start")
        bad = {
            "non_finite": [[math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, -math.inf]],
            "wrong_length": [[1.0, 2.0], [1.0, 2.0, 3.0, 4.0], []],
            "negative": [[-1.0, 10.0, 10.0]],
            "over_limit": [[100000.5, 0.0, 0.0], [5e6, 5e6, 5e6]],
        }
        for values in (v for vs in bad.values() for v in vs):
            pub.publish(pressure_command(values))
            time.sleep(0.02)
        total = sum(len(v) for v in bad.values())
        probe.wait(lambda: probe.diagnostics().get("rejected_inputs") == str(total), 30.0, f"{total} rejections")
        t_after = probe.sim_time()
        probe.wait(lambda: probe.sim_time() > t_after + 0.3, 30.0, "the simulation to go on")
        diag = probe.diagnostics()
        for reason, items in bad.items():
            assert diag[f"rejected_{reason}"] == str(len(items)), (reason, diag)
        assert [float(x) for x in diag["command"].split()] == good
        assert diag["command_state"] in ("ok", "holding")
        for key in ("tip_pose", "tip_twist", "tip_wrench", "backbone", "disturbance", "clock"):
            assert probe.get(key), key
            assert all(all_finite(m) for m in probe.get(key)), key
        print(
            f"acceptance 4: {total} bad commands sent, diagnostics count {diag['rejected_inputs']}; "
            f"command held at {diag['command']}"
        )
    finally:
        probe.close()
        assert sim.stop() == 0, sim.text()


def test_controller_killed_then_hold_vent_and_a_restart_resumes(tmp_path, ros_domain):
    scenario = write_scenario(tmp_path / "hold.yaml", HOLD)
    probe = Probe(ros_domain)
    ctl_args = ["-p", "use_sim_time:=true", "-p", "controller_node.sync:=exact"]
    traj = NodeProc(
        "trajectory", ros_domain, tmp_path, ["-p", "use_sim_time:=true", "-p", f"trajectory_node.scenario:={scenario}"]
    )
    ctl = NodeProc("controller", ros_domain, tmp_path, ctl_args)
    sim = NodeProc(
        "simulator",
        ros_domain,
        tmp_path,
        [
            "-p",
            "simulator.mode:=lockstep",
            "-p",
            "simulator.lockstep_timeout:=0.02",
            "-p",
            "simulator.command_timeout:=0.3",
            "-p",
            "simulator.diagnostics_period:=0.02",
            "-p",
            f"simulator.scenario:={scenario}",
            "-p",
            "simulator.wait_for_subscriber:=probe",
        ],
    )
    ctl2 = None
    try:
        probe.wait(lambda: probe.sim_time() >= 1.0, 90.0, "1 s of controlled sim time")
        assert probe.diagnostics()["command_state"] == "ok"
        ctl.kill(signal.SIGKILL)
        t_kill = probe.sim_time()
        probe.wait(lambda: probe.diagnostics().get("command_state") == "holding", 30.0, "holding")
        held = probe.diagnostics()["command"]
        assert all(float(x) > 0 for x in held.split()), held
        probe.wait(lambda: probe.diagnostics().get("command_state") == "vented", 60.0, "venting")
        t_vent = float(probe.diagnostics()["t"])
        assert 0.3 <= t_vent - t_kill <= 0.3 + 0.2, (t_kill, t_vent)
        assert probe.diagnostics()["command"] == held  # the last good command is kept, zero is applied
        # The physics of the vent, not only its label: with zero pressure the tip falls back to home, z_L =
        # 0.1720338 m (docs/model.md, number 3), 8 mm below the set-point (the held command kept it there).
        # The axial oscillation is damped out within ~0.1 s (Kelvin-Voigt, arm.viscosity); t_vent (from the
        # diagnostics, every 0.02 s) is at or after the vent. About 20 steps per wall second without a controller.
        probe.wait(lambda: probe.sim_time() > t_vent + 0.15, 60.0, "0.15 s of sim time after the vent")
        poses = [(stamp_to_s(m.header.stamp), m.pose.position) for m in probe.get("tip_pose")]
        hold_z = [p.z for t, p in poses if t_kill <= t <= t_vent - 0.02]
        late = [p for t, p in poses if t_vent + 0.1 <= t <= t_vent + 0.15]
        assert hold_z and len(late) > 20, (len(hold_z), len(late))
        hold_err = max(abs(z - 0.18) for z in hold_z)
        home_err = max(abs(p.z - Z_HOME) for p in late)
        radial = max(math.hypot(p.x, p.y) for p in late)
        print(
            f"vent physics: held |z - 0.18| <= {hold_err * 1e3:.3f} mm; 0.1-0.15 s after the vent |z - z_home| <= "
            f"{home_err * 1e3:.3f} mm, off-axis <= {radial * 1e3:.3f} mm"
        )
        assert hold_err < 1e-3  # holding: the tip stays at the set-point
        assert home_err < 0.5e-3 and radial < 0.5e-3  # vented: back home, on the axis
        ctl2 = NodeProc("controller", ros_domain, tmp_path, ctl_args)
        probe.wait(lambda: probe.diagnostics().get("command_state") == "ok", 60.0, "control resumed")
        t_resume = probe.sim_time()
        probe.wait(lambda: probe.sim_time() > t_resume + 1.5, 90.0, "1.5 s of sim time after the restart")
        z = probe.get("tip_pose")[-1].pose.position.z
        print(
            f"acceptance 5: killed at t={t_kill:.3f} s, vented at t={t_vent:.3f} s, resumed at t={t_resume:.3f} s; "
            f"z 1.5 s later = {z:.6f} m (set-point 0.18)"
        )
        assert abs(z - 0.18) < 0.5e-3
    finally:
        probe.close()
        for p in (traj, ctl, ctl2, sim):
            if p is not None:
                p.stop()


def test_killing_the_simulator_stops_bringup_and_reports(tmp_path, ros_domain):
    scenario = write_scenario(tmp_path / "hold.yaml", HOLD)
    bringup = subprocess.Popen(
        [os.path.join(sys.prefix, "bin", "softarm"), "bringup", str(scenario)],
        env=ros_domain,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 90
        sim_pid = None
        while time.monotonic() < deadline and sim_pid is None:
            for pid in children_of(bringup.pid):
                if "softarm_ros.nodes.simulator" in cmdline(pid):
                    sim_pid = pid
            time.sleep(0.2)
        assert sim_pid is not None, "bringup did not start a simulator"
        others = [p for p in children_of(bringup.pid) if p != sim_pid]
        time.sleep(4.0)  # let it run
        os.kill(sim_pid, signal.SIGKILL)
        out, _ = bringup.communicate(timeout=60)
    finally:
        if bringup.poll() is None:
            bringup.kill()
    print(out[-1500:])
    assert bringup.returncode == 1
    assert "node 'simulator' exited with status -9" in out
    assert "Last log lines of simulator" in out
    assert "[controller]" in out and "[trajectory]" in out  # logs forwarded with node names
    assert not [p for p in others if p in children_of(bringup.pid)]
    for pid in others:
        assert not cmdline(pid), f"process {pid} still running"


def _policies(pid: int) -> set[tuple[int, int]]:
    """(policy, priority) of every thread of ``pid`` and of its children (the launcher may exec or fork)."""
    out = set()
    for p in [pid, *children_of(pid)]:
        try:
            tids = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                out.add((os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority))
            except OSError:
                continue
    return out


def test_priority_puts_every_thread_of_the_loop_nodes_at_sched_fifo(tmp_path, ros_domain):
    if os.geteuid() != 0:
        pytest.skip("SCHED_FIFO needs root (CAP_SYS_NICE) here")
    sim = NodeProc("simulator", ros_domain, tmp_path, ["-p", "simulator.priority:=7"])
    ctrl = NodeProc("controller", ros_domain, tmp_path, ["-p", "controller_node.priority:=7"])
    plain = NodeProc("controller", ros_domain, tmp_path, ["-r", "__node:=controller_plain"])
    try:
        for node in (sim, ctrl):
            assert node.wait_log("SCHED_FIFO priority 7", 60.0), node.text()
        assert plain.wait_log("gains", 60.0), plain.text()
        # the kernel's view (sched_getscheduler), not the node's log: every thread, the DDS ones too
        assert _policies(sim.proc.pid) == {(os.SCHED_FIFO, 7)}
        assert _policies(ctrl.proc.pid) == {(os.SCHED_FIFO, 7)}
        assert _policies(plain.proc.pid) == {(os.SCHED_OTHER, 0)}  # the default (0) changes nothing
    finally:
        for node in (sim, ctrl, plain):
            node.stop()


def test_bringup_runs_the_realtime_loop_at_fifo_unless_told_otherwise(repo):
    from softarm_ros.graph import node_parameters, with_loop_priority

    scenario = repo / "config" / "scenarios" / "setpoint.yaml"
    rt = with_loop_priority(node_parameters(scenario, mode="realtime"), "realtime", 20)
    assert rt["simulator"]["simulator.priority"] == 20 and rt["controller"]["controller_node.priority"] == 20
    assert "trajectory_node.priority" not in rt["trajectory"]  # at FIFO it made the loop worse (README)
    lock = with_loop_priority(node_parameters(scenario, mode="lockstep"), "lockstep", 20)
    assert "simulator.priority" not in lock["simulator"]  # lockstep does not wait on the wall clock
    own = with_loop_priority(node_parameters(scenario, mode="realtime", sets=["simulator.priority=3"]), "realtime", 20)
    assert own["simulator"]["simulator.priority"] == 3  # a --set wins
    bad = subprocess.run(
        [str(Path(sys.executable).with_name("softarm")), "bringup", str(scenario), "--loop-priority", "120"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "--loop-priority" in bad.stderr and "0..99" in bad.stderr


def test_take_waiting_takes_every_waiting_message_in_order(ros_domain):
    """rclpy_private.take_waiting (rclpy's private take path, the nodes' one use of it): the messages a publisher sent
    to a subscription no executor spins come back all, in order, as the CDR bytes of their encoding, with the
    message info when asked; none is left. Fails loudly if rclpy changes that path."""
    import rclpy

    from softarm_ros.messages.packers import pack_labelled, unpack_float64_data
    from softarm_ros.nodes import common, rclpy_private

    rclpy.init(args=["test_take"], domain_id=int(ros_domain["ROS_DOMAIN_ID"]))
    try:
        pub_node, sub_node = rclpy.create_node("take_pub"), rclpy.create_node("take_sub")
        pub = common.create_publisher(pub_node, "pressure_cmd")
        sub = common.create_subscription(sub_node, "pressure_cmd", lambda _d: None, raw=True)
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)

        def send_and_take(values: list[list[float]], info: bool) -> list:
            for p in values:
                pub.publish(pack_labelled(["chamber"], p, 3, 3))
            got: list = []
            while len(got) < len(values) and time.monotonic() < deadline:
                got += rclpy_private.take_waiting(sub, info=info)
                time.sleep(0.01)
            return got

        sent = [[float(k), 2.0 * k, 3.0 * k] for k in range(8)]
        got = send_and_take(sent, info=True)
        assert [list(unpack_float64_data(d)) for d, _ in got] == sent
        assert all(isinstance(i, dict) and "source_timestamp" in i for _, i in got)
        got = send_and_take(sent[:2], info=False)
        assert [list(unpack_float64_data(d)) for d in got] == sent[:2]
        assert rclpy_private.take_waiting(sub) == []
        pub_node.destroy_node()
        sub_node.destroy_node()
    finally:
        rclpy.try_shutdown()

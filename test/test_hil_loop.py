"""The whole software HIL loop (issue 6, acceptance 5): trajectory -> controller -> bridge -> pty -> emulator ->
measured pressures -> simulator, each its own process over DDS on the wall clock; the tip settles within 1 mm of
the set-point and holds there.

The scenario is config/scenarios/hil_setpoint.yaml with its HIL gain set (k1 = k2 = 20): the paper's gains
(k1 = k2 = 500) assume ideal actuation and oscillate once the regulator lag (40 ms) and a few ms of transport
delay are in the loop; the scenario file and docs/hil.md give the phase-margin argument. The
simulator runs in realtime mode (the bridge and emulator live on the wall clock, so lockstep cannot apply) and
takes its pressures from /softarm/pressure_measured.
"""

from __future__ import annotations

import collections
import math
import re
import signal
import subprocess
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from hil_util import BIN, bridge_node, commands, emulator, raised_priority, wait_for
from rclpy.executors import SingleThreadedExecutor

from softarm_ros import contract
from softarm_ros.control import SlidingModeController
from softarm_ros.hil.emulator import RegulatorBank, RegulatorSpec
from softarm_ros.messages import builders as M
from softarm_ros.messages.packers import encode_topic
from softarm_ros.model import CosseratArm
from softarm_ros.nodes.common import create_publisher, create_subscription, owner
from softarm_ros.paths import config_path
from softarm_ros.sim.runner import measurement
from softarm_ros.sim.scenario import load_scenario

SCENARIO = config_path("scenarios/hil_setpoint.yaml")
T_END = 4.5  # s of sim time
HOLD_FROM = 3.0  # s: from here to T_END the tip must stay within 1 mm (the step is 1.0-1.3 s)
OFFSET = -2000.0  # Pa: in the measured != commanded test, the emulated regulators deliver (and read) set-point + OFFSET


def _one_process_loop(params: dict, delay: float, t_end: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Controller -> a pure delay -> the emulator's regulator model (RegulatorBank, on sim time) -> CosseratArm, in
    one process without DDS; return (t, z, z_set)."""
    arm = CosseratArm.from_config(params)
    ctl = SlidingModeController.from_config(params)
    dt = arm.solver.dt
    bank = RegulatorBank(RegulatorSpec())  # the emulator's defaults: tau 40 ms, 10 Pa resolution, no deadband
    res = arm.reset(pressure=[0.0, 0.0, 0.0], t=0.0)
    traj = load_scenario(SCENARIO).make_trajectory(np.array(res.state.tip_position))
    queue = collections.deque([np.zeros(3)] * (int(round(delay / dt)) + 1))
    ts, zs = [], []
    bank.command([0.0, 0.0, 0.0], now=0.0)
    for k in range(int(round(t_end / dt))):
        t = k * dt
        sp = traj.sample(t)
        meas = measurement(res.state)
        meas.t = t
        queue.append(ctl.update(meas, sp.position, sp.velocity, sp.acceleration).pressure)
        bank.command(queue.popleft(), now=t)  # what was commanded `delay` ago reaches the regulators now
        res = arm.step(pressure=bank.pressures(now=t + dt))  # implicit step: the inputs at t + dt
        ts.append(t + dt)
        zs.append(float(res.state.tip_position[2]))
    return np.array(ts), np.array(zs), float(traj.sample(t_end).position[2])


def loop_margins(gains: dict, tau: float, delay: float) -> tuple[float, float]:
    """Phase margin (deg) at the first crossover and gain margin (dB) of the linearised loop (docs/hil.md).

    Tip mass plus rod (m_t + rho A L0 / 3), axial stiffness k = EA/L0 and damping c = 3 eta A/L0; the chamber force
    lags the command by D(s) = exp(-sT)/(tau s + 1); eq. 20 feeds back n_L = (k + c s) x and m a with
    a = -(Kd s + Kp + Ki/s) x, Kp = (K c1 + c3)/c2, Kd = K + c1/c2, Ki = K c3/c2, K = k1 + k2 (eq. 21 as printed,
    inside the boundary layer). Characteristic equation m s^2 + (c s + k)(1 - D) + D m C = 0, so the loop is
    L = D m C / (m s^2 + (c s + k)(1 - D)).
    """
    E, A, L0, eta, rho = 350e3, 0.6e-3, 0.17, 1500.0, 1100.0
    m, k, c = 0.2 + rho * A * L0 / 3.0, E * A / L0, 3.0 * eta * A / L0
    K = gains["controller.k1"] + gains["controller.k2"]
    c1, c2, c3 = gains["controller.c1"], gains["controller.c2"], gains["controller.c3"]
    kp, kd, ki = (K * c1 + c3) / c2, K + c1 / c2, K * c3 / c2
    w = np.logspace(-2, 3.5, 40000)
    s = 1j * w
    D = np.exp(-s * delay) / (tau * s + 1.0)
    loop = D * m * (kd * s + kp + ki / s) / (m * s**2 + (c * s + k) * (1.0 - D))
    mag, phase = np.abs(loop), np.unwrap(np.angle(loop))
    cross = np.flatnonzero(np.diff(np.sign(mag - 1.0)))[0]
    pm = 180.0 + math.degrees(phase[cross])
    at180 = np.flatnonzero(np.diff(np.sign(phase + math.pi)))
    gm = -20.0 * math.log10(mag[at180[0]]) if at180.size else math.inf
    return pm, gm


PAPER = {
    "controller.c1": 5.0,
    "controller.c2": 0.1,
    "controller.c3": 1.0,
    "controller.k1": 500.0,
    "controller.k2": 500.0,
}


def test_lag_and_delay_in_one_process_paper_gains_vs_hil_gains():
    """Without DDS: the regulator lag alone leaves the paper's gains stable; a 5 ms delay on top makes them
    oscillate (as the linearised phase margin predicts); the HIL gain set settles within 1 mm with 0-200 ms."""
    sc = load_scenario(SCENARIO)
    hil = {k: sc.params[k] for k in PAPER}
    # the linearised loop (independent of the engine): paper gains, 40 ms lag: PM ~18 deg, gone with 5 ms delay
    pm_lag, _ = loop_margins(PAPER, 0.04, 0.0)
    pm_delay, _ = loop_margins(PAPER, 0.04, 0.005)
    assert 5.0 < pm_lag < 30.0 and pm_delay < 0.0, (pm_lag, pm_delay)
    for delay in (0.0, 0.05, 0.1, 0.15):
        pm, gm = loop_margins(hil, 0.04, delay)
        assert pm >= 60.0 and gm >= 6.0, (delay, pm, gm)
    # the rod engine, paper gains at the paper's 1 ms step
    paper = {**sc.params, **PAPER, "solver.dt": 0.001}
    t, z, z_set = _one_process_loop(paper, 0.0, 2.7)
    assert np.max(np.abs(z[t >= 1.7] - z_set)) < 0.1e-3  # the lag alone: settled
    t, z, z_set = _one_process_loop(paper, 0.005, 2.7)
    paper_delay = np.max(np.abs(z[t >= 1.7] - z_set))
    assert paper_delay > 1e-3  # + 5 ms of delay: a limit cycle of millimetres
    # the HIL gain set at the scenario's 5 ms step
    report = []
    for delay in (0.0, 0.1, 0.2):
        t, z, z_set = _one_process_loop(sc.params, delay, T_END)
        worst = float(np.max(np.abs(z[t >= HOLD_FROM] - z_set)))
        report.append(f"{delay * 1e3:.0f} ms: {worst * 1e3:.3f} mm")
        assert worst <= 1e-3, (delay, worst)
    print(
        f"\npaper gains: PM {pm_lag:.1f} deg (lag only), {pm_delay:.1f} deg (+5 ms), worst in the last 1 s with "
        f"5 ms {paper_delay * 1e3:.2f} mm; HIL gains, worst |z - z_set| over [{HOLD_FROM}, {T_END}] s: "
        + ", ".join(report)
    )


# The loop's processes run 5 nice levels above normal (3x the CPU share of a normal process under contention), as a
# real-time rig would run its loop above batch work: on two cores shared with several busy processes a normal-priority
# loop is starved for hundreds of ms at a time (the bridge's watchdog then vents, correctly).
NICE = 5


def _node(name: str, env: dict, params: dict, log) -> subprocess.Popen:
    argv = [str(BIN.parent / "lib" / "softarm_ros" / name), "--ros-args"]
    for k, v in params.items():
        argv += ["-p", f"{k}:={v}"]
    return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, preexec_fn=raised_priority(NICE))


def _run_loop(tmp_path, ros_domain, emu_args: tuple[str, ...], t_end: float) -> dict:
    """Run the six-process HIL loop until the simulator reaches ``t_end``; return what a test checks."""
    sc = load_scenario(SCENARIO)
    gains = {
        k: v
        for k, v in sc.params.items()
        if k.startswith("controller.") and isinstance(v, float) and k[11:] in ("c1", "c2", "c3", "k1", "k2")
    }
    assert gains["controller.k1"] == 20.0  # the HIL gain set, not the paper's
    dt = float(sc.params["solver.dt"])
    tips: list[tuple[float, float, float, float]] = []  # (sim t, x, y, z)
    procs: list[subprocess.Popen] = []
    logs = {n: (tmp_path / f"{n}.log").open("w") for n in ("simulator", "controller", "trajectory")}
    t0 = time.monotonic()
    bridge = {
        "bridge.rate": 100.0,
        "bridge.watchdog_timeout": 0.5,
        "bridge.autostart": "active",
        # 0.25 s (default 50 ms): the emulator is a Python process on a loaded 2-core machine and can be
        # off-CPU for longer than a real device takes to answer; three missed replies would be a loss (vent)
        "bridge.reply_timeout": 0.25,
    }
    with (
        emulator(tmp_path, *emu_args, nice=NICE) as emu,
        bridge_node(ros_domain, {"bridge.port": emu.where, **bridge}, tmp_path / "bridge.log", nice=NICE),
    ):
        try:
            procs.append(
                _node("controller", ros_domain, {"use_sim_time": True, "solver.dt": dt, **gains}, logs["controller"])
            )
            procs.append(
                _node(
                    "trajectory",
                    ros_domain,
                    {"use_sim_time": True, "trajectory_node.scenario": str(SCENARIO)},
                    logs["trajectory"],
                )
            )
            with rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])):
                node = rclpy.create_node("hil_loop_probe")

                def on_tip(msg: PoseStamped) -> None:
                    t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                    tips.append((t, msg.pose.position.x, msg.pose.position.y, msg.pose.position.z))

                create_subscription(node, "tip_pose", on_tip)
                ex = SingleThreadedExecutor()
                ex.add_node(node)
                links = [("pressure_cmd", "controller", "regulator_bridge"), ("setpoint", "trajectory", "controller")]

                def graph_ready() -> bool:
                    ex.spin_once(timeout_sec=0.05)
                    for key, pub, sub in links:
                        name = contract.topic(key).name
                        if not (
                            any(owner(e.node_name) == pub for e in node.get_publishers_info_by_topic(name))
                            and any(owner(e.node_name) == sub for e in node.get_subscriptions_info_by_topic(name))
                        ):
                            return False
                    return True

                # Discovery is slow on a loaded machine: the simulator comes last, once the controller's commands
                # have a way to the bridge, and its clock starts once the controller (tip topics, /clock) and the
                # trajectory (/clock) are matched to it (wait_for_subscriber) and the first measured pressures are in.
                assert wait_for(graph_ready, 40.0, period=0.0), [
                    (tmp_path / f"{n}.log").read_text()[-2000:] for n in logs
                ]
                procs.append(
                    _node(
                        "simulator",
                        ros_domain,
                        {
                            "simulator.mode": "realtime",
                            "solver.dt": dt,
                            "simulator.input": "pressure_measured",
                            "simulator.wait_for_subscriber": "controller,trajectory",
                            # the measured pressures stand for the chambers' own: a stalled stream (a starved bridge)
                            # holds them, it does not empty them (default 0.5 s); a lost device is the bridge's to vent
                            "simulator.command_timeout": 2.0,
                        },
                        logs["simulator"],
                    )
                )
                deadline = time.monotonic() + 50.0
                while time.monotonic() < deadline and not (tips and tips[-1][0] >= t_end):
                    ex.spin_once(timeout_sec=0.05)
                    assert all(p.poll() is None for p in procs), [
                        (tmp_path / f"{n}.log").read_text()[-2000:] for n in logs
                    ]
                t_done = time.monotonic()
                ex.shutdown()
                node.destroy_node()
        finally:
            for p in procs:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
            for fh in logs.values():
                fh.close()
    wall = time.monotonic() - t0
    assert tips and tips[-1][0] >= t_end, f"the simulation only reached t = {tips[-1][0] if tips else None} s"
    log = emu.entries()
    sets = commands(log, "SET")
    assert len(sets) > 50 and max(max(e["args"]) for e in sets) > 5e3  # pressures went through the regulators
    sim_log = (tmp_path / "simulator.log").read_text()
    m = re.search(r"RTF ([\d.]+), latency median ([\d.na]+) ms p99 ([\d.na]+) ms", sim_log)
    return {
        "sc": sc,
        "dt": dt,
        "tips": tips,
        "log": log,
        "sets": sets,
        "t_done": t_done,
        "wall": wall,
        "totals": m.group(0) if m else "(no totals)",
    }


def test_on_measured_pressures_the_clock_waits_until_the_bridge_applies_the_commands(tmp_path, ros_domain):
    """The bridge (active, the emulator behind it) publishes the vented device's measured pressures every cycle, but
    no command reaches it (no controller yet: what a bridge whose subscription has not matched the controller's
    publisher sees). The simulator on ``pressure_measured`` gets them and does not start its clock: it logs that it
    waits for the bridge to apply the commands. Once commands reach the bridge (its link state goes ``active``,
    SETs reach the device) the clock starts.

    Before the wait the simulator logged "first command received: clock started" a few ms after its first measured
    pressures: docs/hil.md's by-hand block then ran its 2.5 s on a vented device in about one run of seven under
    load (0 SETs, test_hil_docs.py).
    """
    log_path = tmp_path / "simulator.log"
    params = {"bridge.rate": 100.0, "bridge.watchdog_timeout": 0.5, "bridge.autostart": "active"}
    params["bridge.reply_timeout"] = 0.25
    with (
        emulator(tmp_path, nice=NICE) as emu,
        bridge_node(ros_domain, {"bridge.port": emu.where, **params}, tmp_path / "bridge.log", nice=NICE),
        log_path.open("w") as log,
    ):
        sim_params = {"simulator.mode": "realtime", "solver.dt": 0.01, "simulator.input": "pressure_measured"}
        sim = _node("simulator", ros_domain, sim_params, log)
        try:

            def waiting_or_started() -> bool:
                text = log_path.read_text()
                return "waiting for the regulator bridge" in text or "clock started" in text or sim.poll() is not None

            assert wait_for(waiting_or_started, 60.0, period=0.05), log_path.read_text()
            time.sleep(1.0)  # (a few more bridge diagnostics, 2 Hz: each one says "not applying")
            text = log_path.read_text()
            assert "clock started" not in text, f"the clock started on the vented device's pressures:\n{text}"
            assert "waiting for the regulator bridge to apply the controller's commands" in text, text
            assert not commands(emu.entries(), "SET")  # nothing was applied: the measured pressures are vented zeros
            with rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])):
                node = rclpy.create_node("hil_start_probe")
                pub = create_publisher(node, "pressure_cmd")
                cmd = encode_topic("pressure_cmd", M.pressure_array([10e3, 10e3, 10e3]))
                node.create_timer(0.01, lambda: pub.publish(cmd))
                ex = SingleThreadedExecutor()
                ex.add_node(node)
                t_cmd = time.monotonic()

                def started() -> bool:
                    ex.spin_once(timeout_sec=0.01)
                    return "clock started" in log_path.read_text() or sim.poll() is not None

                assert wait_for(started, 60.0, period=0.0), log_path.read_text()
                t_start = time.monotonic()
                ex.shutdown()
                node.destroy_node()
        finally:
            if sim.poll() is None:
                sim.send_signal(signal.SIGINT)
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                sim.kill()
    text = log_path.read_text()
    sets = commands(emu.entries(), "SET")
    assert sets and sets[0]["t"] >= t_cmd, sets[:1]  # the commands reached the device, after they were sent
    assert "the regulator bridge applies the commands" in text, text
    print(
        f"\nthe clock started {t_start - t_cmd:.2f} s after the first command was sent, "
        f"{t_start - sets[0]['t']:.2f} s after the device's first SET"
    )


def _end_pressures(run: dict, t_end: float) -> tuple[float, float, float]:
    """(closed-form pressure of the tip's stretch, the device's pressure, the commanded pressure) at the end of a
    run, chamber means in Pa. The arm is quasi-static there: its stretch from home is the closed form
    z - z_home = L0 F / (EA), F = 3 P A_i (docs/model.md, number 1; gravity is in z_home)."""
    p, tips, t_done = run["sc"].params, run["tips"], run["t_done"]
    area_i = math.pi * p["arm.chamber_radius"] ** 2
    z_home = float(CosseratArm.from_config(p).statics(pressure=[0.0, 0.0, 0.0]).state.tip_position[2])
    z_end = sum(z for t, _x, _y, z in tips if t >= t_end - 0.2) / len([t for t, *_ in tips if t >= t_end - 0.2])
    p_closed = p["arm.youngs_modulus"] * p["arm.area"] * (z_end - z_home) / (p["arm.length"] * 3.0 * area_i)
    p_device = [e["p"] for e in run["log"] if "p" in e and t_done - 0.7 <= e["t"] <= t_done - 0.2]
    p_cmds = [e["args"] for e in run["sets"] if t_done - 0.7 <= e["t"] <= t_done - 0.2]
    assert p_device and p_cmds, "no device readings or commands at the end of the run"
    p_dev = sum(sum(v) / 3.0 for v in p_device) / len(p_device)
    p_cmd = sum(sum(v) / 3.0 for v in p_cmds) / len(p_cmds)
    return p_closed, p_dev, p_cmd


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_hil_loop_settles_within_1mm(tmp_path, ros_domain):
    run = _run_loop(tmp_path, ros_domain, (), T_END)
    sc, dt, tips, sets = run["sc"], run["dt"], run["tips"], run["sets"]
    z_set = float(sc.make_trajectory([0.0, 0.0, 0.17203]).sample(100.0).position[2])
    hold = [(t, z) for t, _x, _y, z in tips if HOLD_FROM <= t <= T_END]
    assert len(hold) > 0.5 * (T_END - HOLD_FROM) / dt  # the probe saw most states
    worst = max(abs(z - z_set) for _t, z in hold)
    late = [t for t, _x, _y, z in tips if abs(z - z_set) > 1e-3]
    print(
        f"\nHIL loop ({run['wall']:.1f} s wall): worst |z - z_set| over t in [{HOLD_FROM}, {T_END}] s = "
        f"{worst * 1e3:.3f} mm ({len(hold)} poses); last > 1 mm at t = {late[-1] if late else 0.0:.3f} s; "
        f"{len(sets)} SETs reached the emulator; simulator {run['totals']}"
    )
    trace = " ".join(f"{t:.2f}:{(z - z_set) * 1e3:+.2f}" for t, _x, _y, z in tips[:: max(1, int(0.1 / dt))])
    assert worst <= 1e-3, f"t: z - z_set (mm) {trace}"
    # ... and the plant ran on what the device measured (test_hil_loop_plant_follows_the_measured_pressure shows it
    # with measured != commanded)
    p_closed, p_dev, _ = _end_pressures(run, T_END)
    print(f"device at the end {p_dev:.0f} Pa, closed form for the tip's stretch {p_closed:.0f} Pa")
    assert abs(p_dev - p_closed) <= 0.05 * p_closed, (p_dev, p_closed)


def test_hil_loop_plant_follows_the_measured_pressure(tmp_path, ros_domain):
    """The emulated regulators miss their set-point (``--offset=-2000``: each delivers, and its sensor reads, 2 kPa
    less), so measured != commanded: the tip's stretch is the closed form of the device's pressure, and ~4 tolerances
    away from that of the command. (The offset is a steady disturbance the HIL gains' slow integral (c3 = 0.5/s)
    takes longer than this run to remove, so the 1 mm hold is the other test's, without an offset.)

    With the simulator run on the commands (``simulator.input: pressure_cmd``, bypassing the bridge and the device)
    it failed: the stretch's closed form gave the commanded pressure, 10,560 Pa, against the device's 8,560 Pa. With
    the bridge's measurements (as here): device 5,236 Pa, closed form 5,227 Pa, commanded 7,262 Pa."""
    t_end = 3.0  # s: the step is over at 1.3 s; from 2.8 s the arm is quasi-static
    run = _run_loop(tmp_path, ros_domain, (f"--offset={OFFSET:g}",), t_end)
    p_closed, p_dev, p_cmd = _end_pressures(run, t_end)
    print(
        f"\nHIL loop with a {OFFSET:g} Pa regulator offset ({run['wall']:.1f} s wall): device {p_dev:.0f} Pa, "
        f"commanded {p_cmd:.0f} Pa, closed form for the tip's stretch {p_closed:.0f} Pa; simulator {run['totals']}"
    )
    # the offset reached the loop: the device's pressure is its set-point + OFFSET (within its 10 Pa resolution and
    # the slow drift of the command over the averaging window)...
    assert abs((p_dev - p_cmd) - OFFSET) <= 0.1 * abs(OFFSET), (p_dev, p_cmd)
    # ... and the plant followed the device, not the command
    assert abs(p_dev - p_closed) <= 0.05 * p_closed, (p_dev, p_closed)
    assert abs(p_cmd - p_closed) > 3 * 0.05 * p_closed, (p_cmd, p_closed)

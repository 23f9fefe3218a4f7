"""The whole software HIL loop (issue 6, acceptance 5): trajectory -> controller -> bridge -> pty -> emulator ->
measured pressures -> simulator, each its own process over DDS; the tip settles within 1 mm of the set-point.

KNOWN TO FAIL (hence ``long``, outside ``make test``): the path runs end to end, but with the paper's gains the
loop oscillates (pressures swinging 0 <-> ~96 kPa, worst error ~56 mm in the last second) once the regulator lag
(40 ms) and the DDS + pty hops (simulator command latency median ~26 ms, p99 ~85 ms with six processes on two
cores) are in it; a smaller lag (5 ms) does not help, so the delay, not the lag, is what the gains cannot take.
"""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from hil_util import BIN, bridge_node, commands, emulator
from rclpy.executors import SingleThreadedExecutor

from softarm_ros.nodes.common import create_subscription

Z_SET = 0.18  # m; home is z = 0.17203 m
SCENARIO = f"""duration: 1000.0
description: one set-point step for the HIL loop test
controller: {{}}
trajectory:
  type: setpoints
  start: home
  t0: 0.3
  blend: 0.3
  points:
    - {{z: {Z_SET}, hold: 1000.0}}
"""


def _node(name: str, env: dict, params: dict, log) -> subprocess.Popen:
    argv = [str(BIN.parent / "lib" / "softarm_ros" / name), "--ros-args"]
    for k, v in params.items():
        argv += ["-p", f"{k}:={v}"]
    return subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT)


@pytest.mark.long
def test_hil_loop_settles_within_1mm(tmp_path, ros_domain):
    tips: list[tuple[float, float, float, float]] = []  # (sim t, x, y, z)
    procs: list[subprocess.Popen] = []
    scenario = tmp_path / "hil_setpoint.yaml"
    scenario.write_text(SCENARIO, encoding="utf-8")
    logs = {n: (tmp_path / f"{n}.log").open("w") for n in ("simulator", "controller", "trajectory")}
    with emulator(tmp_path) as emu, bridge_node(
        ros_domain, {"bridge.port": emu.where, "bridge.rate": 500.0, "bridge.watchdog_timeout": 0.5},
        tmp_path / "bridge.log",
    ):
        try:
            procs.append(_node("simulator", ros_domain, {"simulator.mode": "realtime",
                                                          "simulator.input": "pressure_measured"},
                               logs["simulator"]))
            procs.append(_node("controller", ros_domain, {"use_sim_time": True}, logs["controller"]))
            procs.append(_node("trajectory", ros_domain,
                               {"use_sim_time": True, "trajectory_node.scenario": str(scenario)}, logs["trajectory"]))
            with rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])):
                node = rclpy.create_node("hil_loop_probe")

                def on_tip(msg: PoseStamped) -> None:
                    t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                    tips.append((t, msg.pose.position.x, msg.pose.position.y, msg.pose.position.z))

                create_subscription(node, "tip_pose", on_tip)
                ex = SingleThreadedExecutor()
                ex.add_node(node)
                deadline = time.monotonic() + 150.0
                while time.monotonic() < deadline and not (tips and tips[-1][0] >= 4.0):
                    ex.spin_once(timeout_sec=0.05)
                    assert all(p.poll() is None for p in procs), [
                        (tmp_path / f"{n}.log").read_text()[-2000:] for n in logs]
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
    assert tips and tips[-1][0] >= 4.0, f"the simulation only reached t = {tips[-1][0] if tips else None} s"
    sets = commands(emu.entries(), "SET")
    assert len(sets) > 100  # the pressures really went through the emulated regulators
    tail = [z for t, _x, _y, z in tips if t >= tips[-1][0] - 1.0]
    worst = max(abs(z - Z_SET) for z in tail)
    print(f"\nHIL loop: last 1 s of sim time, worst |z - z_set| = {worst * 1e3:.3f} mm over {len(tail)} poses; "
          f"{len(sets)} SETs reached the emulator")
    assert worst <= 1e-3

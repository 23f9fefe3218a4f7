"""The simulator node with the regulator model and the emulated sensor, over real DDS: the emulated mocap pose on
its contract topic (capture frame, stamped when true, at the sensor's rate) and the measured pressures when no
bridge runs (docs/model.md, "The regulators and the sensor")."""

from __future__ import annotations

import math

from rosgraph_helpers import NodeProc, Probe, pressure_command


def test_the_node_publishes_the_emulated_pose_and_the_measured_pressures(tmp_path, ros_domain):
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
            "sensor.rate:=100.0",
            "-p",
            "sensor.latency:=0.005",
            "-p",
            "sensor.world_to_base:=[0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]",
            "-p",
            "sensor.frame_id:=world",
            "-p",
            "regulator.time_constant:=0.02",
        ],
    )
    try:
        pub = probe.publisher("pressure_cmd")
        probe.wait(lambda: pub.get_subscription_count() > 0, 60.0, "the simulator's subscription")
        cmd = [20000.0, 20000.0, 20000.0]
        probe.wait(lambda: (pub.publish(pressure_command(cmd)), sim.wait_log("clock started", 0.3))[1], 60.0, "start")
        probe.wait(lambda: len(probe.get("mocap_pose")) >= 20, 60.0, "20 emulated poses")
        probe.wait(lambda: len(probe.get("pressure_measured")) >= 50, 60.0, "measured pressures")
        poses = probe.get("mocap_pose")
        stamps = [p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in poses]
        assert all(p.header.frame_id == "world" for p in poses)
        assert all(abs(s * 100.0 - round(s * 100.0)) < 1e-6 for s in stamps), stamps  # on the 100 Hz grid
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        # the capture frame is the base shifted 0.5 m along x: the tip hangs below x = 0.5 m
        assert all(abs(p.pose.position.x - 0.5) < 0.01 and 0.1 < p.pose.position.z < 0.2 for p in poses)
        measured = [list(m.data) for m in probe.get("pressure_measured")]
        assert all(len(m) == 3 and all(math.isfinite(v) and 0.0 <= v <= 20000.0 + 1e-6 for v in m) for m in measured)
        assert max(m[0] for m in measured) > 15000.0  # the lag is followed to the command
    finally:
        probe.close()
        assert sim.stop() == 0, sim.text()

"""``softarm compare`` (issue 5, acceptance 6): a recording re-simulated through the model.

A one-process run (``softarm simulate --out``) and a lockstep ROS graph run (``bringup --record``) are
re-simulated from their recorded commands and disturbances and must agree with their recorded tip
trajectory to the solver tolerance (RMS < 1e-6 m); the recorded trajectory is read back independently
with ``rosbags``. A wrong arm parameter must show a clearly larger error (the check can fail), and a
file without the needed topics is a one-line error with exit status 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from softarm_ros import contract
from softarm_ros.bag import BagReader, BagWriter
from softarm_ros.messages import builders as msgs
from softarm_ros.messages import encode

SOFTARM = str(Path(sys.executable).parent / "softarm")
PLANT_E = 420000.0  # the simulated arm is 20 % stiffer than the controller's nominal model (350 kPa)

# closed loop with a model mismatch (plant:) and a body-frame disturbance pulse, 0.6 s at dt = 1 ms
CLOSED = {
    "duration": 0.6,
    "plant": {"arm.youngs_modulus": PLANT_E},
    "controller": {},
    "trajectory": {"type": "setpoints", "t0": 0.1, "blend": 0.2, "points": [{"z": 0.18, "hold": 0.5}]},
    "disturbance": [{"t": 0.4, "duration": 0.1, "force": [0.0, 0.0, 2.0], "moment": [0.0, -0.1, 0.0], "frame": "body"}],
}
OPEN = {
    "duration": 0.4,
    "pressure": [
        {"t": 0.0, "value": [0.0, 0.0, 0.0]},
        {"t": 0.05, "value": [30000.0, 10000.0, 10000.0]},
        {"t": 0.25, "value": [20000.0, 20000.0, 40000.0]},
    ],
}


def _softarm(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([SOFTARM, *map(str, args)], capture_output=True, text=True, timeout=300)


def _simulate(tmp_path: Path, doc: dict, name: str) -> Path:
    scenario = tmp_path / f"{name}.yaml"
    scenario.write_text(yaml.safe_dump(doc), encoding="utf-8")
    out = tmp_path / f"{name}.mcap"
    proc = _softarm("simulate", scenario, "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


def _compare(*args: object) -> dict:
    proc = _softarm("compare", *args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _rosbags_tip(path: Path) -> np.ndarray:
    """The recorded tip positions by stamp, read by rosbags (an independent reader)."""
    rows = {}
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == contract.topic("tip_pose").name]
        for c, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, c.msgtype)
            rows[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = (
                m.pose.position.x,
                m.pose.position.y,
                m.pose.position.z,
            )
    return np.array([rows[k] for k in sorted(rows)])


def test_one_process_recording_agrees_to_the_solver_tolerance(tmp_path):
    bag = _simulate(tmp_path, CLOSED, "closed")
    fig = tmp_path / "compare.png"
    report = _compare(bag, "--plot", fig)
    tip = _rosbags_tip(bag)
    print(
        f"acceptance 6 (one process): {report['poses']} poses, RMS {report['rms_m']:.3e} m, "
        f"max {report['max_m']:.3e} m; recorded tip moved {1e3 * report['recorded_range_m']:.3f} mm"
    )
    assert report["poses"] == len(tip) == 601
    assert np.ptp(tip[:, 2]) > 5e-3 and np.ptp(tip[:, 0]) > 1e-6  # the run did something (step + tilting pulse)
    assert report["recorded_range_m"] == pytest.approx(float(np.max(np.ptp(tip, axis=0))), rel=1e-12)
    assert report["rms_m"] < 1e-6 and report["max_m"] < 1e-6
    assert all(report["axes"][a]["max"] < 1e-6 for a in "xyz")
    assert report["parameters"].startswith("metadata softarm_plant")
    assert report["disturbances"] == 601 and report["input_topic"] == contract.topic("pressure_cmd").name
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = _softarm("compare", bag)
    assert text.returncode == 0 and "rms" in text.stdout and "|r|" in text.stdout


def test_a_measured_feedback_run_with_emulated_regulators_replays_on_the_measured_pressures(tmp_path):
    """One process, the controller on the emulated capture, the regulators lagging (30 ms + 5 ms): the recorded
    measured pressures are the ones each state was solved with, so the re-simulation on them is exact."""
    doc = {
        **CLOSED,
        "gains": "controller_hardware.yaml",
        "overrides": {
            "regulator.time_constant": 0.03,
            "regulator.dead_time": 0.005,
            "sensor.rate": 120.0,
            "sensor.position_noise": 1e-4,
            "sensor.orientation_noise": 1e-3,
            "sensor.latency": 0.005,
        },
    }
    bag = _simulate(tmp_path, doc, "measured")
    report = _compare(bag)
    assert report["input_topic"] == contract.topic("pressure_measured").name
    assert report["recorded_range_m"] > 5e-3  # the step was made
    assert report["rms_m"] < 1e-6 and report["max_m"] < 1e-6, report
    # the commands are not what the rod felt (the regulators lag them): on them the error is large
    lagged = _compare(bag, "--input", "pressure_cmd")
    assert lagged["rms_m"] > 1e-5, lagged


def test_a_wrong_arm_parameter_shows_a_clearly_larger_error(tmp_path):
    bag = _simulate(tmp_path, CLOSED, "closed")
    right = _compare(bag)
    wrong = _compare(bag, "--set", "arm.youngs_modulus=350000.0")  # the nominal model, not the plant
    print(f"negative: RMS {right['rms_m']:.3e} m with the recorded plant, {wrong['rms_m']:.3e} m with E = 350 kPa")
    assert wrong["rms_m"] > 1e-4 and wrong["max_m"] > 1e-4
    assert wrong["rms_m"] > 1e3 * max(right["rms_m"], 1e-12)
    assert "--set arm.youngs_modulus=350000.0" in wrong["parameters"]


def test_open_loop_recording_agrees(tmp_path):
    """An open-loop recording stores the pressure each state was solved with: stepped with the new time's value."""
    bag = _simulate(tmp_path, OPEN, "open")
    report = _compare(bag)
    print(f"open loop: RMS {report['rms_m']:.3e} m, max {report['max_m']:.3e} m")
    assert report["input_semantics"].startswith("pressure of the state")
    assert report["recorded_range_m"] > 1e-3
    assert report["max_m"] < 1e-6
    # the same recording with 20 bytes flipped in one chunk (issue 11, acceptance 6): compared, with the warning
    from test_bag import damaged_copy

    flipped = tmp_path / "flipped.mcap"
    _, offset, lost = damaged_copy(bag, flipped)
    with BagReader(flipped) as reader:
        lost_poses = reader.damaged_chunks[0].lost[contract.topic("tip_pose").name]
    proc = _softarm("compare", flipped, "--json")
    assert proc.returncode == 0, proc.stderr
    (line,) = [w for w in proc.stderr.splitlines() if "warning" in w]
    assert f"at byte {offset}" in line and f"{lost} messages lost" in line
    damaged = json.loads(proc.stdout)
    assert 0 < lost_poses and damaged["poses"] == report["poses"] - lost_poses


def _copy_without(src: Path, dst: Path, drop_metadata: str = "", keep_topics: tuple[str, ...] | None = None) -> Path:
    with BagReader(src) as reader, BagWriter(dst) as writer:
        for t in reader.topics.values():
            if keep_topics is None or t.name in keep_topics:
                writer.add_topic(t.name, t.type, t.offered_qos)
        for name, values in reader.metadata:
            if name not in (drop_metadata, "rosbag2"):
                writer.add_metadata(name, values)
        for m in reader.messages(keep_topics):
            writer.write(m.topic, m.data, m.log_time, m.publish_time)
    return dst


def test_without_the_plant_metadata_the_scenario_text_is_used(tmp_path):
    bag = _simulate(tmp_path, CLOSED, "closed")
    old = _copy_without(bag, tmp_path / "old.mcap", drop_metadata="softarm_plant")
    report = _compare(old)
    print(f"scenario-text fallback: {report['parameters']}: RMS {report['rms_m']:.3e} m")
    assert report["parameters"].startswith("scenario text")
    assert report["max_m"] < 1e-6  # plant: E = 420 kPa and the initial pressure were recovered from the scenario


def test_missing_topics_are_one_line_errors(tmp_path):
    bag = _simulate(tmp_path, CLOSED, "closed")
    no_input = _copy_without(
        bag,
        tmp_path / "no_input.mcap",
        keep_topics=(contract.topic("tip_pose").name, contract.topic("disturbance").name),
    )
    clock = contract.topic("clock")
    only_clock = tmp_path / "clock.mcap"
    with BagWriter(only_clock) as w:
        w.add_topic(clock.name, clock.type)
        w.write(clock.name, encode(clock.type, msgs.clock(0)), 0)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    cmd, measured, pose = (contract.topic(k).name for k in ("pressure_cmd", "pressure_measured", "tip_pose"))
    for path, args, needle in (
        (no_input, (), f"no {cmd} or {measured}"),
        (bag, ("--input", "pressure_measured"), f"no {measured}"),
        (only_clock, (), f"no {pose}"),
        (junk, (), "not an MCAP file"),
        (tmp_path / "absent.mcap", (), "cannot open"),
        (bag, ("--set", "arm.youngs_modulus=-1.0"), "arm.youngs_modulus"),
    ):
        proc = _softarm("compare", path, *args)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr


def _rosbags_values(bag: Path, key: str) -> list:
    """A Float64MultiArray topic's data in order, read by rosbags."""
    with AnyReader([bag]) as reader:
        cons = [c for c in reader.connections if c.topic == contract.topic(key).name]
        return [list(reader.deserialize(raw, c.msgtype).data) for c, _, raw in reader.messages(connections=cons)]


def test_graph_recording_agrees(tmp_path, ros_domain):
    """A lockstep graph run recorded by the recorder: commands are matched to states by DDS publish time."""
    from softarm_ros.graph import run_graph

    scenario = tmp_path / "graph.yaml"
    scenario.write_text(yaml.safe_dump({**CLOSED, "duration": 0.5}), encoding="utf-8")
    bag = tmp_path / "graph.mcap"
    result = run_graph(scenario, record=bag, mode="lockstep", echo=None, env=ros_domain)
    assert result.status == 0, result.reason
    report = _compare(bag)
    tip = _rosbags_tip(bag)
    print(
        f"acceptance 6 (ROS graph, lockstep): {report['poses']} poses, RMS {report['rms_m']:.3e} m, "
        f"max {report['max_m']:.3e} m, parameters from {report['parameters']}; graph wall {result.wall_time:.1f} s"
    )
    assert report["poses"] == len(tip) == 501 and np.ptp(tip[:, 2]) > 5e-3
    assert report["parameters"] == "metadata parameters:/simulator"
    assert report["rms_m"] < 1e-6 and report["max_m"] < 1e-6
    # softarm plot reads the same recording on one time base: the commands (no header, logged at wall time) land
    # on the sim-time grid of the poses through the recorded /clock
    from softarm_ros.sim.runfile import load_run

    data = load_run(bag)
    cmd = _rosbags_values(bag, "pressure_cmd")
    assert np.ptp(data["p1_cmd"]) > 1e3  # the pressures move on the set-point step
    assert abs(data["p1_cmd"][-1] - cmd[-1][0]) < 1.0 and abs(data["p1_cmd"][0] - cmd[0][0]) < 1.0


def test_a_one_step_shift_of_the_commands_is_detected(tmp_path):
    """The hold semantics matter: commands applied one step late give an error far above the 1e-6 m bound."""
    from softarm_ros.sim.compare import load_inputs, resimulate

    bag = _simulate(tmp_path, CLOSED, "closed")
    inputs = load_inputs(bag)
    exact = resimulate(inputs).summary()
    inputs.input_t = inputs.input_t + 1_000_000  # each command held from the state after the one it answers
    late = resimulate(inputs).summary()
    print(f"one step late: RMS {late['rms_m']:.3e} m (in step: {exact['rms_m']:.3e} m)")
    assert exact["max_m"] < 1e-6 < late["max_m"]

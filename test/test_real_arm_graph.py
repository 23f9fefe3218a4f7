"""Issue 24, acceptance 6: the whole real-arm chain through ``softarm bringup``, as a user runs it.

``softarm bringup config/scenarios/real_arm_setpoint.yaml --record`` with every default: the simulator's emulated
motion capture (120 Hz, 0.1 mm / 0.05 deg, 5 ms late, in the capture frame) -> the controller on
``feedback: measured`` (config/controller_hardware.yaml, no tip state subscribed to) -> the regulator bridge on a
pty -> the regulator emulator (30 ms lag, 5 ms dead time) -> the measured pressures -> the simulator. The run must
hold its set-points (the end-of-hold error bound of the acceptance, 0.05 mm, on the true tip height), report its
feedback in the summary, and leave a recording that rosbags reads, ``softarm compare`` re-simulates and
``softarm plot`` draws. The tracking figures (RMS, overshoot) through the graph depend on the machine's load; they
are measured in ``softarm bench --case graph_real_arm`` (docs/validation.md), not asserted here.
"""

from __future__ import annotations

import re
import subprocess

import pytest
from hil_util import SOFTARM
from rosbags.highlevel import AnyReader

from softarm_ros import contract
from softarm_ros.bench.real_arm import recording_figures
from softarm_ros.paths import config_path
from softarm_ros.sim.scenario import load_scenario


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_the_real_arm_chain_through_bringup_holds_its_setpoints_and_its_recording_compares(tmp_path, ros_domain):
    scenario = config_path("scenarios/real_arm_setpoint.yaml")
    proc = subprocess.run(
        [SOFTARM, "bringup", str(scenario), "--record"],
        env=ros_domain,
        capture_output=True,
        text=True,
        timeout=180,
        cwd=tmp_path,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "bringup: regulator emulator (tau 30 ms, dead time 5 ms)" in out, out[-3000:]
    feedback = re.search(r"controller: measured feedback (ok|WARN): (\d+) of (\d+) poses fused", out)
    assert feedback and feedback.group(1) == "ok", out[-3000:]
    assert int(feedback.group(3)) >= 900  # 120 Hz over 8 s: 960 poses
    (bag,) = tmp_path.glob("real_arm_setpoint_*.mcap")  # bare --record: the scenario's name and the time

    figures = recording_figures(load_scenario(scenario), bag)
    print(f"\nreal-arm chain through bringup: {figures}")
    assert figures["nonfinite"] == 0
    assert len(figures["end_of_hold_mean_error_mm"]) == 3
    assert max(abs(e) for e in figures["end_of_hold_mean_error_mm"]) <= 0.05, figures
    assert figures["peak_mm"] < 20.0, figures  # no fall home, no runaway (a vent would leave the 0.18-0.20 m holds)

    topics = {contract.topic(k).name for k in ("tip_pose", "mocap_pose", "tip_estimate", "pressure_measured")}
    with AnyReader([bag]) as reader:  # the rosbag2 MCAP format, read by rosbags
        counts = {c.topic: c.msgcount for c in reader.connections if c.topic in topics}
    assert set(counts) == topics and min(counts.values()) >= 500, counts

    compare = subprocess.run(
        [SOFTARM, "compare", str(bag)], env=ros_domain, capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert compare.returncode == 0, compare.stdout + compare.stderr
    rms = re.search(r"\|r\|\s+(\S+)\s+(\S+)", compare.stdout)
    assert rms and float(rms.group(1)) < 5e-4, compare.stdout  # re-simulated on the recorded measured pressures

    plot = subprocess.run(
        [SOFTARM, "plot", str(bag), "--out", str(tmp_path / "run.png")],
        env=ros_domain,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert plot.returncode == 0 and (tmp_path / "run.png").stat().st_size > 10_000, plot.stderr


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_the_twin_node_runs_beside_the_chain_and_publishes_its_residual(tmp_path, ros_domain):
    """Issue 25, item 1: ``softarm bringup config/scenarios/real_arm_twin.yaml --record`` (twin.enabled) starts the
    twin node beside the chain: its residual on the contract's twin_residual (a labelled Float64MultiArray) and its
    status on /diagnostics are recorded, the controller takes its fitted arm (twin_parameters, in the holds, 2 % a
    step at most), and the summary names what it fitted. (Its fit through the graph depends on the load; the
    one-process figures are test_twin.py's.)"""
    from softarm_ros.bag import BagReader
    from softarm_ros.messages import builders as msgs
    from softarm_ros.nodes.twin import RESIDUAL_LABELS

    scenario = config_path("scenarios/real_arm_twin.yaml")
    bag = tmp_path / "twin.mcap"
    proc = subprocess.run(
        [SOFTARM, "bringup", str(scenario), "--duration", "3", "--record", str(bag)],
        env=ros_domain,
        capture_output=True,
        text=True,
        timeout=180,
        cwd=tmp_path,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    line = re.search(r"bringup: twin: (ok|WARN): .*?(\d+) of (\d+) poses; youngs_modulus (\S+)", out)
    assert line, out[-3000:]
    residual, statuses = [], []
    topic, diag = contract.topic("twin_residual").name, contract.topic("diagnostics").name
    with BagReader(bag) as reader:
        for m, d in reader.decoded(topics=[topic, diag]):
            if m.topic == topic:
                residual.append(msgs.labelled_values(d))
            else:
                statuses += [s for s in d["status"] if s["name"] == "softarm: twin"]
    assert len(residual) >= 50, len(residual)
    assert set(residual[-1]) == set(RESIDUAL_LABELS)
    assert all(r["lateral_std"] == 1e-4 for r in residual)  # the sensor's noise, the scenario's
    assert statuses and {"poses", "arm.youngs_modulus.value"} <= {kv["key"] for kv in statuses[-1]["values"]}
    # the hand-over: the twin's fitted arm to the controller, in the hold, each step within twin.max_change (2 %)
    model = []
    with BagReader(bag) as reader:
        for _, d in reader.decoded(topics=[contract.topic("twin_parameters").name]):
            model.append(msgs.labelled_values(d))
    taken = re.search(r"the twin's model taken (\d+) times", out)
    assert model and taken and int(taken.group(1)) >= 1, out[-3000:]
    E = [350e3] + [m["youngs_modulus"] for m in model]
    assert all(abs(b / a - 1.0) <= 0.02 + 1e-12 for a, b in zip(E, E[1:])), E
    assert all(m["t"] >= 0.8 + 0.5 for m in model)  # the first hold from 0.8 s, settled 0.5 s


def test_the_twin_nodes_save_service_writes_a_parameter_file_simulate_takes(tmp_path, ros_domain):
    """Issue 25, item 2: ``~/save`` (std_srvs/Trigger) of ``ros2 run softarm_ros twin`` writes the fitted arm as a
    ROS parameter file; ``softarm simulate --config`` takes it. With no pose yet the fit is the prior: the nominal
    arm (config/arm.yaml: E 350 kPa, tip mass 0.2 kg), which the file must hold exactly. Started bare (no capture
    noise given) the node says which parameters it needs in one line and exits."""
    import yaml
    from rosgraph_helpers import NodeProc, Probe
    from std_srvs.srv import Trigger

    bare = NodeProc("twin", ros_domain, tmp_path)  # started bare: no capture noise to weigh residuals by
    assert bare.proc.wait(timeout=60) != 0
    assert "sensor.position_noise" in bare.text() and "Traceback" not in bare.text(), bare.text()
    out = tmp_path / "fitted.yaml"
    noise = ["-p", "sensor.position_noise:=1.0e-4", "-p", "sensor.orientation_noise:=8.7e-4"]
    node = NodeProc("twin", ros_domain, tmp_path, ["-p", f"twin_node.save_path:={out}", *noise])
    probe = Probe(ros_domain)
    try:
        client = probe.node.create_client(Trigger, "/twin/save")
        probe.wait(lambda: client.service_is_ready(), 60.0, "the twin's ~/save service")
        future = client.call_async(Trigger.Request())
        probe.wait(future.done, 20.0, "the save")
        assert future.result().success, future.result().message
    finally:
        probe.close()
        assert node.stop() == 0, node.text()
    values = yaml.safe_load(out.read_text(encoding="utf-8"))["/**"]["ros__parameters"]["arm"]
    assert values == {"youngs_modulus": 350e3, "tip_mass": 0.2}
    sim = subprocess.run(
        [SOFTARM, "simulate", str(config_path("scenarios/setpoint.yaml")), "--config", str(out), "--duration", "0.05"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert sim.returncode == 0, sim.stderr

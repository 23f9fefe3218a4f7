"""The bag-side tracebacks of issue 27, item 6, as one line and exit status 2: ``softarm info`` into a full device,
``plot``/``animate``/``compare`` on a recording whose topic carries another message type (a KeyError before), and a
protobuf channel (or a CDR channel with a protobuf schema) that was decoded as CDR.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.records import Schema
from mcap_craft import TIP, chunk_of, mcap_file, tip_message, tip_schema

from softarm_ros import contract
from softarm_ros.bag import BagWriter
from softarm_ros.messages import QosProfile, encode
from softarm_ros.messages import builders as M

SOFTARM = str(Path(sys.executable).parent / "softarm")


@pytest.fixture(scope="module")
def step_run(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("run") / "step.mcap"
    scenario = Path(__file__).resolve().parent.parent / "config" / "scenarios" / "open_loop_step.yaml"
    r = subprocess.run(
        [SOFTARM, "simulate", str(scenario), "--out", str(path), "--quiet"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    return path


@pytest.mark.parametrize("json", [True, False], ids=["json", "text"])
def test_info_into_a_full_device_is_one_line(step_run, json):
    with open("/dev/full", "w") as full:
        r = subprocess.run(
            [SOFTARM, "info", *(["--json"] if json else []), str(step_run)],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    assert r.returncode == 2, r.stderr
    assert r.stderr.splitlines() == [
        "softarm info: error: cannot write the output (the standard output): No space left on device"
    ]


def _wrong_type_recording(path: Path, topic_key: str) -> None:
    """A recording of tip poses whose ``topic_key`` topic carries a WrenchStamped (the tip wrench's type) instead."""
    wrench, tip = contract.topic("tip_wrench"), contract.topic("tip_pose")
    name = contract.topic(topic_key).name
    with BagWriter(path) as w:
        w.add_topic(name, wrench.type, [QosProfile.from_spec(wrench.qos)])
        if topic_key != "tip_pose":
            w.add_topic(tip.name, tip.type, [QosProfile.from_spec(tip.qos)])
        for i in range(50):
            w.write(name, encode(wrench.type, M.wrench_stamped(10**6 * i, "softarm_base", [0, 0, 1], [0, 0, 0])), i)
            if topic_key != "tip_pose":
                pose = M.pose_stamped(10**6 * i, "softarm_base", [0, 0, 0.17], [0, 0, 0, 1])
                w.write(tip.name, encode(tip.type, pose), i)


@pytest.mark.parametrize(
    ("command", "topic_key"),
    [
        (["plot", "{f}", "--out", "fig.png"], "tip_pose"),
        (["plot", "{f}", "--out", "fig.png", "--shape"], "backbone"),
        (["animate", "{f}", "--out", "run.gif", "--quiet"], "backbone"),
        (["compare", "{f}"], "tip_pose"),
    ],
    ids=["plot", "plot-shape", "animate", "compare"],
)
def test_a_topic_of_another_type_is_one_line(tmp_path, command, topic_key):
    path = tmp_path / "wrong.mcap"
    _wrong_type_recording(path, topic_key)
    argv = [SOFTARM] + [a.replace("{f}", str(path)) for a in command]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    name = contract.topic(topic_key).name
    assert f"topic {name} is recorded as 'geometry_msgs/msg/WrenchStamped'" in r.stderr
    assert f"not {contract.topic(topic_key).type}" in r.stderr


PROTOBUF = Schema(id=1, name=TIP.type, encoding="protobuf", data=b"\x0a\x0bnot a ros2msg definition")


@pytest.mark.parametrize(
    ("channel_encoding", "schema", "says"),
    [
        ("protobuf", PROTOBUF, "its messages are 'protobuf'"),
        ("protobuf", tip_schema(), "its messages are 'protobuf'"),  # bytes that would decode as CDR: refused
        ("protobuf", Schema(id=1, name="foxglove.PoseInFrame", encoding="protobuf", data=b"\x0a\x00"), "recorded as"),
        ("cdr", PROTOBUF, f"topic {TIP.name}"),
    ],
    ids=["protobuf-channel", "protobuf-channel-ros2msg-schema", "protobuf-type", "cdr-with-a-protobuf-schema"],
)
@pytest.mark.parametrize("command", ["plot", "info"])
def test_a_protobuf_channel_is_not_decoded_as_cdr(tmp_path, channel_encoding, schema, says, command):
    msgs = [tip_message(i) for i in range(5)]  # CDR bytes under the channel's encoding
    path = tmp_path / "proto.mcap"
    path.write_bytes(mcap_file([chunk_of(msgs)], channel_encoding=channel_encoding, schema=schema))
    argv = {
        "plot": ["plot", str(path), "--out", "fig.png"],
        "info": ["info", str(path)],
    }
    r = subprocess.run([SOFTARM, *argv[command]], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    if command == "info":  # info decodes nothing: it describes the file
        assert r.returncode == 0 and channel_encoding in r.stdout, r.stderr
        return
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert says in r.stderr, r.stderr

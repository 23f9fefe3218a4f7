"""Recordings without ROS processes: definitions, CDR, writer, reader, repair and info, checked against
independent implementations (the ROS wheels' own files and serializer, and the ``rosbags`` library)."""

from __future__ import annotations

import io
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import MessageIndex
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from softarm_ros import contract
from softarm_ros.bag import BagReader, BagWriter, info, repair
from softarm_ros.errors import BagWriteError, MessageDefinitionError
from softarm_ros.messages import QosProfile, decode, encode
from softarm_ros.messages import builders as M
from softarm_ros.messages.definitions import schema_text, type_hash, vendored_types
from softarm_ros.paths import msg_defs_path

SHARE = Path(sys.prefix) / "share"
DELIM = "=" * 80 + "\n"


def _sample(key: str, i: int) -> dict:
    """A message of contract topic ``key`` carrying the number ``i``."""
    t = contract.topic(key)
    ns = 1_000_000 * i + 7
    if key in ("tip_pose", "tip_estimate"):
        return M.pose_stamped(ns, "softarm_base", [0.001 * i, -0.002, 0.17], [0.0, 0.6, 0.0, 0.8])
    if key == "mocap_pose":
        return M.pose_stamped(ns, "mocap", [0.5 + 0.001 * i, 1.03, -0.3], [0.6, 0.0, 0.0, 0.8])
    if key in ("tip_twist", "tip_estimate_twist"):
        return M.twist_stamped(ns, "softarm_base", [i, 2.0, 3.0], [4.0, 5.0, -6.5])
    if key in ("tip_wrench", "disturbance"):
        return M.wrench_stamped(ns, "softarm_tip", [0.1, 0.2, i], [0.0, -1e-3, 2.5])
    if key == "backbone":
        pos = np.linspace([0, 0, 0], [0, 0, 0.17], 21) + i
        return M.pose_array(ns, "softarm_base", pos, [[0, 0, 0, 1]] * 21)
    if key in ("pressure_cmd", "pressure_measured"):
        return M.pressure_array([1000.0 * i, 2.5e4, 0.0])
    if key in ("twin_residual", "twin_parameters"):  # labelled Float64MultiArrays, as the controller state
        return M.controller_state({"t": 0.001 * i, "youngs_modulus": 3.5e5 + i, "tip_mass": 0.2})
    if key == "controller_state":
        return M.controller_state({"sigma": 0.25, "e1": -1e-4, "e2": float(i), "F_z": 3.0, "saturated": 0.0})
    if key == "setpoint":
        return M.setpoint(ns, "softarm_base", [0.01, 0.0, 0.16 + i * 1e-6], [0.0, 0.001, 0.0], [1e-3, 0, 0])
    if key == "clock":
        return M.clock(ns)
    if key == "diagnostics":
        return M.diagnostic_array(
            ns,
            [
                {
                    "name": "softarm/simulator",
                    "level": "warn",
                    "message": "held",
                    "values": {"iterations": i, "residual": 1.5e-11},
                }
            ],
        )
    if key == "estop":
        return M.estop(i % 2 == 1)
    if key == "markers":
        from softarm_ros.viz import Marker

        line = Marker(
            "backbone",
            0,
            4,
            scale=(0.002, 0.0, 0.0),
            color=(0.5, 0.25, 1.0, 1.0),
            points=np.linspace([0, 0, 0], [0, 0, 0.17], 21) + i,
            colors=np.full((21, 4), 0.5),
        )
        return M.marker_array(ns, "softarm_base", [Marker("", 0, 0, action=3), line])
    raise KeyError(t.type)


def test_vendored_definitions_equal_the_installed_ros_ones():
    types = vendored_types()
    contract_types = {t.type for t in contract.topics().values()}
    assert contract_types <= set(types)
    for full in types:
        pkg, _, name = full.split("/")
        installed = SHARE / pkg / "msg" / f"{name}.msg"
        assert installed.is_file(), f"ROS wheel for {pkg} not installed"
        vendored = msg_defs_path("definitions") / pkg / "msg" / f"{name}.msg"
        assert vendored.read_bytes() == installed.read_bytes(), full


def test_type_hashes_match_rosbags_rihs01():
    store = get_typestore(Stores.ROS2_KILTED)
    for full in vendored_types():
        assert type_hash(full) == store.hash_rihs01(full), full


def test_schema_text_is_concatenated_like_rosbag2():
    text = schema_text("geometry_msgs/msg/PoseStamped")
    parts = text.split("\n" + DELIM)
    assert parts[0] == (SHARE / "geometry_msgs/msg/PoseStamped.msg").read_text()
    # rosbag2's order: the field types of each definition sorted, depth first, each once
    headers = [p.splitlines()[0] for p in parts[1:]]
    assert headers == [
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point",
        "MSG: geometry_msgs/Quaternion",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    assert parts[4] == "MSG: std_msgs/Header\n" + (SHARE / "std_msgs/msg/Header.msg").read_text()
    with pytest.raises(MessageDefinitionError):
        schema_text("nonexistent_msgs/msg/Nothing")


@pytest.mark.parametrize("key", sorted(contract.topics()))
def test_encode_agrees_with_rclpy_serialization(key):
    from rclpy.serialization import deserialize_message, serialize_message

    from softarm_ros.nodes.common import message_class

    t = contract.topic(key)
    msg = _sample(key, 3)
    ros_msg = deserialize_message(encode(t.type, msg), message_class(t.type))
    # ours -> ROS message -> ROS's bytes -> our decode gives back exactly the dict we started from
    assert decode(t.type, serialize_message(ros_msg)) == msg


def test_encode_field_values_reach_rclpy():
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    p = deserialize_message(
        encode("std_msgs/msg/Float64MultiArray", M.pressure_array([1.0, 2.0, 3e4])), Float64MultiArray
    )
    assert list(p.data) == [1.0, 2.0, 3e4] and p.layout.dim[0].label == "chamber" and p.layout.dim[0].size == 3
    sp = deserialize_message(
        encode(
            "trajectory_msgs/msg/MultiDOFJointTrajectory",
            M.setpoint(1_500_000_000, "softarm_base", [0.01, 0.02, 0.16], [0.1, 0, 0]),
        ),
        MultiDOFJointTrajectory,
    )
    assert sp.header.stamp.sec == 1 and sp.header.stamp.nanosec == 500_000_000
    assert sp.points[0].transforms[0].translation.z == 0.16 and sp.points[0].velocities[0].linear.x == 0.1
    with pytest.raises(MessageDefinitionError):
        encode("std_msgs/msg/Float64MultiArray", {"data": "not numbers"})


def _write_all(path: Path, n: int, compression: str = "zstd") -> dict[str, int]:
    counts = {}
    with BagWriter(path, compression=compression) as w:
        w.add_metadata("softarm", {"scenario": "name: test\n", "package_version": "0.1.0"})
        for t in contract.topics().values():
            w.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
            counts[t.name] = 0
        for i in range(n):
            for key, t in contract.topics().items():
                w.write(t.name, encode(t.type, _sample(key, i)), 10**9 + i * 10**6 + 1, 10**9 + i * 10**6)
                counts[t.name] += 1
    return counts


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_written_file_is_read_by_rosbags(tmp_path, compression):
    path = tmp_path / "run.mcap"
    counts = _write_all(path, 50, compression)
    store = get_typestore(Stores.ROS2_KILTED)
    seen: dict[str, int] = {}
    with AnyReader([path], default_typestore=store) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {t.name: t.type for t in contract.topics().values()}
        for conn in reader.connections:
            (qos,) = conn.ext.offered_qos_profiles
            spec = contract.topic(next(k for k, t in contract.topics().items() if t.name == conn.topic)).qos
            assert qos.depth == spec.depth
            assert qos.reliability.name.lower() == spec.reliability
            assert qos.durability.name.lower() == spec.durability
        for conn, _ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            i = seen.get(conn.topic, 0)
            seen[conn.topic] = i + 1
            if conn.topic == contract.topic("tip_twist").name:
                assert msg.twist.linear.x == i and msg.twist.angular.z == -6.5
            if conn.topic == contract.topic("backbone").name:
                assert len(msg.poses) == 21 and msg.poses[-1].position.z == pytest.approx(0.17 + i)
            if conn.topic == contract.topic("diagnostics").name:
                assert msg.status[0].level == 1 and msg.status[0].values[0].value == str(i)
    assert seen == counts
    with BagReader(path) as ours:
        meta = yaml.safe_load(ours.metadata_dict("rosbag2")["serialized_metadata"])
        assert meta["version"] == 9 and meta["message_count"] == sum(counts.values())
        assert ours.profile == "ros2"
        assert {t.schema_encoding for t in ours.topics.values()} == {"ros2msg"}
        assert {t.serialization_format for t in ours.topics.values()} == {"cdr"}
        assert ours.topics[contract.topic("clock").name].type_hash == get_typestore(Stores.ROS2_KILTED).hash_rihs01(
            "rosgraph_msgs/msg/Clock"
        )
        first = ours._channels[1]
        spec = next(t for t in contract.topics().values() if t.name == first.topic).qos
        assert parse_qos(first.metadata["offered_qos_profiles"])[0].depth == spec.depth


def test_reader_reads_a_rosbags_written_bag(tmp_path):
    store = get_typestore(Stores.ROS2_KILTED)
    bag = tmp_path / "rosbags_bag"
    Pose = store.types["geometry_msgs/msg/PoseStamped"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    P, Q, Po = (store.types[f"geometry_msgs/msg/{n}"] for n in ("Point", "Quaternion", "Pose"))
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(contract.topic("tip_pose").name, "geometry_msgs/msg/PoseStamped", typestore=store)
        for i in range(20):
            m = Pose(Header(Time(i, 5), "softarm_base"), Po(P(i * 0.5, 0.0, 0.0), Q(0.0, 0.0, 0.0, 1.0)))
            w.write(conn, 10**9 * (i + 1), store.serialize_cdr(m, conn.msgtype))
    (file,) = bag.glob("*.mcap")
    with BagReader(file) as r:
        assert r.complete and r.message_count == 20
        assert r.topics[contract.topic("tip_pose").name].type == "geometry_msgs/msg/PoseStamped"
        xs = [d["pose"]["position"]["x"] for _, d in r.decoded()]
        assert xs == [i * 0.5 for i in range(20)]
        assert r.duration_ns == 19 * 10**9


def test_unfinished_file_is_read_up_to_the_last_flushed_chunk_and_repaired(tmp_path):
    path = tmp_path / "crash.mcap"
    t = contract.topic("tip_pose")
    sizes = []
    w = BagWriter(path, flush_interval=1e9)  # flush only when told
    w.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
    for batch in range(5):
        for i in range(100):
            k = batch * 100 + i
            w.write(t.name, encode(t.type, _sample("tip_pose", k)), 10**9 + k * 10**6)
        w.flush()
        sizes.append(path.stat().st_size)
    for i in range(50):  # an open chunk that never reaches the disk
        w.write(t.name, encode(t.type, _sample("tip_pose", 500 + i)), 2 * 10**9 + i)
    data = path.read_bytes()
    w.close()
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes(data[: sizes[3] + 17])  # a torn record after the 4th chunk
    with BagReader(crashed) as r:
        assert not r.complete and r.truncated_bytes == 17
        xs = [round(d["pose"]["position"]["x"] * 1000) for _, d in r.decoded()]
    assert xs == list(range(400))
    fixed = tmp_path / "fixed.mcap"
    report = repair(crashed, fixed)
    assert report.messages == 400 and not report.source_complete
    with AnyReader([fixed], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        assert sum(1 for _ in reader.messages()) == 400
        assert reader.connections[0].msgtype == t.type


def test_full_disk_raises_a_clear_error():
    with pytest.raises(BagWriteError, match="disk full"):
        BagWriter("/dev/full")


def test_unwritable_path_raises_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(BagWriteError, match="cannot write"):
        BagWriter(blocker / "x.mcap")  # a path under a regular file: refused for root too


def test_info_reports_duration_counts_rates_and_metadata(tmp_path):
    path = tmp_path / "run.mcap"
    counts = _write_all(path, 101)
    bag = info(path)
    assert bag.complete and bag.duration_s == pytest.approx(0.1)
    by_name = {t.name: t for t in bag.topics}
    assert {n: t.count for n, t in by_name.items()} == counts
    assert by_name[contract.topic("tip_pose").name].rate_hz == pytest.approx(1000.0)
    assert by_name[contract.topic("clock").name].qos.startswith("best_effort, keep_last(1)")
    assert dict(bag.metadata)["softarm"]["scenario"] == "name: test\n"


def test_info_into_a_closed_pipe_exits_quietly(tmp_path):
    """``softarm info FILE | head``: the reader goes away; no BrokenPipeError traceback (cli main())."""
    path = tmp_path / "run.mcap"
    _write_all(path, 11)
    softarm = str(Path(sys.executable).with_name("softarm"))
    proc = subprocess.Popen([softarm, "info", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before anything is written: every write gets EPIPE
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert proc.returncode == 1  # as Python's documentation on SIGPIPE advises


# ---- a damaged chunk (issue 11, point 4 and acceptance 6) ----
def flip_inside_chunk(path: Path, which: int, n_bytes: int = 20) -> tuple[int, int]:
    """Flip ``n_bytes`` bytes in the middle of chunk ``which`` (file order); return (chunk offset, its messages)."""
    with path.open("rb") as fh:
        summary = SeekingReader(fh).get_summary()
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[which]
    assert ci.compressed_size > 4 * n_bytes, "the chunk is too small to damage only its data"
    data = bytearray(path.read_bytes())
    # the chunk's data are its last compressed_size bytes; flip the middle of them
    start = ci.chunk_start_offset + ci.chunk_length - ci.compressed_size // 2 - n_bytes // 2
    for i in range(start, start + n_bytes):
        data[i] ^= 0xFF
    count = 0
    for offset in ci.message_index_offsets.values():  # the message index records after the chunk (intact)
        (length,) = struct.unpack_from("<Q", data, offset + 1)
        body = io.BytesIO(bytes(data[offset + 9 : offset + 9 + length]))
        count += len(MessageIndex.read(ReadDataStream(body)).records)
    path.write_bytes(bytes(data))
    return ci.chunk_start_offset, count


def damaged_recording(path: Path, batches: int = 5, per_batch: int = 200, which: int = 2) -> tuple[list[int], int]:
    """A tip-pose recording of ``batches`` chunks, chunk ``which`` damaged; return (intact log times, its offset)."""
    t = contract.topic("tip_pose")
    times: list[list[int]] = []
    with BagWriter(path, flush_interval=1e9) as w:
        w.add_topic(t.name, t.type, [QosProfile.from_spec(t.qos)])
        for b in range(batches):
            times.append([])
            for i in range(per_batch):
                k = b * per_batch + i
                stamp = 10**9 + k * 10**6
                w.write(t.name, encode(t.type, _sample("tip_pose", k)), stamp)
                times[-1].append(stamp)
            w.flush()
    offset, lost = flip_inside_chunk(path, which)
    assert lost == per_batch
    return [s for b, ts in enumerate(times) if b != which for s in ts], offset


@pytest.mark.parametrize("finished", [True, False])
def test_a_damaged_chunk_is_named_skipped_and_counted(tmp_path, finished):
    path = tmp_path / "flipped.mcap"
    intact, offset = damaged_recording(path)
    if not finished:  # the same damage in an unfinished file (no summary: read by scanning)
        with path.open("rb") as fh:
            end = SeekingReader(fh).get_summary().chunk_indexes[-1]
        path.write_bytes(path.read_bytes()[: end.chunk_start_offset + end.chunk_length + 300])
    with BagReader(path) as r:
        assert [c.offset for c in r.damaged_chunks] == [offset]
        assert r.damaged_chunks[0].index == 2
        assert r.lost_messages == 200 and r.damaged_chunks[0].lost == {contract.topic("tip_pose").name: 200}
        assert [m.log_time for m in r.messages()] == intact  # every message of every other chunk
        assert r.message_count == len(intact)
        assert "1 damaged chunk skipped" in r.damage_report() and "200 messages lost" in r.damage_report()
    bag = info(path)
    assert [c.offset for c in bag.damaged_chunks] == [offset] and bag.lost_messages == 200


def test_info_names_the_damaged_chunk_and_repair_keeps_every_intact_message(tmp_path):
    path = tmp_path / "flipped.mcap"
    intact, offset = damaged_recording(path)
    softarm = str(Path(sys.executable).parent / "softarm")
    out = subprocess.run([softarm, "info", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "DAMAGED: 1 of 5 chunks unreadable, 200 messages lost" in out.stdout
    assert f"#2 at byte {offset}" in out.stdout
    fixed = tmp_path / "fixed.mcap"
    rep = subprocess.run([softarm, "bag", "repair", str(path), str(fixed)], capture_output=True, text=True, timeout=60)
    assert rep.returncode == 0, rep.stderr
    assert "warning" in rep.stderr and "200 messages lost" in rep.stderr and len(rep.stderr.splitlines()) == 1
    with AnyReader([fixed], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:  # independent reader
        assert [ts for _, ts, _ in reader.messages()] == intact
    assert not info(fixed).damaged_chunks


def damaged_copy(src: Path, dst: Path, chunk_size: int = 32 * 1024) -> tuple[int, int, int]:
    """Copy a recording into small chunks and flip 20 bytes in the middle one; return (chunks, its offset, lost)."""
    repair(src, dst, chunk_size=chunk_size)
    with dst.open("rb") as fh:
        n = len(SeekingReader(fh).get_summary().chunk_indexes)
    assert n >= 3, "too few chunks to damage one in the middle"
    offset, lost = flip_inside_chunk(dst, n // 2)
    return n, offset, lost


def test_a_repaired_file_holds_one_rosbag2_metadata_record_with_the_new_counts(tmp_path):
    """Issue 27 item 8: the source's rosbag2 record is replaced, not copied beside the new one (read with mcap)."""
    src, fixed = tmp_path / "flipped.mcap", tmp_path / "fixed.mcap"
    intact, _ = damaged_recording(src)  # 1000 messages written, 200 of them in a damaged chunk
    report = repair(src, fixed)
    assert report.messages == len(intact) == 800
    with fixed.open("rb") as fh:
        records = [(m.name, dict(m.metadata)) for m in SeekingReader(fh).iter_metadata()]
    rosbag2 = [values for name, values in records if name == "rosbag2"]
    assert len(rosbag2) == 1, [name for name, _ in records]
    meta = yaml.safe_load(rosbag2[0]["serialized_metadata"])
    assert meta["message_count"] == 800 and meta["topics_with_message_count"][0]["message_count"] == 800

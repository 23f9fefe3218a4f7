"""The nodes' struct packers write the bytes of the generic CDR encoder (mcap_ros2's serializer), byte for byte.

The per-period messages of the graph (clock, tip pose/twist/wrench, disturbance echo, pressure command,
controller state) are packed with ``struct`` on the hot path (softarm_ros/messages/packers.py); the
reference is ``messages.encode`` of the ``messages.builders`` builders, and ``messages.decode`` reads the packed
bytes back.
"""

from __future__ import annotations

import numpy as np
import pytest

from softarm_ros.messages import builders as M
from softarm_ros.messages.cdr import decode, encode
from softarm_ros.messages.packers import (
    pack_clock,
    pack_labelled,
    pack_setpoint,
    pack_stamped,
    unpack_setpoint,
    unpack_stamped,
)

RNG = np.random.default_rng(7)
# frame_id lengths 0..9 cover every padding before the float64 fields
FRAMES = ["", "a", "ab", "abc", "base", "frame", "softarm", "softarm_", "softarm_b", "softarm_base", "softarm_tip"]
STAMPS = [0, 1, 999_999_999, 1_000_000_000, 12_345_678_901, 2**31 * 1_000_000_000 - 1]


@pytest.mark.parametrize("frame", FRAMES)
def test_stamped_messages_match_the_generic_encoder(frame):
    for ns in STAMPS:
        v = RNG.standard_normal(7)
        ref = encode("geometry_msgs/msg/PoseStamped", M.pose_stamped(ns, frame, v[:3], v[3:]))
        assert pack_stamped(ns, frame, v) == ref
        assert unpack_stamped(ref, 7) == (ns, frame, tuple(v))
        ref = encode("geometry_msgs/msg/TwistStamped", M.twist_stamped(ns, frame, v[:3], v[3:6]))
        assert pack_stamped(ns, frame, v[:6]) == ref
        ref = encode("geometry_msgs/msg/WrenchStamped", M.wrench_stamped(ns, frame, v[:3], v[3:6]))
        assert pack_stamped(ns, frame, v[:6]) == ref
        assert unpack_stamped(ref, 6) == (ns, frame, tuple(v[:6]))
        back = decode("geometry_msgs/msg/WrenchStamped", pack_stamped(ns, frame, v[:6]))
        assert back["header"]["frame_id"] == frame and back["wrench"]["torque"]["z"] == v[5]


def test_clock_matches_the_generic_encoder():
    for ns in STAMPS:
        assert pack_clock(ns) == encode("rosgraph_msgs/msg/Clock", M.clock(ns))
    with pytest.raises(ValueError):
        pack_clock(-1)


def test_pressure_and_controller_state_match_the_generic_encoder():
    p = RNG.uniform(0.0, 1e5, 3)
    assert pack_labelled([M.CHAMBER_LABEL], p, 3, 3) == encode("std_msgs/msg/Float64MultiArray", M.pressure_array(p))
    for n in (0, 1, 2, 5, 17):
        labels = ["e1_x", "sigma", "t", "moment_fraction", "z"][:n] + [f"v{i}" for i in range(max(0, n - 5))]
        values = dict(zip(labels, RNG.standard_normal(n)))
        ref = encode("std_msgs/msg/Float64MultiArray", M.controller_state(values))
        assert pack_labelled(list(values), list(values.values())) == ref
        assert M.labelled_values(decode("std_msgs/msg/Float64MultiArray", ref)) == values


@pytest.mark.parametrize("frame", FRAMES)
def test_setpoint_matches_the_generic_encoder(frame):
    for ns in STAMPS:
        r, v, a = RNG.standard_normal((3, 3))
        ref = encode("trajectory_msgs/msg/MultiDOFJointTrajectory", M.setpoint(ns, frame, r, v, a))
        assert pack_setpoint(ns, frame, r, v, a) == ref
        got = unpack_setpoint(ref)
        assert got[0] == ns and [list(x) for x in got[1:]] == [list(r), list(v), list(a)]


def test_setpoint_reader_takes_other_shapes_like_the_dict_reader():
    msg = M.setpoint(5, "softarm_base", [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0])
    msg["joint_names"] = ["tip", "other"]
    point = msg["points"][0]
    point["transforms"].append(
        {"translation": {"x": -1.0, "y": -2.0, "z": -3.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    )
    point["accelerations"] = []
    data = encode("trajectory_msgs/msg/MultiDOFJointTrajectory", msg)
    ns, r, v, a = unpack_setpoint(data)
    ref = M.setpoint_values(decode("trajectory_msgs/msg/MultiDOFJointTrajectory", data))
    assert ns == 5 and [list(r), list(v), list(a)] == [list(x) for x in ref]
    msg["points"] = []
    with pytest.raises(ValueError):
        unpack_setpoint(encode("trajectory_msgs/msg/MultiDOFJointTrajectory", msg))


@pytest.mark.parametrize("frame", FRAMES)
def test_pose_array_matches_the_generic_encoder(frame):
    """The backbone (PoseArray, N + 1 poses) packed directly: the bytes of messages.encode, for any frame padding."""
    from softarm_ros.messages.packers import pack_pose_array

    for n in (0, 1, 21):
        r = RNG.standard_normal((n, 3))
        q = RNG.standard_normal((n, 4)).tolist()
        for ns in STAMPS:
            ref = encode("geometry_msgs/msg/PoseArray", M.pose_array(ns, frame, r, q))
            assert pack_pose_array(ns, frame, r, q) == ref


@pytest.mark.parametrize("frame", ["", "a", "abc", "softarm_base"])
def test_diagnostic_array_matches_the_generic_encoder(frame):
    """The diagnostics (some 40 key/value strings a message) packed directly: the bytes of messages.encode."""
    from softarm_ros.messages.packers import pack_diagnostic_array

    for n_values in (0, 1, 3, 40):
        values = {f"k{'x' * (i % 5)}{i}": (RNG.standard_normal() if i % 2 else "t" * (i % 7)) for i in range(n_values)}
        statuses = [
            {
                "name": "softarm/simulator" + frame,
                "level": "warn",
                "message": "m" * n_values,
                "hardware_id": frame,
                "values": values,
            },
            {"name": "", "level": 2, "message": "", "hardware_id": "", "values": {}},
        ]
        for ns in STAMPS:
            msg = M.diagnostic_array(ns, statuses)
            assert pack_diagnostic_array(msg) == encode("diagnostic_msgs/msg/DiagnosticArray", msg)


def test_float64_array_data_is_read_as_the_generic_decoder_reads_it():
    """A pressure command or controller state read without the decoder's dicts: its data, for any layout."""
    from softarm_ros.messages.packers import unpack_float64_data

    for labels in ([], ["chamber"], ["a", "bb", "ccc", "dddd", "e"]):
        for n in (0, 1, 3, 17):
            values = RNG.standard_normal(n).tolist()
            msg = {
                "layout": {"dim": [{"label": lb, "size": n, "stride": n} for lb in labels], "data_offset": 0},
                "data": values,
            }
            data = encode("std_msgs/msg/Float64MultiArray", msg)
            assert unpack_float64_data(data) == tuple(decode("std_msgs/msg/Float64MultiArray", data)["data"])
    with pytest.raises(ValueError):
        unpack_float64_data(
            encode("std_msgs/msg/Float64MultiArray", {"layout": {"dim": [], "data_offset": 0}, "data": [1.0, 2.0]})[:-8]
        )

"""Recordings: rosbag2-compatible MCAP writing, reading, repair, inspection and replay timing (no ROS).

- :class:`BagWriter` / :class:`BagReader`: write and read MCAP files as ``ros2 bag record -s mcap`` does
  (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` messages, ``offered_qos_profiles``); unfinished files
  (after a crash) are read up to their last complete chunk.
- :func:`encode` / :func:`decode`: CDR bytes from and to plain dicts, using the vendored ``.msg`` files.
- :mod:`softarm_ros.bag.messages`: the one place that builds contract messages from library values;
  :mod:`softarm_ros.bag.packers`: the same bytes packed directly on the hot path (nodes, runner), and read back.
- :func:`repair`, :func:`info`; :mod:`softarm_ros.bag.timing`: replay scheduling.
"""

from __future__ import annotations

from .cdr import decode, encode
from .definitions import schema_text, type_hash
from .qos import QosProfile, dump_offered, parse_offered
from .reader import BagMessage, BagReader, TopicInfo
from .tools import BagInfo, format_info, info, repair
from .writer import BagWriter, run_metadata

__all__ = [
    "BagInfo",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "QosProfile",
    "TopicInfo",
    "decode",
    "dump_offered",
    "encode",
    "format_info",
    "info",
    "parse_offered",
    "repair",
    "run_metadata",
    "schema_text",
    "type_hash",
]

"""Recordings: rosbag2-compatible MCAP writing, reading, repair, inspection and replay timing (no ROS).

- :class:`BagWriter` / :class:`BagReader`: write and read MCAP files as ``ros2 bag record -s mcap`` does
  (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` messages, ``offered_qos_profiles``); unfinished files
  (after a crash) are read up to their last complete chunk.
- :func:`repair`, :func:`info`; :mod:`softarm_ros.bag.timing`: replay scheduling.

The messages themselves (CDR, definitions, builders, QoS) are :mod:`softarm_ros.messages`; errors are
:class:`~softarm_ros.errors.BagError` and its subclasses.
"""

from __future__ import annotations

from .reader import BagMessage, BagReader, TopicInfo
from .tools import BagInfo, format_info, info, repair
from .writer import BagWriter, run_metadata

__all__ = [
    "BagInfo",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "TopicInfo",
    "format_info",
    "info",
    "repair",
    "run_metadata",
]

"""The live wire format, without ROS: the bytes the nodes publish and the recordings hold.

- :func:`encode` / :func:`decode`: CDR bytes from and to plain dicts, using the vendored ``.msg`` files
  (:mod:`~softarm_ros.messages.definitions`: their texts, schema texts and type hashes).
- :mod:`softarm_ros.messages.builders`: the one place that builds contract messages from library values, and
  reads them back; :mod:`softarm_ros.messages.packers`: the same bytes packed directly on the hot path.
- :class:`QosProfile`: a QoS profile as rosbag2 writes it (:mod:`~softarm_ros.messages.qos`).

MCAP files (writing, reading, repair, replay timing) are :mod:`softarm_ros.bag`, which builds on this package.
"""

from __future__ import annotations

from .cdr import decode, encode
from .definitions import normalize_type, schema_text, type_hash
from .qos import QosProfile

__all__ = ["QosProfile", "decode", "encode", "normalize_type", "schema_text", "type_hash"]

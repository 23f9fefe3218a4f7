"""Keep DDS on loopback and give each run its own ROS domain (no ROS import).

Fast DDS discovers over multicast on every interface unless told otherwise, so everything this
package starts (tests, demo, bench, bringup) calls :func:`local_ros_env` first.
"""

from __future__ import annotations

import fcntl
import os
import random
from pathlib import Path

_LOCK_DIR = Path(os.environ.get("SOFTARM_LOCK_DIR", "/tmp/softarm_ros_domains"))
_held: list[object] = []  # open lock files, kept for the life of the process


def allocate_domain_id(lo: int = 1, hi: int = 100) -> int:
    """Return a ROS_DOMAIN_ID in [lo, hi] that no other live process of this package holds."""
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    ids = list(range(lo, hi + 1))
    random.shuffle(ids)
    for domain in ids:
        fh = open(_LOCK_DIR / f"{domain}.lock", "w")  # noqa: SIM115 - held until exit
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _held.append(fh)
        return domain
    raise RuntimeError(f"no free ROS domain id in [{lo}, {hi}]")


def local_ros_env(env: dict[str, str] | None = None, new_domain: bool = False) -> dict[str, str]:
    """Set loopback-only discovery and a domain id in ``env`` (default ``os.environ``) and return it."""
    target = os.environ if env is None else env
    target["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    target.pop("ROS_STATIC_PEERS", None)
    if new_domain or "SOFTARM_DOMAIN_LOCKED" not in target:
        target["ROS_DOMAIN_ID"] = str(allocate_domain_id())
        target["SOFTARM_DOMAIN_LOCKED"] = "1"
    return target  # type: ignore[return-value]

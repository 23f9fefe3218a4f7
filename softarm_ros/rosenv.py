"""Keep DDS on loopback and give each run its own ROS domain (no ROS import).

Fast DDS discovers over multicast on every interface unless told otherwise, so everything this
package starts (tests, demo, bench, bringup) calls :func:`local_ros_env` first.
"""

from __future__ import annotations

import fcntl
import os
import random
from collections.abc import MutableMapping
from pathlib import Path
from typing import TextIO, TypeVar, overload

from .errors import ConfigError

_LOCK_DIR = Path(os.environ.get("SOFTARM_LOCK_DIR", "/tmp/softarm_ros_domains"))
_held: dict[int, TextIO] = {}  # domain -> its open lock file, kept for the life of the process (or release_domain)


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
        _held[domain] = fh
        return domain
    raise RuntimeError(f"no free ROS domain id in [{lo}, {hi}]")


_Env = TypeVar("_Env", bound=MutableMapping[str, str])


@overload
def local_ros_env(env: None = None, new_domain: bool = False) -> MutableMapping[str, str]: ...
@overload
def local_ros_env(env: _Env, new_domain: bool = False) -> _Env: ...


def local_ros_env(env: MutableMapping[str, str] | None = None, new_domain: bool = False) -> MutableMapping[str, str]:
    """Set loopback-only discovery and a domain id in ``env`` (default ``os.environ``) and return it."""
    target = os.environ if env is None else env
    target["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    target.pop("ROS_STATIC_PEERS", None)
    if new_domain or "SOFTARM_DOMAIN_LOCKED" not in target:
        target["ROS_DOMAIN_ID"] = str(allocate_domain_id())
        target["SOFTARM_DOMAIN_LOCKED"] = "1"
    return target


def lock_domain(domain: int, timeout: float | None = None) -> bool:
    """Hold ``domain``'s lock file for the life of the process, so that no other process of this package draws it.

    ``timeout`` None: do not wait (return whether it was free); otherwise wait up to ``timeout`` s for it.
    """
    import time

    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    fh = open(_LOCK_DIR / f"{int(domain)}.lock", "w")  # noqa: SIM115 - held until exit
    deadline = None if timeout is None else time.monotonic() + timeout
    while True:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            if deadline is None or time.monotonic() > deadline:
                fh.close()
                return False
            time.sleep(0.1)
            continue
        _held[int(domain)] = fh
        return True


def release_domain(domain: int) -> None:
    """Give back a domain this process holds (a test's, once its processes are stopped); unknown ones are ignored."""
    fh = _held.pop(int(domain), None)
    if fh is not None:
        fh.close()


def user_ros_env(env: MutableMapping[str, str] | None = None) -> tuple[int, str]:
    """Loopback DDS on the user's domain when ``ROS_DOMAIN_ID`` is set, else on a private one; return (domain, how).

    What ``softarm bringup`` and ``softarm demo`` use (docs/graph.md, "Domains"): a user who set ``ROS_DOMAIN_ID``
    (an integer 0-232) sees the graph from their own tools on it; unset, a free domain is drawn and held
    (``how`` says which, for the line the command prints). ``SOFTARM_DOMAIN_LOCKED`` (set by this module
    for child processes and tests) means the domain was already chosen: it is kept.
    """
    target = os.environ if env is None else env
    given = target.get("ROS_DOMAIN_ID", "").strip()
    if given and "SOFTARM_DOMAIN_LOCKED" not in target:
        try:
            domain = int(given)
        except ValueError:
            raise ConfigError(f"ROS_DOMAIN_ID={given!r}: must be an integer in 0..232") from None
        if not 0 <= domain <= 232:
            raise ConfigError(f"ROS_DOMAIN_ID={domain}: must be in 0..232")
        lock_domain(domain)  # keep this package's other runs off it where we can (held elsewhere: the user chose it)
        target["ROS_DOMAIN_ID"] = str(domain)
        target["SOFTARM_DOMAIN_LOCKED"] = "1"
        how = "from ROS_DOMAIN_ID"
    elif "SOFTARM_DOMAIN_LOCKED" in target and given:
        how = "inherited"
    else:
        how = "private: ROS_DOMAIN_ID unset"
    local_ros_env(target)
    return int(target["ROS_DOMAIN_ID"]), how

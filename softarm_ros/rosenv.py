"""Keep DDS on loopback and give each run its own ROS domain (no ROS import).

Fast DDS discovers over multicast on every interface unless told otherwise, so everything this
package starts (tests, demo, bench, bringup) calls :func:`local_ros_env` first.

A domain is held through a lock file (``flock``) in a directory private to the user (docs/graph.md, "Domains"):
``$SOFTARM_LOCK_DIR``, else ``/tmp/softarm_ros_domains-<uid>`` (one place for every process of the user, whatever
its session's environment: ``XDG_RUNTIME_DIR`` is not set for all of them). The
directory is made 0700 and checked before each use (a directory, not a symlink, owned by the user, no access for
group or others); a lock file is opened with ``O_NOFOLLOW`` (created with ``O_EXCL``), never truncated, and must be
a regular file of the user's with one link: a symlink or a file planted at its path is refused, its target untouched.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone keeps discovery on loopback but lets Fast DDS bind its receiving
sockets on 0.0.0.0 (``ss -uanp`` beside a node: discovery and data ports on every interface). :func:`local_ros_env`
therefore also points ``FASTDDS_DEFAULT_PROFILES_FILE`` at a default participant profile (:data:`LOOPBACK_PROFILE`,
written to the private lock directory) whose only transports are UDPv4 whitelisted to 127.0.0.1 and shared memory,
unless the environment names a profile of its own (docs/graph.md, "Domains").
"""

from __future__ import annotations

import errno
import fcntl
import os
import random
import stat
import time
from collections.abc import MutableMapping
from pathlib import Path
from typing import TypeVar, overload

from .errors import ConfigError

__all__ = [
    "LOOPBACK_PROFILE",
    "DomainHeld",
    "allocate_domain_id",
    "local_ros_env",
    "lock_dir",
    "lock_domain",
    "release_domain",
    "user_ros_env",
]

_held: dict[int, int] = {}  # domain -> its open lock file descriptor, kept for the life of the process (or release)


class DomainHeld(ConfigError):
    """The ROS domain asked for is held by another run of this package (its lock file is locked)."""


def lock_dir() -> Path:
    """Return the user's private lock directory, made (0700) and checked; ConfigError (one line) when unsafe."""
    given = os.environ.get("SOFTARM_LOCK_DIR", "").strip()
    path = Path(given) if given else Path("/tmp") / f"softarm_ros_domains-{os.getuid()}"
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError as exc:
        raise ConfigError(f"domain lock directory {path}: cannot create it ({exc.strerror})") from None
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"domain lock directory {path}: not a directory (a symlink or a file): refused")
    if st.st_uid != os.getuid():
        raise ConfigError(f"domain lock directory {path}: owned by uid {st.st_uid}, not by this user: refused")
    if st.st_mode & 0o077:
        raise ConfigError(
            f"domain lock directory {path}: mode {stat.S_IMODE(st.st_mode):04o} lets others in (must be 0700): refused"
        )
    return path


def _open_lock(domain: int) -> int:
    """Open (create) ``domain``'s lock file without following a symlink or truncating; return its descriptor."""
    path = lock_dir() / f"{int(domain)}.lock"
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        try:
            fd = os.open(path, flags)
        except OSError as exc:
            why = "a symlink" if exc.errno == errno.ELOOP else exc.strerror
            raise ConfigError(f"domain lock file {path}: {why}: refused") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid() or st.st_nlink != 1:
        os.close(fd)
        raise ConfigError(f"domain lock file {path}: not a regular file of this user with one link: refused")
    return fd


def _try_lock(domain: int) -> bool:
    """Take ``domain``'s lock now if it is free (then held until :func:`release_domain` or exit)."""
    if int(domain) in _held:
        return True
    fd = _open_lock(domain)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _held[int(domain)] = fd
    return True


def allocate_domain_id(lo: int = 1, hi: int = 100) -> int:
    """Return a ROS_DOMAIN_ID in [lo, hi] that no other live process of this package holds."""
    ids = list(range(lo, hi + 1))
    random.shuffle(ids)
    for domain in ids:
        if _try_lock(domain):
            return domain
    raise RuntimeError(f"no free ROS domain id in [{lo}, {hi}]")


_Env = TypeVar("_Env", bound=MutableMapping[str, str])


@overload
def local_ros_env(env: None = None, new_domain: bool = False) -> MutableMapping[str, str]: ...
@overload
def local_ros_env(env: _Env, new_domain: bool = False) -> _Env: ...


def local_ros_env(env: MutableMapping[str, str] | None = None, new_domain: bool = False) -> MutableMapping[str, str]:
    """Set loopback-only discovery, the loopback transport profile and a domain id in ``env`` (default
    ``os.environ``) and return it."""
    target = os.environ if env is None else env
    target["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    target.pop("ROS_STATIC_PEERS", None)
    if not any(target.get(k) for k in _PROFILE_VARS):
        target["FASTDDS_DEFAULT_PROFILES_FILE"] = str(loopback_profile())
    if new_domain or "SOFTARM_DOMAIN_LOCKED" not in target:
        target["ROS_DOMAIN_ID"] = str(allocate_domain_id())
        target["SOFTARM_DOMAIN_LOCKED"] = "1"
    return target


# Fast DDS's default participant: UDPv4 on 127.0.0.1 only (its receiving sockets bound there, not on 0.0.0.0) and
# shared memory (what it uses between processes of one machine by default); no builtin transports besides.
LOOPBACK_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by softarm_ros.rosenv: DDS on loopback only (docs/graph.md, "Domains") -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>softarm_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>softarm_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="softarm_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>softarm_loopback_udp</transport_id>
          <transport_id>softarm_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""
_PROFILE_VARS = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")


def loopback_profile() -> Path:
    """Return the path of :data:`LOOPBACK_PROFILE` in the private lock directory, (re)written when it differs."""
    path = lock_dir() / "fastdds_loopback.xml"
    try:
        if path.read_text(encoding="utf-8") == LOOPBACK_PROFILE and not path.is_symlink():
            return path
    except OSError:
        pass
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(LOOPBACK_PROFILE)
    os.replace(tmp, path)  # atomic: a reader never sees half a profile
    return path


def lock_domain(domain: int, timeout: float | None = None) -> bool:
    """Hold ``domain``'s lock file for the life of the process, so that no other process of this package draws it.

    ``timeout`` None: do not wait (return whether it was free); otherwise wait up to ``timeout`` s for it.
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    while not _try_lock(domain):
        if deadline is None or time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def release_domain(domain: int) -> None:
    """Give back a domain this process holds (a test's, once its processes are stopped); unknown ones are ignored."""
    fd = _held.pop(int(domain), None)
    if fd is not None:
        os.close(fd)


def user_ros_env(env: MutableMapping[str, str] | None = None) -> tuple[int, str]:
    """Loopback DDS on the user's domain when ``ROS_DOMAIN_ID`` is set, else on a private one; return (domain, how).

    What ``softarm bringup`` and ``softarm demo`` use (docs/graph.md, "Domains"): a user who set ``ROS_DOMAIN_ID``
    (an integer 0-232) sees the graph from their own tools on it; unset, a free domain is drawn and held
    (``how`` says which, for the line the command prints). A domain another run of this package holds is refused
    (:class:`DomainHeld`, one line): two graphs on one domain would take each other's messages.
    ``SOFTARM_DOMAIN_LOCKED`` (set by this module for child processes and tests) means the domain was already
    chosen, and is held by the parent: it is kept.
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
        if not lock_domain(domain):
            raise DomainHeld(
                f"ROS_DOMAIN_ID={domain} is held by another softarm run (lock {lock_dir() / f'{domain}.lock'}): "
                "two graphs on one domain mix their messages; set another ROS_DOMAIN_ID, or unset it for a "
                "private one"
            )
        target["ROS_DOMAIN_ID"] = str(domain)
        target["SOFTARM_DOMAIN_LOCKED"] = "1"
        how = "from ROS_DOMAIN_ID"
    elif "SOFTARM_DOMAIN_LOCKED" in target and given:
        how = "inherited"
    else:
        how = "private: ROS_DOMAIN_ID unset"
    local_ros_env(target)
    return int(target["ROS_DOMAIN_ID"]), how

"""Everything that decides what reaches the pressure regulators (no ROS, no threads: testable on its own).

:class:`BridgeCore` sits between the command stream and a :class:`~softarm_ros.hil.transport.RegulatorLink`.
Commands go in through :meth:`BridgeCore.submit` (any thread); :meth:`BridgeCore.step` runs one device
cycle (the device thread). The rules, always on:

- the device is vented when the link opens (at start and on every reconnect), and commands are
  refused until that vent is acknowledged; :meth:`BridgeCore.shutdown` vents on every exit path;
- a command is rejected and counted, never sent, if it has the wrong length, a NaN, an inf, a
  negative value or a value above ``p_max`` (:func:`check_command`);
- what is sent is clamped to ``[0, min(p_max, device p_max)]`` and moves at most ``slew`` Pa/s (and at most
  ``slew * max_interval`` in one device cycle, however late the cycle);
- no valid command within ``watchdog`` seconds: vent (the next valid command resumes from zero);
- an emergency stop latches: vent, refuse every command until :meth:`BridgeCore.reset`;
- a link error or ``lost_after`` failed exchanges in a row: the link is closed, the measured
  pressures are stale, and it is reopened with exponential backoff;
- on opening, before the vent, the device's own link timeout is set to ``device_link_timeout`` where the
  link can (the line protocol's ``LINK``), so that a host that dies (SIGKILL, power loss) leaves a device that
  vents by itself; a device that does not know ``LINK`` is used as it is (counted, said in ``last_error``);
- :meth:`BridgeCore.hold` (a managed bridge, inactive) vents and stops applying: commands are checked and
  counted but not applied, the measured pressures keep flowing; :meth:`BridgeCore.apply` applies them again
  (from the vented state, under the slew limit).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from ..errors import ChecksumError, ConfigError, DeviceError, HilError, LinkError, LinkTimeout, ProtocolError
from ..sim.commands import REJECT_REASONS, check_command  # the simulator's rule and reasons: one check
from .protocol import DeviceInfo
from .settings import BridgeSettings, bridge_defaults
from .transport import Measurement, RegulatorLink

__all__ = [
    "REJECT_REASONS",
    "BridgeCore",
    "LinkState",
    "SafetyLimits",
    "StepReport",
    "Verdict",
    "check_command",
]


class LinkState(str, Enum):
    """Where the bridge stands with the device."""

    DISCONNECTED = "disconnected"  # no link; measured pressures stale; reconnecting with backoff
    VENTING = "venting"  # link open, vent sent but not yet acknowledged: commands refused
    VENTED = "vented"  # vented and acknowledged; waiting for a valid command
    ACTIVE = "active"  # following the commands (clamped, slew limited)
    WATCHDOG = "watchdog"  # vented because commands stopped; the next valid command resumes
    ESTOP = "estop"  # emergency stop latched: vented, commands refused until reset
    CLOSED = "closed"  # shut down (vented)


@dataclass(frozen=True)
class SafetyLimits:
    """The limits the bridge enforces (the bridge's own: :meth:`from_settings`).

    Built bare (a test, a library user), ``slew``, ``watchdog``, ``lost_after`` and the backoff take the package
    defaults of ``bridge.*``; ``p_max``, ``max_interval`` and ``device_link_timeout`` are a bare core's own (a wider
    range, a 150 Hz cycle, the device's link timeout left alone), which the tests of the core are written against.
    """

    p_max: float = 200e3  # Pa gauge, per chamber
    slew: float = field(default_factory=lambda: bridge_defaults().slew)  # Pa/s, per chamber
    # The slew step of one device cycle is slew * min(elapsed, max_interval): after a stalled cycle (a reply
    # timeout, a slow scheduler) the output still moves by at most one cycle's worth, never slew * stall.
    max_interval: float = 0.01  # s; from config: 1.5 / bridge.rate
    watchdog: float = field(default_factory=lambda: bridge_defaults().watchdog_timeout)  # s without a valid command
    channels: int = 3
    lost_after: int = field(default_factory=lambda: bridge_defaults().lost_after)  # failed exchanges: device lost
    backoff_min: float = field(default_factory=lambda: bridge_defaults().backoff_min)  # s, first reconnect delay
    backoff_max: float = field(default_factory=lambda: bridge_defaults().backoff_max)  # s, doubling up to this
    device_link_timeout: float = 0.0  # s, set on the device at open where the link can (0: leave the device's own)

    @classmethod
    def from_settings(cls, s: BridgeSettings) -> SafetyLimits:
        """Return the limits the bridge's settings set (one device cycle: ``max_interval`` = 1.5 / ``rate``).

        Parameters
        ----------
        s:
            The bridge's settings.

        Returns
        -------
        The limits; a ``device_link_timeout`` shorter than three cycles (but not 0) is a ConfigError.
        """
        rate, dlt = s.rate, s.device_link_timeout
        if 0.0 < dlt < 3.0 / rate:
            raise ConfigError(
                f"bridge.device_link_timeout = {dlt:g} s: must be 0 (off) or at least three bridge cycles "
                f"(3 / bridge.rate = {3.0 / rate:g} s), else the device vents between two requests"
            )
        return cls(
            device_link_timeout=dlt,
            p_max=s.p_max,
            slew=s.slew,
            max_interval=1.5 / rate,
            watchdog=s.watchdog_timeout,
            lost_after=s.lost_after,
            backoff_min=s.backoff_min,
            backoff_max=s.backoff_max,
        )


@dataclass(frozen=True)
class Verdict:
    """Whether a command was taken, and why not."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class StepReport:
    """What one device cycle did."""

    state: LinkState
    measured: tuple[float, ...] | None  # None while stale (no fresh reply this cycle)
    stale: bool
    sent: tuple[float, ...] | None  # the pressures sent with SET this cycle (None: VENT, GET or nothing)
    rtt: float | None = None
    error: str = ""


@dataclass
class _Counters:
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECT_REASONS, 0))
    refused_estop: int = 0
    refused_not_ready: int = 0
    ignored_inactive: int = 0  # valid commands counted, not applied, while held (a managed bridge, inactive)
    link_timeout_unsupported: int = 0  # opens at which the device refused LINK (it keeps its own timeout)
    watchdog_vents: int = 0
    estops: int = 0
    link_losses: int = 0
    reconnects: int = 0
    open_failures: int = 0
    failed_exchanges: int = 0


class BridgeCore:
    """The safety logic between a command stream and a regulator link (see the module docstring)."""

    def __init__(self, link: RegulatorLink, limits: SafetyLimits, clock: Callable[[], float] = time.monotonic):
        self.link = link
        self.limits = limits
        self.clock = clock
        self.counters = _Counters()
        self.device_info: DeviceInfo | None = None
        self.last_error = ""
        self._lock = threading.Lock()
        self._state = LinkState.DISCONNECTED
        self._target: np.ndarray | None = None  # last accepted command
        self._last_cmd = -math.inf
        self._output = np.zeros(limits.channels)  # what was last sent with SET (slew state)
        self._p_limit = float(limits.p_max)
        self._estop = False
        self._estop_reason = ""
        self._last_step: float | None = None
        self._next_attempt = -math.inf
        self._backoff = limits.backoff_min
        self._fails = 0
        self._was_connected = False
        self._measured: tuple[float, ...] | None = None
        self._measured_t = -math.inf
        self._vent_acked = False
        self._applying = True
        self.device_link_timeout_set: float | None = None  # s, what the device accepted at the last open
        self.rtts: deque[float] = deque(maxlen=2000)

    # ----- called from any thread -----
    @property
    def state(self) -> LinkState:
        """Return the current state."""
        return self._state

    @property
    def applying(self) -> bool:
        """Return whether valid commands are applied (False while held: inactive)."""
        return self._applying

    @property
    def estopped(self) -> bool:
        """Return whether the emergency stop is latched."""
        return self._estop

    def submit(self, values: Any, now: float | None = None) -> Verdict:
        """Offer a command (Pa, one per chamber); it is checked, counted and, if valid and allowed, taken."""
        now = self.clock() if now is None else now
        reason = check_command(values, self.limits.p_max, self.limits.channels)
        with self._lock:
            if reason:
                self.counters.rejected[reason] += 1
                return Verdict(False, reason)
            if self._estop:
                self.counters.refused_estop += 1
                return Verdict(False, "estop")
            if not self._applying:
                self.counters.ignored_inactive += 1
                return Verdict(False, "inactive")
            if self._state not in (LinkState.VENTED, LinkState.ACTIVE, LinkState.WATCHDOG):
                self.counters.refused_not_ready += 1
                return Verdict(False, f"not_ready ({self._state.value})")
            self._target = np.asarray(values, dtype=float).copy()
            self._last_cmd = now
            if self._state is not LinkState.ACTIVE:
                self._output[:] = 0.0  # resume from the vented state, under the slew limit
                self._state = LinkState.ACTIVE
            self.counters.accepted += 1
            return Verdict(True)

    def emergency_stop(self, reason: str = "emergency stop") -> None:
        """Latch the emergency stop: the next device cycle vents, commands are refused until reset."""
        with self._lock:
            if not self._estop:
                self.counters.estops += 1
            self._estop, self._estop_reason = True, reason
            self._target = None
            self._vent_acked = False
            if self._state not in (LinkState.DISCONNECTED, LinkState.CLOSED):
                self._state = LinkState.ESTOP

    def reset(self) -> Verdict:
        """Release the emergency stop; the device stays vented until a new valid command arrives."""
        with self._lock:
            if not self._estop:
                return Verdict(False, "no emergency stop latched")
            self._estop, self._estop_reason = False, ""
            self._target = None
            self._vent_acked = False
            if self._state is LinkState.ESTOP:
                self._state = LinkState.VENTING  # vent again and wait for it to be acknowledged
            return Verdict(True)

    def hold(self) -> None:
        """Stop applying commands and vent at the next device cycle (a managed bridge going inactive)."""
        with self._lock:
            self._applying = False
            self._target = None
            if self._state in (LinkState.ACTIVE, LinkState.WATCHDOG, LinkState.VENTED, LinkState.VENTING):
                self._vent_acked = False
                self._state = LinkState.VENTING  # vent again and wait for it to be acknowledged

    def apply(self) -> None:
        """Apply valid commands again (the device stays vented until the next one, which ramps up from zero)."""
        with self._lock:
            self._applying = True

    @property
    def vent_acknowledged(self) -> bool:
        """Return whether the link is open and the last vent asked for was acknowledged by the device."""
        return self._state in (LinkState.VENTED, LinkState.ESTOP, LinkState.WATCHDOG) and self._vent_acked

    # ----- the device thread -----
    def step(self, now: float | None = None) -> StepReport:
        """Run one device cycle: (re)connect, decide what to send, exchange, and account for failures."""
        now = self.clock() if now is None else now
        dt = 0.0 if self._last_step is None else max(0.0, now - self._last_step)
        self._last_step = now
        if self._state is LinkState.CLOSED:
            return StepReport(self._state, None, True, None)
        if self._state is LinkState.DISCONNECTED:
            return self._try_connect(now)
        with self._lock:
            state = self._state
            if self._estop:
                state = self._state = LinkState.ESTOP
            elif state is LinkState.ACTIVE and now - self._last_cmd > self.limits.watchdog:
                state = self._state = LinkState.WATCHDOG
                self._target = None
                self._vent_acked = False
                self.counters.watchdog_vents += 1
            sent = None
            if state is LinkState.ACTIVE:
                assert self._target is not None  # submit() sets it with ACTIVE; whatever clears it leaves ACTIVE
                step = self.limits.slew * min(dt, self.limits.max_interval)
                self._output += np.clip(self._target - self._output, -step, step)
                np.clip(self._output, 0.0, self._p_limit, out=self._output)
                sent = tuple(float(v) for v in self._output)
            vent = state in (LinkState.VENTING, LinkState.ESTOP, LinkState.WATCHDOG) and not self._vent_acked
        try:
            if sent is not None:
                m = self.link.set_pressures(sent)
            elif vent:
                m = self.link.vent()
            else:
                m = self.link.read()
        except LinkError as exc:  # LinkTimeout is a LinkError too
            if isinstance(exc, LinkTimeout):
                return self._failed(now, exc, sent)
            return self._lose(now, exc)
        except (ChecksumError, ProtocolError, DeviceError) as exc:
            return self._failed(now, exc, sent)
        return self._ok(now, m, sent, vent)

    def shutdown(self, attempts: int = 3) -> bool:
        """Vent (retrying a few times) and close the link; return whether a vent was acknowledged."""
        with self._lock:
            self._target = None
            self._state = LinkState.CLOSED
        acked = False
        for _ in range(attempts):
            try:
                if not self.link.is_open:
                    self.link.open()
                self.link.vent()
                acked = True
                break
            except HilError as exc:
                self.last_error = str(exc)
                time.sleep(0.02)
        self.link.close()
        return acked

    # ----- helpers -----
    def _try_connect(self, now: float) -> StepReport:
        if now < self._next_attempt:
            return StepReport(LinkState.DISCONNECTED, None, True, None, error=self.last_error)
        try:
            info = self.link.open()
            self._set_device_link_timeout()
            m = self.link.vent()
        except HilError as exc:
            self.link.close()
            self.counters.open_failures += 1
            self.last_error = str(exc)
            self._next_attempt = now + self._backoff
            self._backoff = min(self._backoff * 2.0, self.limits.backoff_max)
            return StepReport(LinkState.DISCONNECTED, None, True, None, error=self.last_error)
        self.device_info = info
        dev_max = float(getattr(info, "p_max", 0) or 0)
        self._p_limit = min(self.limits.p_max, dev_max) if dev_max > 0 else self.limits.p_max
        with self._lock:
            if self._was_connected:
                self.counters.reconnects += 1
            self._was_connected = True
            self._backoff = self.limits.backoff_min
            self._fails = 0
            self._output[:] = 0.0
            self._target = None
            self._vent_acked = True
            self._state = LinkState.ESTOP if self._estop else LinkState.VENTED
        self._record(m)
        return StepReport(self._state, m.pressures, False, None, m.rtt)

    def _set_device_link_timeout(self) -> None:
        """Set the device's own link timeout where the link can (called between open and the first vent)."""
        want = self.limits.device_link_timeout
        setter = getattr(self.link, "set_link_timeout", None)
        self.device_link_timeout_set = None
        if want <= 0 or setter is None:
            return
        try:
            setter(want)
        except DeviceError as exc:  # an older device without LINK: it keeps whatever timeout it has
            self.counters.link_timeout_unsupported += 1
            self.last_error = f"the device did not take its link timeout ({exc}); it keeps its own"
            return
        self.device_link_timeout_set = want

    def _ok(self, now: float, m: Measurement, sent: tuple[float, ...] | None, vent: bool) -> StepReport:
        self._fails = 0
        with self._lock:
            if vent:
                self._vent_acked = True
                if self._state is LinkState.VENTING:
                    self._state = LinkState.VENTED
        self._record(m)
        return StepReport(self._state, m.pressures, False, sent, m.rtt)

    def _record(self, m: Measurement) -> None:
        self._measured, self._measured_t = m.pressures, m.t
        self.rtts.append(m.rtt)

    def _failed(self, now: float, exc: Exception, sent: tuple[float, ...] | None) -> StepReport:
        self._fails += 1
        self.counters.failed_exchanges += 1
        self.last_error = str(exc)
        if self._fails >= self.limits.lost_after:
            return self._lose(now, exc)
        return StepReport(self._state, None, True, sent, error=str(exc))

    def _lose(self, now: float, exc: Exception) -> StepReport:
        self.link.close()
        self.last_error = str(exc)
        with self._lock:
            self.counters.link_losses += 1
            self._state = LinkState.DISCONNECTED
            self._target = None
            self._output[:] = 0.0
            self._vent_acked = False
            self._measured = None
        self._next_attempt = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.limits.backoff_max)
        return StepReport(LinkState.DISCONNECTED, None, True, None, error=str(exc))

    def rtt_percentiles(self) -> tuple[float, float]:
        """Return the round-trip time's median and 99th percentile (s) over recent exchanges (nan if none)."""
        if not self.rtts:
            return math.nan, math.nan
        arr = np.fromiter(self.rtts, dtype=float)
        return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))

    def snapshot(self) -> dict[str, Any]:
        """Return the link diagnostics (state, latency, error counts) as a flat dict."""
        p50, p99 = self.rtt_percentiles()
        lc = self.link.counters
        c = self.counters
        out: dict[str, Any] = {
            "state": self._state.value,
            "link": self.link.name,
            "estop": self._estop,
            "estop_reason": self._estop_reason,
            "measured_stale": self._state is LinkState.DISCONNECTED or self._measured is None,
            "rtt_p50_ms": p50 * 1e3,
            "rtt_p99_ms": p99 * 1e3,
            "exchanges": lc.exchanges,
            "timeouts": lc.timeouts,
            "checksum_errors": lc.checksum_errors,
            "protocol_errors": lc.protocol_errors,
            "device_errors": lc.device_errors,
            "stray_replies": lc.stray_replies,
            "failed_exchanges": c.failed_exchanges,
            "link_losses": c.link_losses,
            "reconnects": c.reconnects,
            "open_failures": c.open_failures,
            "accepted": c.accepted,
            "refused_estop": c.refused_estop,
            "refused_not_ready": c.refused_not_ready,
            "ignored_inactive": c.ignored_inactive,
            "applying": self._applying,
            "device_link_timeout_s": -1.0 if self.device_link_timeout_set is None else self.device_link_timeout_set,
            "link_timeout_unsupported": c.link_timeout_unsupported,
            "watchdog_vents": c.watchdog_vents,
            "estops": c.estops,
            "last_error": self.last_error,
        }
        for reason, n in c.rejected.items():
            out[f"rejected_{reason}"] = n
        out["rejected_total"] = sum(c.rejected.values())
        return out


def as_pressures(values: Sequence[float]) -> tuple[float, ...]:
    """Return ``values`` as a tuple of floats (helper for callers that hold numpy arrays)."""
    return tuple(float(v) for v in values)

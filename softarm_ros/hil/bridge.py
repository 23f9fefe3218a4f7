"""The device thread of the regulator bridge: runs :class:`~softarm_ros.hil.safety.BridgeCore` at the device rate.

No ROS here: the node (``softarm_ros/nodes/regulator_bridge.py``) feeds commands in and publishes what
``on_step`` hands it. Leaving the ``with`` block, :meth:`BridgeRunner.stop` or an exception in the
device thread all end in :meth:`BridgeCore.shutdown` (vent, close).

:class:`ManagedBridge` is the lifecycle of a managed (ROS 2 lifecycle) bridge, without ROS: unconfigured
(no link, nothing sent), configure (open, set the device's link timeout, vent; measured pressures flow,
commands are counted, not applied), activate (commands applied), deactivate (vent, stop applying), cleanup
(vent, close), error and shutdown (vent, close). The node maps its transition callbacks onto it (docs/hil.md).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from enum import Enum
from typing import Any

from .safety import BridgeCore, LinkState, SafetyLimits, StepReport, Verdict
from .settings import BridgeSettings
from .transport import RegulatorLink, link_from_settings

__all__ = ["LINK_STATUS", "BridgeRunner", "Lifecycle", "ManagedBridge", "applies_commands"]

LINK_STATUS = ": regulator link"  # the end of the name of a bridge's diagnostic status ("<node name>: regulator link")


def applies_commands(status: Mapping[str, Any]) -> bool | None:
    """Whether a decoded ``diagnostic_msgs/DiagnosticStatus`` of a regulator bridge says it applies the
    controller's commands: its link state (value ``state``) is ``active`` (following a command it took) or
    ``watchdog`` (it followed one, then the commands paused; the next resumes): commands reach it. Vented (none taken
    since it vented), venting, estop, disconnected, closed: not. None: not a bridge's status."""
    if not str(status.get("name", "")).endswith(LINK_STATUS):
        return None
    values = {kv.get("key"): kv.get("value") for kv in status.get("values", ())}
    return values.get("state") in (LinkState.ACTIVE.value, LinkState.WATCHDOG.value)


class BridgeRunner:
    """Run a bridge core in its own thread at ``rate_hz``; vents when stopped, whatever the reason."""

    def __init__(
        self,
        core: BridgeCore,
        rate_hz: float,
        on_step: Callable[[StepReport], None] | None = None,
    ) -> None:
        self.core = core
        self.period = 1.0 / float(rate_hz)
        self.on_step = on_step
        self.error: BaseException | None = None
        self.vented_on_stop: bool | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._shutdown_lock = threading.Lock()

    @classmethod
    def from_settings(
        cls,
        s: BridgeSettings,
        on_step: Callable[[StepReport], None] | None = None,
        link: RegulatorLink | None = None,
    ) -> BridgeRunner:
        """Build the link, the limits and the runner from the bridge's settings (opens nothing).

        Parameters
        ----------
        s:
            The bridge's settings.
        on_step:
            Called with each device cycle's report (from the device thread).
        link:
            The link to use instead of the one the settings describe (tests).

        Returns
        -------
        The runner, not started.
        """
        link = link_from_settings(s) if link is None else link
        return cls(BridgeCore(link, SafetyLimits.from_settings(s)), s.rate, on_step)

    def __enter__(self) -> BridgeRunner:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Start the device thread (it connects and vents first)."""
        self._thread = threading.Thread(target=self._run, name="regulator-bridge", daemon=True)
        self._thread.start()

    def submit(self, values: Any) -> Verdict:
        """Offer a command to the core."""
        return self.core.submit(values)

    def emergency_stop(self, reason: str = "emergency stop") -> None:
        """Latch the emergency stop and wake the device thread so that it vents now."""
        self.core.emergency_stop(reason)
        self._wake.set()

    def reset(self) -> Verdict:
        """Release the emergency stop."""
        verdict = self.core.reset()
        self._wake.set()
        return verdict

    def wake(self) -> None:
        """Run the next device cycle now (after a change that must reach the device without waiting a period)."""
        self._wake.set()

    @property
    def alive(self) -> bool:
        """Return whether the device thread is running."""
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the device thread, vent and close; return whether the vent was acknowledged."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return self._shutdown()

    def _shutdown(self) -> bool:
        with self._shutdown_lock:
            if self.vented_on_stop is None:
                self.vented_on_stop = self.core.shutdown()
            return self.vented_on_stop

    def _run(self) -> None:
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                report = self.core.step()
                if self.on_step is not None:
                    self.on_step(report)
                next_t += self.period
                now = time.monotonic()
                if next_t < now - self.period:
                    next_t = now  # fell behind (a slow reply): do not try to catch up in a burst
                if self._wake.wait(max(0.0, next_t - now)):
                    self._wake.clear()
        except BaseException as exc:  # noqa: BLE001 - any failure here must still vent
            self.error = exc
        finally:
            if self._stop.is_set() or self.error is not None:
                self._shutdown()


class Lifecycle(str, Enum):
    """The primary states of a managed bridge (those of a ROS 2 lifecycle node)."""

    UNCONFIGURED = "unconfigured"  # no link; nothing is sent
    INACTIVE = "inactive"  # link open, device vented, measured pressures flowing; commands counted, not applied
    ACTIVE = "active"  # commands applied (watchdog, clamp, slew)
    FINALIZED = "finalized"  # shut down (vented, closed)


class ManagedBridge:
    """A bridge with a lifecycle (see the module docstring); every transition that leaves ACTIVE vents first.

    ``runner_factory`` builds a fresh :class:`BridgeRunner` at each configure (tests inject the link through it).
    Each transition returns ``""`` on success or why it failed (the state is then unchanged, except that a failed
    configure leaves no link open).
    """

    def __init__(
        self, runner_factory: Callable[[], BridgeRunner], open_timeout: float = 5.0, vent_timeout: float = 1.0
    ) -> None:
        self.runner_factory = runner_factory
        self.open_timeout, self.vent_timeout = float(open_timeout), float(vent_timeout)
        self.state = Lifecycle.UNCONFIGURED
        self.runner: BridgeRunner | None = None
        self.ignored_unconfigured = 0  # commands that arrived with no link at all
        self.failure_vented: bool | None = None  # a failed configure: whether its vent was acknowledged (None: none)
        self._lock = threading.Lock()

    @property
    def core(self) -> BridgeCore | None:
        """Return the safety core of the current link (None while unconfigured)."""
        return None if self.runner is None else self.runner.core

    def submit(self, values: Any) -> Verdict:
        """Offer a command: checked and counted in every state, applied only while ACTIVE."""
        runner = self.runner
        if runner is None:
            with self._lock:
                self.ignored_unconfigured += 1
            return Verdict(False, f"not configured ({self.state.value})")
        return runner.submit(values)

    def configure(self) -> str:
        """Open the link (device link timeout, vent) and hold: measured pressures flow, commands are not applied."""
        if self.state is not Lifecycle.UNCONFIGURED:
            return f"configure from {self.state.value}"
        runner = self.runner_factory()
        runner.core.hold()  # inactive from the first cycle: nothing but ID, LINK, VENT and GET reaches the device
        runner.start()
        deadline = time.monotonic() + self.open_timeout
        while not runner.core.vent_acknowledged:
            if time.monotonic() > deadline or runner.error is not None:
                why = runner.error or runner.core.last_error or "no answer"
                self.failure_vented = runner.stop()
                return f"the device did not answer and vent within {self.open_timeout:g} s: {why}"
            time.sleep(0.005)
        self.runner = runner
        self.state = Lifecycle.INACTIVE
        return ""

    def activate(self) -> str:
        """Apply valid commands (the device stays vented until the first one, which ramps up from zero)."""
        if self.state is not Lifecycle.INACTIVE or self.runner is None:
            return f"activate from {self.state.value}"
        self.runner.core.apply()
        self.state = Lifecycle.ACTIVE
        return ""

    def deactivate(self) -> str:
        """Stop applying commands and vent now; wait (up to ``vent_timeout``) for the device to acknowledge it."""
        if self.state is not Lifecycle.ACTIVE or self.runner is None:
            return f"deactivate from {self.state.value}"
        self.runner.core.hold()
        self.runner.wake()
        self.state = Lifecycle.INACTIVE
        deadline = time.monotonic() + self.vent_timeout
        while not self.runner.core.vent_acknowledged and time.monotonic() < deadline:
            time.sleep(0.002)
        return ""  # a lost link cannot vent: the device's own link timeout does (the diagnostics say "disconnected")

    def cleanup(self) -> str:
        """Vent and close the link (from INACTIVE)."""
        if self.state is not Lifecycle.INACTIVE:
            return f"cleanup from {self.state.value}"
        self._close()
        self.state = Lifecycle.UNCONFIGURED
        return ""

    def error(self) -> str:
        """Error processing, from any state: vent, close, back to UNCONFIGURED."""
        self._close()
        self.state = Lifecycle.UNCONFIGURED
        return ""

    def shutdown(self) -> bool:
        """Vent and close (any state) and finish; return whether a vent was acknowledged (True if no link)."""
        vented = self._close()
        self.state = Lifecycle.FINALIZED
        return vented

    def _close(self) -> bool:
        runner, self.runner = self.runner, None
        if runner is None:
            return True
        runner.core.hold()
        return runner.stop()

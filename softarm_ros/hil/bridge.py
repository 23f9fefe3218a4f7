"""The device thread of the regulator bridge: runs :class:`~softarm_ros.hil.safety.BridgeCore` at the device rate.

No ROS here: the node (``softarm_ros/nodes/regulator_bridge.py``) feeds commands in and publishes what
``on_step`` hands it. Leaving the ``with`` block, :meth:`BridgeRunner.stop` or an exception in the
device thread all end in :meth:`BridgeCore.shutdown` (vent, close).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from .safety import BridgeCore, SafetyLimits, StepReport, Verdict
from .transport import RegulatorLink, link_from_config

__all__ = ["BridgeRunner", "limits_from_config"]


def limits_from_config(params: dict[str, Any]) -> SafetyLimits:
    """Return the safety limits the ``bridge.*`` parameters set."""
    return SafetyLimits(
        p_max=float(params["bridge.p_max"]),
        slew=float(params["bridge.slew"]),
        max_interval=1.5 / float(params["bridge.rate"]),
        watchdog=float(params["bridge.watchdog_timeout"]),
        lost_after=int(params["bridge.lost_after"]),
        backoff_min=float(params["bridge.backoff_min"]),
        backoff_max=float(params["bridge.backoff_max"]),
    )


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
    def from_config(
        cls, params: dict[str, Any], on_step: Callable[[StepReport], None] | None = None,
        link: RegulatorLink | None = None,
    ) -> BridgeRunner:
        """Build the link, limits and runner from the ``bridge.*`` parameters."""
        link = link_from_config(params) if link is None else link
        return cls(BridgeCore(link, limits_from_config(params)), float(params["bridge.rate"]), on_step)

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

"""The regulator bridge node: pressure commands in, regulators driven safely, measured pressures out.

A managed (lifecycle) node, a thin wrapper over :mod:`softarm_ros.hil` (the lifecycle is
:class:`~softarm_ros.hil.bridge.ManagedBridge`, every safety rule lives in ``hil/safety.py``), with the standard
``~/get_state`` and ``~/change_state`` services (``ros2 lifecycle set /regulator_bridge configure``):

- unconfigured at start (no link, nothing sent) unless ``bridge.autostart`` says ``inactive`` or ``active``
  (bringup and the launch file: ``active``); configure opens the link, sets the device's link timeout, vents
  and publishes the measured pressures (inactive: commands are checked and counted, not applied); activate
  applies them; deactivate vents and stops applying; cleanup vents and closes the link; an error in any
  transition vents, closes and returns to unconfigured; shutdown vents and closes;

- subscribes to ``pressure_cmd``; each command is checked and, if acceptable, followed (clamped,
  slew limited) by the device thread, which runs at ``bridge.rate`` over the configured transport;
- publishes ``pressure_measured`` (layout ``chamber``) once per successful device cycle (nothing while
  the device is lost: the diagnostics then say the measurements are stale), and ``/diagnostics``
  (state, round-trip latency, error and rejection counts) at ``bridge.diagnostics_rate`` and within 50 ms of a
  change of the link state (``active``, then ``watchdog``: commands reach it, what a simulator on ``pressure_measured``
  waits for);
- emergency stop: the ``~/emergency_stop`` service (``std_srvs/Trigger``) or ``True`` on the latched
  ``estop`` topic vents and refuses commands until ``~/reset`` (refused while the topic still says True);
- vents at start, on SIGINT/SIGTERM, and when anything in the node fails.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_srvs.srv import Trigger

from .. import config
from ..errors import HilError
from ..hil import LINK_STATUS, BridgeRunner, BridgeSettings, Lifecycle, LinkState, ManagedBridge, StepReport
from ..messages import builders as M
from ..messages.packers import decode_topic, encode_topic
from . import common, parameters

BRIDGE_KEYS = [k for k in config.SPECS if k.startswith("bridge.")]

_LEVELS = {
    LinkState.ACTIVE: "ok",
    LinkState.VENTED: "ok",
    LinkState.VENTING: "warn",
    LinkState.WATCHDOG: "warn",
    LinkState.ESTOP: "error",
    LinkState.DISCONNECTED: "stale",
    LinkState.CLOSED: "warn",
}


_AUTOSTART = {"unconfigured": (), "inactive": ("configure",), "active": ("configure", "activate")}


class RegulatorBridgeNode(LifecycleNode):
    """Drives the pressure regulators through the safety core and reports on the link (a managed node)."""

    def __init__(self) -> None:
        super().__init__("regulator_bridge")
        self.params = parameters.Parameters(self, BRIDGE_KEYS, read_only=BRIDGE_KEYS)
        # every bridge parameter is read-only: the settings are built once, and checked now by building the runner
        # (the link and the limits; nothing is opened)
        self.settings = s = config.settings(BridgeSettings, self.params.values)
        BridgeRunner.from_settings(s)
        self._pub_measured = common.create_publisher(self, "pressure_measured")
        self._pub_diag = common.create_publisher(self, "diagnostics")
        self._estop_asserted = False
        self._last_state: LinkState | None = None
        self._diag_due = False  # the link state changed: publish the diagnostics now, not at the next period
        self._state_lock = threading.Lock()
        self._failures: list[str] = []  # failed lifecycle transitions, "name: why" (diagnostics, final status)
        self._losses: list[tuple[float, str]] = []  # (monotonic s, error) each time the link was lost
        self._watchdog_times: list[float] = []  # wall time (time.time) of each vent by the command watchdog
        self._watchdog_seen = 0
        self._t0 = time.monotonic()
        self._fatal: tuple[float, str] | None = None  # autostart failed: (when, why); the node exits after a grace
        self.bridge = ManagedBridge(lambda: BridgeRunner.from_settings(self.settings, on_step=self._on_step))
        self.create_subscription_cmd = common.create_subscription(self, "pressure_cmd", self._on_command, raw=True)
        self._sub_estop = common.create_subscription(self, "estop", self._on_estop)
        self.create_service(Trigger, "~/emergency_stop", self._srv_estop)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_timer(1.0 / s.diagnostics_rate, self._publish_diagnostics)
        self.create_timer(0.05, self._check_runner)
        common.raise_priority(self, s.priority)
        self.get_logger().info(f"unconfigured (bridge.autostart: {s.autostart})")
        for step in _AUTOSTART[s.autostart]:
            if getattr(self, f"trigger_{step}")() != TransitionCallbackReturn.SUCCESS:
                self._autostart_failed(step)
                break

    def _autostart_failed(self, step: str) -> None:
        """An autostart transition failed: say on /diagnostics (ERROR, for FATAL_GRACE s) what happened, then exit."""
        failed_vent = self.bridge.failure_vented  # a configure whose device never answered: None or False
        vented = self.bridge.shutdown()  # nothing left open (True: no link was open)
        if step == "configure" and not failed_vent:
            what = (
                f"no regulator answered on {self.settings.port} and no vent was acknowledged: the regulators' "
                "pressures are unknown (vent them by hand if they may be pressurised)"
            )
        else:
            what = "the regulators are vented" if vented else "the vent was not acknowledged"
        why = f"bridge.autostart = {self.settings.autostart}: {step} failed ({self._why or 'see the log'}); {what}"
        self._fatal = (time.monotonic(), why)
        self._publish_diagnostics()

    # ----- lifecycle transitions (ManagedBridge does the work) -----
    _why = ""

    def _transition(self, name: str, ok_text: str) -> TransitionCallbackReturn:
        try:
            why = getattr(self.bridge, name)()
        except Exception as exc:  # noqa: BLE001 - any failure of a transition goes to the error path (vents)
            self._why = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"{name} failed: {self._why}")
            self._failed(name)
            return TransitionCallbackReturn.ERROR
        if why:
            self._why = why
            self.get_logger().error(f"{name} failed: {why}")
            self._failed(name)
            return TransitionCallbackReturn.FAILURE
        self._failed_now = False
        self.get_logger().info(ok_text)
        return TransitionCallbackReturn.SUCCESS

    def _failed(self, name: str) -> None:
        """Count a failed transition; /diagnostics says it now (ERROR until a later transition succeeds)."""
        self._failures.append(f"{name}: {self._why}")
        self._failed_now = True
        self._diag_due = True

    _failed_now = False  # the newest transition failed (cleared by a successful one)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open the link, set the device's link timeout, vent; measured pressures flow, commands are not applied."""
        s = self.settings
        ret = self._transition("configure", "configured (inactive): link open, vented, commands counted, not applied")
        if ret == TransitionCallbackReturn.SUCCESS:
            core = self.bridge.core
            assert core is not None  # configured: the link's runner exists
            dlt = core.device_link_timeout_set
            self.get_logger().info(
                f"regulators on {core.link.name}: p_max {s.p_max:g} Pa (device "
                f"{getattr(core.device_info, 'p_max', 0):g} Pa), slew {s.slew:g} Pa/s, watchdog "
                f"{s.watchdog_timeout:g} s, {s.rate:g} Hz, device link timeout "
                + (f"{dlt:g} s" if dlt is not None else "not set (the device keeps its own)")
            )
        return ret

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Apply commands (watchdog, clamp, slew)."""
        return self._transition("activate", "active: applying pressure commands")

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Vent and stop applying commands."""
        return self._transition("deactivate", "inactive: vented, commands counted, not applied")

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Vent and close the link."""
        return self._transition("cleanup", "unconfigured: vented, link closed")

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Vent and close the link."""
        try:
            vented = self.bridge.shutdown()
        except Exception as exc:  # noqa: BLE001 - the error path vents again
            self._why = f"{type(exc).__name__}: {exc}"
            self.get_logger().error(f"shutdown failed: {self._why}")
            return TransitionCallbackReturn.ERROR
        self.get_logger().info(f"finalized: link closed (vent acknowledged: {vented})")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Error processing from any state: vent, close, back to unconfigured."""
        return self._transition("error", "error processed: vented, link closed, unconfigured")

    # ----- callbacks -----
    def _on_command(self, data: bytes) -> None:
        try:
            values = decode_topic("pressure_cmd", data)["data"]
        except Exception:  # noqa: BLE001 - an undecodable message is a malformed command
            values = None
        self.bridge.submit(values)

    def _on_estop(self, msg: Any) -> None:
        self._estop_asserted = bool(msg.data)
        if self._estop_asserted:
            self.get_logger().error("emergency stop asserted on the estop topic: venting")
            self._estop("estop topic")

    def _srv_estop(self, _request: Any, response: Any) -> Any:
        self.get_logger().error("emergency stop requested by service: venting")
        self._estop("service")
        response.success, response.message = True, "emergency stop latched; regulators venting"
        return response

    def _srv_reset(self, _request: Any, response: Any) -> Any:
        if self._estop_asserted:
            response.success, response.message = False, "the estop topic still asserts the emergency stop"
            return response
        runner = self.bridge.runner
        verdict = runner.reset() if runner is not None else None
        if verdict is None:
            response.success, response.message = False, f"no link ({self.bridge.state.value})"
            return response
        response.success = verdict.accepted
        response.message = "emergency stop released; vented until a new command" if verdict.accepted else verdict.reason
        if verdict.accepted:
            self.get_logger().warning("emergency stop reset")
        return response

    def _estop(self, reason: str) -> None:
        runner = self.bridge.runner
        if runner is not None:  # unconfigured: no link, nothing to vent (configure vents first anyway)
            runner.emergency_stop(reason)

    def _on_step(self, report: StepReport) -> None:
        """Device thread: publish fresh measurements, log state changes."""
        if report.measured is not None and not report.stale:
            self._pub_measured.publish(encode_topic("pressure_measured", M.pressure_array(report.measured)))
        with self._state_lock:
            changed = report.state is not self._last_state
            self._last_state = report.state
            if changed and report.state is LinkState.DISCONNECTED and self.bridge.state is not Lifecycle.UNCONFIGURED:
                self._losses.append((time.monotonic(), str(report.error or "")))
            core = self.bridge.core
            vents = core.counters.watchdog_vents if core is not None else self._watchdog_seen
            if vents > self._watchdog_seen:
                self._watchdog_times.extend([time.time()] * (vents - self._watchdog_seen))
                self._watchdog_seen = vents
        if changed:
            self._diag_due = True  # published by the next _check_runner: a simulator on pressure_measured waits for it
            text = f"link {report.state.value}" + (f" ({report.error})" if report.error else "")
            if _LEVELS[report.state] == "ok":
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)

    def _status(self) -> dict[str, Any]:
        life = self.bridge.state
        core = self.bridge.core
        name = f"{self.get_name()}{LINK_STATUS}"
        if core is None:
            values = {
                "lifecycle": life.value,
                "state": "closed",
                "ignored_unconfigured": self.bridge.ignored_unconfigured,
                "failed_transitions": len(self._failures),
                "last_failure": self._failures[-1] if self._failures else "",
            }
            if self._fatal is not None or self._failed_now:
                why = self._fatal[1] if self._fatal is not None else f"{self._failures[-1]}; link closed"
                return {"name": name, "level": "error", "message": why, "hardware_id": "", "values": values}
            return {
                "name": name,
                "level": "ok" if life is Lifecycle.UNCONFIGURED else "warn",
                "message": f"{life.value}: link closed",
                "hardware_id": "",
                "values": values,
            }
        snap = {
            "lifecycle": life.value,
            **core.snapshot(),
            "ignored_unconfigured": self.bridge.ignored_unconfigured,
            "failed_transitions": len(self._failures),
            "last_failure": self._failures[-1] if self._failures else "",
        }
        state = core.state
        message = f"{life.value}, {state.value}"
        if snap["measured_stale"]:
            message += ": measured pressures stale"
        return {"name": name, "level": _LEVELS[state], "message": message, "hardware_id": snap["link"], "values": snap}

    def _publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().nanoseconds
        self._pub_diag.publish(encode_topic("diagnostics", M.diagnostic_array(stamp, [self._status()])))

    def _check_runner(self) -> None:
        if self._fatal is not None:
            since, why = self._fatal
            self._publish_diagnostics()  # the ERROR status, while subscribers may still be matching
            if time.monotonic() - since >= FATAL_GRACE:
                raise HilError(why)
            return
        if self._diag_due:
            self._diag_due = False
            self._publish_diagnostics()
        runner = self.bridge.runner
        if runner is not None and runner.error is not None:
            raise HilError(f"the device thread failed (regulators vented): {runner.error!r}")

    def close(self) -> None:
        """Vent and close the link (called on every shutdown path by ``common.run``); write the final status."""
        core = self.bridge.core
        vented = self.bridge.shutdown()
        self._write_status(core.snapshot() if core is not None else None, vented)
        if core is None:
            print(
                f"[regulator_bridge] shutdown: no link open (ignored_unconfigured={self.bridge.ignored_unconfigured})",
                flush=True,
            )
            return
        snap = core.snapshot()
        print(
            f"[regulator_bridge] shutdown: vented={vented} exchanges={snap['exchanges']} "
            f"rejected={snap['rejected_total']} ignored_inactive={snap['ignored_inactive']} "
            f"rtt_p99_ms={snap['rtt_p99_ms']:.3f}",
            flush=True,
        )

    def final_status(self, snap: dict[str, Any] | None, vented: bool) -> dict[str, Any]:
        """Return the bridge's final status (``bridge.status_file``): link losses, vents, failed transitions."""
        losses = [{"t_wall": round(t - self._t0, 3), "error": e} for t, e in self._losses]
        snap = snap or {}
        had_link = bool(snap)
        problems = []
        if losses:
            problems.append(
                f"regulator link lost {len(losses)} times (first {losses[0]['t_wall']:.3g} s after start: "
                f"{losses[0]['error'] or 'no answer'})"
            )
        if self._failures:
            problems.append(f"{len(self._failures)} failed transitions ({self._failures[-1]})")
        if had_link and not vented:
            problems.append("its final vent was not acknowledged (the device's own link timeout must vent it)")
        return {
            "node": "regulator_bridge",
            "level": "warn" if problems else "ok",
            "message": "; ".join(problems) if problems else "link kept to the end, vented at shutdown",
            "link_losses": losses,
            "reconnects": int(snap.get("reconnects", 0)),
            "watchdog_vents": int(snap.get("watchdog_vents", 0)),
            "watchdog_vent_times": list(self._watchdog_times),  # wall s (time.time): bringup counts those mid-run
            "estops": int(snap.get("estops", 0)),
            "failed_transitions": list(self._failures),
            "vented_at_shutdown": bool(vented) if had_link else None,
            "exchanges": int(snap.get("exchanges", 0)),
            "last_error": str(snap.get("last_error", "")),
            "problems": problems,
        }

    def _write_status(self, snap: dict[str, Any] | None, vented: bool) -> None:
        path = self.settings.status_file
        if path:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(self.final_status(snap, vented), fh, indent=1, default=str)


FATAL_GRACE = 1.0  # s an autostart failure is on /diagnostics (ERROR) before the node exits (status 2)


def main(args: list[str] | None = None) -> int:
    """``ros2 run softarm_ros regulator_bridge``."""
    return common.run(RegulatorBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

"""The regulator bridge node: pressure commands in, regulators driven safely, measured pressures out.

A thin wrapper over :mod:`softarm_ros.hil` (all safety rules live in ``hil/safety.py``):

- subscribes to ``pressure_cmd``; each command is checked and, if acceptable, followed (clamped,
  slew limited) by the device thread, which runs at ``bridge.rate`` over the configured transport;
- publishes ``pressure_measured`` (layout ``chamber``) once per successful device cycle (nothing while
  the device is lost: the diagnostics then say the measurements are stale), and ``/diagnostics``
  (state, round-trip latency, error and rejection counts) at ``bridge.diagnostics_rate``;
- emergency stop: the ``~/emergency_stop`` service (``std_srvs/Trigger``) or ``True`` on the latched
  ``estop`` topic vents and refuses commands until ``~/reset`` (refused while the topic still says True);
- vents at start, on SIGINT/SIGTERM, and when anything in the node fails.
"""

from __future__ import annotations

import threading
from typing import Any

from rclpy.node import Node
from std_srvs.srv import Trigger

from .. import config
from ..bag import messages as M
from ..errors import HilError
from ..hil import BridgeRunner, LinkState, StepReport
from . import common
from .messages import decode_topic, encode_topic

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


def bridge_defaults() -> dict[str, Any]:
    """Return the validated defaults of ``config/bridge.yaml``."""
    return config.load_file(config.config_path("bridge.yaml"))


class RegulatorBridgeNode(Node):
    """Drives the pressure regulators through the safety core and reports on the link."""

    def __init__(self) -> None:
        super().__init__("regulator_bridge")
        self.params = common.Parameters(self, BRIDGE_KEYS, bridge_defaults(), read_only=BRIDGE_KEYS)
        values = dict(self.params.values)
        self._pub_measured = common.create_publisher(self, "pressure_measured")
        self._pub_diag = common.create_publisher(self, "diagnostics")
        self._estop_asserted = False
        self._last_state: LinkState | None = None
        self._state_lock = threading.Lock()
        self.runner = BridgeRunner.from_config(values, on_step=self._on_step)
        hw = self.runner.core.link.name
        self.get_logger().info(
            f"regulators on {hw}: p_max {values['bridge.p_max']:g} Pa, slew {values['bridge.slew']:g} Pa/s, "
            f"watchdog {values['bridge.watchdog_timeout']:g} s, {values['bridge.rate']:g} Hz"
        )
        self.create_subscription_cmd = common.create_subscription(self, "pressure_cmd", self._on_command, raw=True)
        self._sub_estop = common.create_subscription(self, "estop", self._on_estop)
        self.create_service(Trigger, "~/emergency_stop", self._srv_estop)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_timer(1.0 / values["bridge.diagnostics_rate"], self._publish_diagnostics)
        self.create_timer(0.05, self._check_runner)
        self.runner.start()  # connects and vents before any command is taken

    # ----- callbacks -----
    def _on_command(self, data: bytes) -> None:
        try:
            values = decode_topic("pressure_cmd", data)["data"]
        except Exception:  # noqa: BLE001 - an undecodable message is a malformed command
            values = None
        self.runner.submit(values)

    def _on_estop(self, msg: Any) -> None:
        self._estop_asserted = bool(msg.data)
        if self._estop_asserted:
            self.get_logger().error("emergency stop asserted on the estop topic: venting")
            self.runner.emergency_stop("estop topic")

    def _srv_estop(self, _request: Any, response: Any) -> Any:
        self.get_logger().error("emergency stop requested by service: venting")
        self.runner.emergency_stop("service")
        response.success, response.message = True, "emergency stop latched; regulators venting"
        return response

    def _srv_reset(self, _request: Any, response: Any) -> Any:
        if self._estop_asserted:
            response.success, response.message = False, "the estop topic still asserts the emergency stop"
            return response
        verdict = self.runner.reset()
        response.success = verdict.accepted
        response.message = "emergency stop released; vented until a new command" if verdict.accepted else verdict.reason
        if verdict.accepted:
            self.get_logger().warning("emergency stop reset")
        return response

    def _on_step(self, report: StepReport) -> None:
        """Device thread: publish fresh measurements, log state changes."""
        if report.measured is not None and not report.stale:
            self._pub_measured.publish(encode_topic("pressure_measured", M.pressure_array(report.measured)))
        with self._state_lock:
            changed = report.state is not self._last_state
            self._last_state = report.state
        if changed:
            text = f"link {report.state.value}" + (f" ({report.error})" if report.error else "")
            if _LEVELS[report.state] == "ok":
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)

    def _status(self) -> dict[str, Any]:
        snap = self.runner.core.snapshot()
        state = self.runner.core.state
        if snap["measured_stale"]:
            message = f"{state.value}: measured pressures stale"
        else:
            message = state.value
        return {"name": f"{self.get_name()}: regulator link", "level": _LEVELS[state], "message": message,
                "hardware_id": snap["link"], "values": snap}

    def _publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().nanoseconds
        self._pub_diag.publish(encode_topic("diagnostics", M.diagnostic_array(stamp, [self._status()])))

    def _check_runner(self) -> None:
        if self.runner.error is not None:
            raise HilError(f"the device thread failed (regulators vented): {self.runner.error!r}")

    def close(self) -> None:
        """Vent and close the link (called on every shutdown path by ``common.run``)."""
        vented = self.runner.stop()
        snap = self.runner.core.snapshot()
        print(f"[regulator_bridge] shutdown: vented={vented} exchanges={snap['exchanges']} "
              f"rejected={snap['rejected_total']} rtt_p99_ms={snap['rtt_p99_ms']:.3f}", flush=True)


def main(args: list[str] | None = None) -> int:
    """``ros2 run softarm_ros regulator_bridge``."""
    return common.run(RegulatorBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())

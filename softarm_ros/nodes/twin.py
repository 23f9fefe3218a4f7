"""The twin node (``ros2 run softarm_ros twin``): the arm's reduced model beside a running arm (docs/model.md, "The
twin"; the core is :class:`~softarm_ros.twin.core.Twin`, the one the one-process loop and ``softarm twin`` run).

It takes only what a real arm gives: the capture's poses (the contract's ``mocap_pose``, remappable onto a driver's
topic; each true at its stamp), the regulators' measured pressures (``pressure_measured``), the commands
(``pressure_cmd``) and the set-points (``setpoint``: their velocity tells a hold from a move). The headerless
pressure messages are timed by the node's clock (sim time under ``use_sim_time``). After each modelled pose it
publishes the residual (``twin_residual``: a labelled Float64MultiArray, the contract's) and, every 0.5 s of its
clock, ``/diagnostics``: OK with the fitted parameters, WARN naming each fault (kind, chamber, time, evidence).
``~/save`` (std_srvs/Trigger) writes the fitted arm (``arm.youngs_modulus``, ``arm.tip_mass``) as a parameter file
(``twin_node.save_path``) that ``softarm simulate --config`` and ``softarm compare --config`` take; at shutdown the
run's summary goes to ``twin_node.status_file`` (JSON) where one is set.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any, ClassVar

from rclpy.node import Node
from std_srvs.srv import Trigger

from .. import config
from ..arm import ArmParameters
from ..arm.hardware import RegulatorSettings, SensorSettings
from ..calibrate.report import write_parameters
from ..control.tip_estimator import EstimatorSettings
from ..messages import builders as M
from ..messages.packers import (
    pack_diagnostic_array,
    pack_labelled,
    unpack_float64_data,
    unpack_setpoint,
    unpack_stamped,
)
from ..twin.core import Twin, TwinSettings
from . import common, parameters

__all__ = ["MODEL_LABELS", "RESIDUAL_LABELS", "TwinNode", "main"]

KEYS = [
    k for k in config.SPECS if k.startswith(("arm.", "estimator.", "sensor.", "regulator.", "twin.", "twin_node."))
] + ["solver.dt"]
# the residual message's values, in order (the contract's twin_residual)
RESIDUAL_LABELS = (
    "t",
    "axial_force",
    "axial_force_std",
    "lateral_x",
    "lateral_y",
    "lateral_std",
    "youngs_modulus",
    "tip_mass",
    "faults",
)
# the hand-over message's values, in order (the contract's twin_parameters)
MODEL_LABELS = ("t", "youngs_modulus", "tip_mass")
_DIAGNOSTICS_PERIOD = 0.5  # s of the node's clock


@dataclass(frozen=True)
class TwinNodeSettings:
    """The twin node's own parameters (``twin_node.*``)."""

    GROUP: ClassVar[str] = "twin_node"
    save_path: str  # the ~/save service's parameter file
    priority: int  # SCHED_FIFO priority where permitted; 0: normal scheduling
    status_file: str  # JSON summary at shutdown; empty: none


class TwinNode(Node):
    """The twin beside the arm (module docstring)."""

    def __init__(self) -> None:
        super().__init__("twin")
        self.params = parameters.Parameters(self, KEYS, read_only=KEYS)
        p = self.params.values
        self.settings = config.settings(TwinNodeSettings, p)
        self.twin = Twin(
            config.settings(TwinSettings, p),
            config.settings(ArmParameters, p),
            config.settings(SensorSettings, p),
            config.settings(RegulatorSettings, p),
            config.settings(EstimatorSettings, p),
            pressure_offset_test=False,  # the pressures are timed by their arrival here (twin/core.py)
        )
        self.bad_messages = 0
        self._first_ns: int | None = None  # the first and newest pose stamps: the poses the capture sent
        self._last_ns: int | None = None
        self._published_t: float | None = None
        self._t_diag = -1e300
        self.pub = common.create_publisher(self, "twin_residual")
        self.pub_diag = common.create_publisher(self, "diagnostics")
        self.pub_model = common.create_publisher(self, "twin_parameters")
        self._handed = self.twin.arm  # the arm last handed to the controller (nominal at first)
        self._t_handover = -1e300
        self.handovers = 0
        self._pose_sub = common.create_subscription(self, "mocap_pose", self._on_pose, raw=True)
        common.create_subscription(self, "pressure_measured", self._on_measured, raw=True)
        common.create_subscription(self, "pressure_cmd", self._on_command, raw=True)
        # the set-points (1 kHz) are taken in bulk at each pose, not dispatched one by one (common.Taps)
        self._taps = common.Taps(self)
        self._taps.add("setpoint")
        self.create_service(Trigger, "~/save", self._on_save)
        common.raise_priority(self, self.settings.priority)
        self.get_logger().info(
            f"twin on {self._pose_sub.topic_name}: the fitted stiffness and tip mass, the faults named "
            f"(threshold {self.twin.settings.threshold:g} standard errors over {self.twin.settings.window:g} s)"
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------ inputs
    def _on_setpoint(self, data: bytes) -> None:
        try:
            ns, _, v, a = unpack_setpoint(data)
        except (ValueError, struct.error):
            self.bad_messages += 1
            return
        self.twin.setpoint(ns * 1e-9, v, a)

    def _pressures(self, data: bytes) -> tuple[float, ...] | None:
        """The three chamber pressures of a Float64MultiArray (None, counted, when malformed)."""
        try:
            values = unpack_float64_data(data)
        except (ValueError, struct.error):
            values = ()
        if len(values) != 3:
            self.bad_messages += 1
            return None
        return values

    def _on_command(self, data: bytes) -> None:
        if (values := self._pressures(data)) is not None:
            self.twin.command(self._now(), values)

    def _on_measured(self, data: bytes) -> None:
        if (values := self._pressures(data)) is not None:
            self.twin.measured_pressure(self._now(), values)

    def _on_pose(self, data: bytes) -> None:
        for sp in self._taps.take("setpoint"):
            self._on_setpoint(sp)
        try:
            ns, _, values = unpack_stamped(data, 7)
            if self._first_ns is None:
                self._first_ns = ns
            self._last_ns = max(ns, self._last_ns or ns)
            self.twin.pose(ns * 1e-9, values[:3], values[3:])
        except (ValueError, struct.error):
            self.bad_messages += 1
            return
        r = self.twin.residual
        if r and r.get("t") != self._published_t:
            self._published_t = r["t"]
            theta = self.twin.theta
            arm = self.twin.arm
            self.pub.publish(
                pack_labelled(
                    RESIDUAL_LABELS,
                    [
                        float(r["t"]),
                        float(r["axial_force"]),
                        float(r["axial_force_std"]),
                        float(r["lateral"][0]),
                        float(r["lateral"][1]),
                        float(r["lateral_std"]),
                        float(theta[0] * arm.youngs_modulus),
                        float(theta[2]),
                        float(len(self.twin.faults)),
                    ],
                )
            )
        now = self._now()
        self._hand_over(ns * 1e-9)
        if now - self._t_diag >= _DIAGNOSTICS_PERIOD:
            self._t_diag = now
            self.pub_diag.publish(pack_diagnostic_array(M.diagnostic_array(ns, [self.status()])))

    def _hand_over(self, t: float) -> None:
        """Every twin.update_period of the poses' time, once determined and in a hold: the next step of the fitted arm
        to the controller (twin_parameters), as the one-process loop hands it over (sim/runner.py)."""
        s = self.twin.settings
        if not s.adapt or t - self._t_handover < s.update_period - 1e-9:
            return
        if not (self.twin.determined() and self.twin.at_rest(t)):
            return
        self._t_handover = t
        self._handed = self.twin.handover(self._handed)
        self.handovers += 1
        self.pub_model.publish(
            pack_labelled(MODEL_LABELS, [t, float(self._handed.youngs_modulus), float(self._handed.tip_mass)])
        )

    # ------------------------------------------------------------------ outputs
    def expected_poses(self) -> int:
        """The poses the capture sent over the stamps seen (sensor.rate), for the share the twin took."""
        rate = self.twin.sensor.rate
        if self._first_ns is None or self._last_ns is None or rate <= 0:
            return self.twin.poses
        return int(round((self._last_ns - self._first_ns) * 1e-9 * rate)) + 1

    def status(self) -> dict[str, Any]:
        """The twin's diagnostic status: WARN naming the faults (or most poses missed), else OK with the fit."""
        summary = self.twin.summary()
        values: dict[str, Any] = {f"{k}.value": v["value"] for k, v in summary["parameters"].items()}
        values.update({f"{k}.ci95": str(v["ci95"]) for k, v in summary["parameters"].items()})
        values["poses"] = summary["poses"]
        values["handovers"] = self.handovers
        values["bad_messages"] = self.bad_messages
        faults = summary["faults"]
        for i, f in enumerate(faults):
            values[f"fault{i + 1}"] = json.dumps(f)
        if faults:
            named = "; ".join(
                f"{f['kind']}{' in chamber ' + str(f['chamber']) if f.get('chamber') else ''} at t = "
                f"{f['t_detected']:g} s"
                for f in faults
            )
            return {"name": "softarm: twin", "level": "warn", "message": f"faults named: {named}", "values": values}
        expected = self.expected_poses()
        values["poses_expected"] = expected
        if summary["poses"] < 0.8 * expected:
            return {
                "name": "softarm: twin",
                "level": "warn",
                "message": f"took {summary['poses']} of about {expected} capture poses: the node falls behind (load)",
                "values": values,
            }
        return {
            "name": "softarm: twin",
            "level": "ok",
            "message": f"E {self.twin.theta[0] * self.twin.arm.youngs_modulus:.4g} Pa, tip mass "
            f"{self.twin.theta[2]:.4g} kg"
            f" ({'determined' if self.twin.determined() else 'not yet determined'})",
            "values": values,
        }

    def _on_save(self, request: Any, response: Any) -> Any:
        path = self.settings.save_path or "twin_parameters.yaml"
        arm = self.twin.adapted_arm()
        try:
            write_parameters(
                path,
                ["# The twin's fitted arm (softarm_ros/nodes/twin.py, docs/model.md 'The twin')"],
                {"arm.youngs_modulus": float(arm.youngs_modulus), "arm.tip_mass": float(arm.tip_mass)},
            )
        except Exception as exc:  # a file that cannot be written: said in the response, the node goes on
            response.success, response.message = False, str(exc)
            return response
        response.success, response.message = True, f"wrote {path}"
        self.get_logger().info(response.message)
        return response

    def close(self) -> None:
        """Log the summary; write it to twin_node.status_file where one is set."""
        self._taps.destroy()
        summary = self.twin.summary()
        self.get_logger().info(f"twin: {summary['poses']} poses, parameters {summary['parameters']}")
        for f in summary["faults"]:
            self.get_logger().warning(f"twin: fault named: {f}")
        path = self.settings.status_file
        if path:
            with open(path, "w", encoding="utf-8") as fh:
                json.dump(
                    {
                        "node": "twin",
                        **summary,
                        "bad_messages": self.bad_messages,
                        "poses_expected": self.expected_poses(),
                    },
                    fh,
                    indent=1,
                )


def main(args: list[str] | None = None) -> int:
    """Run the twin node (``ros2 run softarm_ros twin``)."""
    return common.run(TwinNode, args, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())

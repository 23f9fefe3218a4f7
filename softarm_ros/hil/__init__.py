"""Hardware in the loop: the regulator line protocol, links (serial, Modbus), the safety core and an emulator.

No ROS here; the ROS node is ``softarm_ros/nodes/regulator_bridge.py``.
"""

from __future__ import annotations

from .bridge import LINK_STATUS, BridgeRunner, Lifecycle, ManagedBridge, applies_commands
from .protocol import DeviceInfo
from .safety import BridgeCore, LinkState, SafetyLimits, StepReport, Verdict, check_command
from .settings import BridgeSettings, ModbusSettings
from .transport import (
    Measurement,
    ModbusLink,
    RegisterMap,
    RegulatorLink,
    SerialLink,
    link_from_settings,
)

__all__ = [
    "LINK_STATUS",
    "BridgeCore",
    "BridgeRunner",
    "BridgeSettings",
    "DeviceInfo",
    "Lifecycle",
    "LinkState",
    "ManagedBridge",
    "Measurement",
    "ModbusLink",
    "ModbusSettings",
    "RegisterMap",
    "RegulatorLink",
    "SafetyLimits",
    "SerialLink",
    "StepReport",
    "Verdict",
    "applies_commands",
    "check_command",
    "link_from_settings",
]

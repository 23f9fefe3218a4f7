"""The regulator bridge's settings (the ``bridge.*`` parameters, docs/hil.md) as one typed object.

Built once at the edge (the node's parameters, a test's dict) with ``config.settings(BridgeSettings, params)``; the link
(:func:`~softarm_ros.hil.transport.link_from_settings`), the safety limits
(:meth:`~softarm_ros.hil.safety.SafetyLimits.from_settings`) and the runner read its attributes. The defaults,
ranges and meanings are those of ``config/bridge.yaml`` and ``config.SPECS``, written nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

from .. import config

__all__ = ["BridgeSettings", "ModbusSettings", "bridge_defaults"]


@dataclass(frozen=True)
class ModbusSettings:
    """Where a Modbus regulator is and how its holding registers are laid out (``bridge.modbus.*``)."""

    GROUP: ClassVar[str] = "bridge.modbus"
    host: str
    port: int
    unit: int
    setpoint_register: int
    measured_register: int
    vent_register: int
    scale: float


@dataclass(frozen=True)
class BridgeSettings:
    """The link, the limits, the rates and the lifecycle of the regulator bridge (``bridge.*``)."""

    GROUP: ClassVar[str] = "bridge"
    transport: str
    port: str
    baud: int
    reply_timeout: float
    rate: float
    p_max: float
    slew: float
    watchdog_timeout: float
    lost_after: int
    backoff_min: float
    backoff_max: float
    diagnostics_rate: float
    device_link_timeout: float
    priority: int
    autostart: str
    status_file: str
    modbus: ModbusSettings


@lru_cache(maxsize=1)
def bridge_defaults() -> BridgeSettings:
    """The bridge's settings at the package defaults (config/bridge.yaml).

    Returns
    -------
    The settings the keyword defaults of the links and the safety limits take their values from (built on first
    use, not at import), so that config/bridge.yaml stays their one source.
    """
    return config.settings(BridgeSettings, {})

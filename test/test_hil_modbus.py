"""The bridge over Modbus TCP (holding registers, pymodbus) to the emulator's server on 127.0.0.1 (acceptance 4),
and over Modbus RTU on a pty.

The emulator runs as its own process; its log of every register write is the record of what arrived.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import rclpy
from hil_util import (
    BAD_COMMANDS,
    Feeder,
    assert_nothing_unsafe_arrived,
    assert_vented_last,
    bridge_node,
    commands,
    core_safety_suite,
    emulator,
    pressure_sets,
    wait_for,
)
from pymodbus.client import ModbusTcpClient
from test_hil_bridge import NICE, Probe

from softarm_ros.hil import BridgeCore, BridgeRunner, ModbusLink, RegisterMap, SafetyLimits

P_MAX, SLEW, WATCHDOG = 100e3, 2e6, 0.2
# a register map other than the defaults, to show it is honoured on both sides
MAP = RegisterMap(setpoint=100, measured=200, vent=300, scale=5.0)
MAP_ARGS = (
    "--setpoint-register",
    "100",
    "--measured-register",
    "200",
    "--vent-register",
    "300",
    "--scale",
    "5",
    "--unit",
    "3",
)


def _runner(port: int, rate: float = 200.0) -> BridgeRunner:
    link = ModbusLink(MAP, host="127.0.0.1", port=port, unit=3, timeout=0.2)
    lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=WATCHDOG, backoff_min=0.05, backoff_max=0.4)
    return BridgeRunner(BridgeCore(link, lim), rate)


def test_modbus_registers_and_scaling_seen_by_an_independent_client(tmp_path):
    """Commands land in the mapped registers scaled by 5 Pa/count; a plain pymodbus client reads them back."""
    with emulator(tmp_path, "--modbus-port", "0", *MAP_ARGS) as emu:
        runner = _runner(emu.port)
        with runner, Feeder(runner) as feed:
            assert wait_for(lambda: runner.core.state.value == "vented", 10.0), runner.core.snapshot()
            feed.command = [60e3, 30e3, 10e3]
            assert wait_for(
                lambda: (
                    runner.core._measured is not None
                    and np.allclose(runner.core._measured, [60e3, 30e3, 10e3], atol=5.0)
                ),
                5.0,
            )
            client = ModbusTcpClient("127.0.0.1", port=emu.port, timeout=1)
            assert client.connect()
            setpoints = client.read_holding_registers(100, count=3, device_id=3).registers
            measured = client.read_holding_registers(200, count=3, device_id=3).registers
            client.close()
            p50, p99 = runner.core.rtt_percentiles()
        assert setpoints == [12000, 6000, 2000]  # 60 kPa / 5 Pa per count...
        assert np.allclose(measured, [12000, 6000, 2000], atol=1)
        assert [e for e in commands(emu.entries(), "SET") if max(e["args"]) > 0][-1]["args"] == [60e3, 30e3, 10e3]
    print(f"\nmodbus tcp round trip (write + read): p50 {p50 * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms")


def test_safety_over_modbus_tcp(tmp_path):
    """Acceptance 4: the same safety suite as over the pty."""
    report: dict[str, float] = {}
    with emulator(tmp_path, "--modbus-port", "0", *MAP_ARGS) as emu:
        core_safety_suite(_runner(emu.port), emu, P_MAX, SLEW, WATCHDOG, tol=5.0, report=report)
    print("\nmodbus safety:", {k: round(v, 4) for k, v in report.items()})


def test_safety_over_modbus_rtu_on_a_pty(tmp_path):
    """The same safety suite over Modbus RTU (pymodbus' serial client and server, RTU framing with CRC) on a real
    pty: the emulator serves one end of a null-modem pair of ptys, the bridge opens the other (``--link``)."""
    report: dict[str, float] = {}
    with emulator(tmp_path, "--modbus-rtu", *MAP_ARGS) as emu:
        link = ModbusLink(MAP, unit=3, serial_port=emu.where, baudrate=115200, timeout=0.2)
        lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=WATCHDOG, backoff_min=0.05, backoff_max=0.4)
        runner = BridgeRunner(BridgeCore(link, lim), 200.0)
        assert link.name.startswith("modbus-rtu:")
        core_safety_suite(runner, emu, P_MAX, SLEW, WATCHDOG, tol=5.0, report=report)
    print("\nmodbus rtu safety:", {k: round(v, 4) for k, v in report.items()})


def test_modbus_server_loss_reconnect_and_vent_before_resuming(tmp_path):
    """Acceptance 3 and 4 over Modbus TCP: the server goes away for 0.5 s; the bridge reports the loss, marks the
    measurements stale, reconnects and vents (zero set-points, then the vent register) before resuming.

    Every wait polls for its condition; each deadline is generous against load (the loss needs at most lost_after
    failed exchanges of the 0.2 s timeout, the reconnect one backoff of <= 0.4 s after the server is back).
    """
    with emulator(tmp_path, "--modbus-port", "0", "--disconnect-for", "0.5", *MAP_ARGS, nice=NICE) as emu:
        runner = _runner(emu.port)
        core = runner.core
        with runner, Feeder(runner) as feed:
            feed.command = [30e3, 30e3, 30e3]
            assert wait_for(lambda: len(pressure_sets(emu.entries())) >= 5 and core.state.value == "active", 10.0)
            emu.proc.send_signal(signal.SIGUSR1)  # the server goes away for 0.5 s
            assert wait_for(lambda: core.state.value == "disconnected", 5.0), core.snapshot()
            assert core.snapshot()["measured_stale"]
            assert wait_for(lambda: core.snapshot()["reconnects"] == 1, 10.0), core.snapshot()
            back = wait_for(lambda: [e for e in emu.entries() if e.get("fault") == "reconnect"], 5.0)[0]["t"]
            assert wait_for(lambda: len(pressure_sets(emu.entries(), after=back)) >= 5, 10.0), core.snapshot()
            assert not core.snapshot()["measured_stale"]
        after = [e for e in commands(emu.entries(), after=back) if e["verb"] != "GET"]
        # the first writes after the server came back are the vent (zero set-points, then the vent register)
        assert after[0]["verb"] == "SET" and after[0]["args"] == [0.0, 0.0, 0.0] and after[1]["verb"] == "VENT"
        assert assert_nothing_unsafe_arrived(emu.entries(), P_MAX, SLEW, 5.0) >= 10


def test_bridge_node_over_modbus_rejects_and_vents_on_sigterm(tmp_path, ros_domain):
    """The node with transport modbus_tcp: bad commands over DDS never written, SIGTERM leaves it vented. The node
    drives itself to active at start (``bridge.autostart: active``, what bringup and the launch file set)."""
    with emulator(tmp_path, "--modbus-port", "0", *MAP_ARGS) as emu:
        params = {
            "bridge.transport": "modbus_tcp",
            "bridge.modbus.host": "127.0.0.1",
            "bridge.modbus.port": emu.port,
            "bridge.modbus.unit": 3,
            "bridge.modbus.setpoint_register": 100,
            "bridge.modbus.measured_register": 200,
            "bridge.modbus.vent_register": 300,
            "bridge.modbus.scale": 5.0,
            "bridge.rate": 100.0,
            "bridge.p_max": P_MAX,
            "bridge.watchdog_timeout": WATCHDOG,
            "bridge.diagnostics_rate": 20.0,
            "bridge.autostart": "active",
        }
        with rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])):
            probe = Probe()
            try:
                with bridge_node(ros_domain, params, tmp_path / "bridge.log") as proc:
                    assert probe.spin_until(lambda: probe.diag.get("state") == "vented", 30.0), (
                        tmp_path / "bridge.log"
                    ).read_text()
                    probe.command = [50e3, 20e3, 0.0]
                    assert probe.spin_until(
                        lambda: probe.measured and np.allclose(probe.measured[-1][1], [50e3, 20e3, 0.0], atol=5.0), 10.0
                    )
                    for bad in BAD_COMMANDS.values():
                        for _ in range(3):
                            probe.publish(bad)
                            probe.spin_for(0.01)
                    assert probe.spin_until(
                        lambda: probe.diag.get("rejected_total") == str(3 * len(BAD_COMMANDS)), 10.0
                    ), probe.diag
                    t_term = time.monotonic()
                    proc.send_signal(signal.SIGTERM)
                    probe.spin_until(lambda: proc.poll() is not None, 10.0)
                    assert proc.returncode == 0, (tmp_path / "bridge.log").read_text()
            finally:
                probe.close()
        assert_vented_last(emu.entries(), t_term)
        assert assert_nothing_unsafe_arrived(emu.entries(), P_MAX, 2e6, 5.0, 1.5 / 100.0) > 20


def test_modbus_device_vents_by_itself_when_requests_stop(tmp_path):
    """The Modbus emulator's own link timeout (``--link-timeout``, 0.5 s by default; 0.3 s here): a client writes
    set-points and goes silent; the device vents by itself that long after the last request, never earlier."""
    with emulator(tmp_path, "--modbus-port", "0", "--link-timeout", "0.3", *MAP_ARGS) as emu:
        client = ModbusTcpClient("127.0.0.1", port=emu.port, timeout=1)
        assert client.connect()
        client.write_registers(100, [8000, 8000, 8000], device_id=3)  # 40 kPa at 5 Pa/count
        client.close()
        vent = wait_for(lambda: [e for e in emu.entries() if e.get("fault") == "device_watchdog_vent"], 3.0)
    assert vent, emu.entries()[-3:]
    last = [e for e in commands(emu.entries()) if e["t"] < vent[0]["t"]][-1]
    assert last["verb"] == "SET" and last["args"] == [40e3, 40e3, 40e3]
    assert 0.3 <= vent[0]["t"] - last["t"] <= 0.3 + 0.1, vent[0]["t"] - last["t"]

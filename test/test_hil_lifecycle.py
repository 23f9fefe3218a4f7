"""The regulator bridge as a managed (lifecycle) node (issue 16, acceptance 3): the whole lifecycle through the
standard ``~/get_state`` and ``~/change_state`` services, over a real pty to the emulator (its own process),
with the measured pressures on DDS and the emulator's log showing what reached the device in each state.

The safety suite of ``test_hil_bridge.py`` (rejections, watchdog, e-stop, SIGTERM/SIGINT) runs through the
lifecycle node too: those tests configure and activate it through the same services first.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
import rclpy
from hil_util import Feeder, bridge_node, commands, emulator, pressure_sets, wait_for
from test_hil_bridge import NICE, P_MAX, SLEW, WATCHDOG, Probe, _params

from softarm_ros.hil import BridgeRunner, Lifecycle, ManagedBridge, SafetyLimits, SerialLink
from softarm_ros.hil.safety import BridgeCore

CMD = [40e3, 40e3, 40e3]


@pytest.fixture
def probe(ros_domain):
    with rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])):
        p = Probe()
        try:
            yield p
        finally:
            p.close()


def _measured_since(probe, t: float) -> list[list[float]]:
    return [p for tm, p in probe.measured if tm >= t]


def test_lifecycle_sequence_through_the_services(tmp_path, ros_domain, probe):
    """unconfigured (nothing sent) -> configure (LINK, VENT; measured pressures flow; commands counted, not
    applied) -> activate (the command reached) -> deactivate (VENT within 0.1 s, half the watchdog, the measured
    pressure under 1 % within 0.5 s, commands not applied) ->
    cleanup (vented, link closed: nothing more reaches the device) -> configure, activate again -> shutdown (vents,
    finalized) -> SIGINT.

    With ``runner.core.hold()`` removed from ManagedBridge.configure (commands applied while inactive) it failed:
    40 kPa measured while inactive; with ``self.runner.core.hold()`` removed from ManagedBridge.deactivate it failed:
    the measured pressures stayed at 40 kPa after deactivate."""
    with (
        emulator(tmp_path, nice=NICE) as emu,
        bridge_node(ros_domain, _params(emu.where), tmp_path / "bridge.log", nice=NICE) as proc,
    ):
        log_text = lambda: (tmp_path / "bridge.log").read_text()  # noqa: E731
        assert probe.lifecycle_state() == "unconfigured", log_text()
        # unconfigured: commands arrive over DDS, nothing at all reaches the device (not even ID)
        probe.command = CMD
        probe.spin_for(0.5)
        assert probe.spin_until(lambda: probe.diag.get("ignored_unconfigured", "0") not in ("0", ""), 10.0), probe.diag
        assert commands(emu.entries()) == []
        assert probe.measured == []
        # configure: ID, LINK (the device's link timeout), VENT; measured pressures flow; commands not applied
        assert probe.transition("configure"), log_text()
        assert probe.lifecycle_state() == "inactive"
        verbs = [e["verb"] for e in commands(emu.entries())]
        assert verbs[:3] == ["ID", "LINK", "VENT"], verbs[:5]
        assert commands(emu.entries(), "LINK")[0]["args"] == [500]  # bridge.device_link_timeout, 0.5 s
        t_cfg = time.monotonic()
        probe.spin_for(1.0)
        inactive = _measured_since(probe, t_cfg)
        assert len(inactive) > 10, len(inactive)  # published while inactive (200 Hz; fewer arrive on a loaded machine)
        assert max(max(p) for p in inactive) < 100.0, inactive[-3:]  # nothing applied
        assert not pressure_sets(emu.entries()), pressure_sets(emu.entries())[:3]
        assert probe.spin_until(
            lambda: int(probe.diag.get("ignored_inactive", "0")) > 50 and probe.diag.get("lifecycle") == "inactive", 5.0
        ), probe.diag
        # activate: the command is reached (the device, and the measured pressures)
        t_act = time.monotonic()
        assert probe.transition("activate")
        assert probe.lifecycle_state() == "active"
        assert probe.spin_until(
            lambda: (m := _measured_since(probe, t_act)) and np.allclose(m[-1], CMD, atol=0.01 * CMD[0]), 10.0
        ), probe.measured[-3:]
        reached = time.monotonic() - t_act
        # deactivate: vented within 0.5 s, the commands (still streaming) not applied
        t_deact = time.monotonic()
        assert probe.transition("deactivate")
        t_done = time.monotonic()
        assert probe.lifecycle_state() == "inactive"
        assert probe.spin_until(lambda: (m := _measured_since(probe, t_deact)) and max(m[-1]) < 0.01 * CMD[0], 5.0), (
            probe.measured[-3:]
        )
        low = next(tm for tm, p in probe.measured if tm >= t_deact and max(p) < 0.01 * CMD[0])
        vent = commands(emu.entries(), "VENT", after=t_deact)
        assert vent, commands(emu.entries())[-3:]
        # sent on deactivate, not by the watchdog (0.2 s after the last command applied): within half of it, over
        # DDS (the service round trip included; test_deactivate_vents_at_once_not_by_the_watchdog bounds the bridge)
        assert vent[0]["t"] - t_deact <= WATCHDOG / 2, vent[0]["t"] - t_deact
        assert low - t_deact <= 0.5, low - t_deact  # the measured pressure (DDS, the probe's clock) at < 1 %
        probe.spin_for(0.5)
        assert not pressure_sets(emu.entries(), after=vent[0]["t"])
        # cleanup: vented and closed; nothing more reaches the device
        assert probe.transition("cleanup")
        assert probe.lifecycle_state() == "unconfigured"
        t_clean = time.monotonic()
        last = commands(emu.entries())[-1]
        assert last["verb"] == "VENT", last
        probe.spin_for(0.5)
        assert not commands(emu.entries(), after=t_clean), commands(emu.entries(), after=t_clean)[:3]
        # and back: configure, activate, the command reached again; SIGINT vents
        assert probe.transition("configure") and probe.transition("activate")
        t_again = time.monotonic()
        assert probe.spin_until(
            lambda: (m := _measured_since(probe, t_again)) and np.allclose(m[-1], CMD, atol=0.01 * CMD[0]), 10.0
        )
        # shutdown (from active): vented, closed, finalized; then SIGINT ends the process cleanly
        t_shut = time.monotonic()
        assert probe.transition("shutdown")
        assert probe.lifecycle_state() == "finalized"
        final = commands(emu.entries(), after=t_shut)
        assert final and final[-1]["verb"] == "VENT", final[-3:]
        proc.send_signal(signal.SIGINT)
        probe.spin_until(lambda: proc.poll() is not None, 10.0)
        assert proc.returncode == 0, log_text()
        assert commands(emu.entries())[-1]["verb"] == "VENT"
    print(
        f"\nlifecycle: command reached {reached * 1e3:.0f} ms after activate; deactivate took "
        f"{(t_done - t_deact) * 1e3:.0f} ms, device VENT {(vent[0]['t'] - t_deact) * 1e3:.1f} ms and measured < 1 % "
        f"{(low - t_deact) * 1e3:.0f} ms after it was asked for"
    )


DEACTIVATE_VENT_BOUND = 0.05  # s: a quarter of the watchdog (0.2 s), which would vent a bridge that did not


def test_deactivate_vents_at_once_not_by_the_watchdog(tmp_path):
    """ManagedBridge (no ROS) over the real pty, the controller's commands still streaming: deactivate sends VENT
    to the device at once (the emulator sees it within 50 ms of the request, a quarter of the 0.2 s watchdog) and
    nothing asks for pressure after it; the watchdog did not vent. Three deactivations, the worst is asserted.

    With ``hold()`` no longer venting (BridgeCore.hold stopping the commands only) it failed: the VENT came from
    the watchdog, about 200 ms after the last command applied."""
    lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=WATCHDOG)
    delays = []
    with emulator(tmp_path, nice=NICE) as emu:
        bridge = ManagedBridge(lambda: BridgeRunner(BridgeCore(SerialLink(emu.where, 115200, 0.1), lim), 200.0))
        assert bridge.configure() == ""
        with Feeder(bridge) as feed:
            feed.command = CMD
            for _ in range(3):
                t_act = time.monotonic()
                assert bridge.activate() == "" and bridge.state is Lifecycle.ACTIVE
                assert wait_for(
                    lambda t0=t_act: (s := pressure_sets(emu.entries(), after=t0)) and s[-1]["args"] == [4e4] * 3, 5.0
                )
                t_deact = time.monotonic()
                assert bridge.deactivate() == "" and bridge.state is Lifecycle.INACTIVE
                vent = wait_for(lambda t0=t_deact: commands(emu.entries(), "VENT", after=t0), 2.0)
                assert vent, commands(emu.entries())[-3:]
                delays.append(vent[0]["t"] - t_deact)
                time.sleep(0.3)  # past the watchdog: nothing asks for pressure while inactive
                assert not pressure_sets(emu.entries(), after=vent[0]["t"]), pressure_sets(emu.entries())[-3:]
        watchdog_vents = bridge.core.snapshot()["watchdog_vents"]
        bridge.shutdown()
    print(f"\ndeactivate -> VENT at the device: {', '.join(f'{d * 1e3:.1f}' for d in delays)} ms")
    assert max(delays) <= DEACTIVATE_VENT_BOUND, delays
    assert watchdog_vents == 0


def test_managed_bridge_error_path_vents_and_closes(tmp_path):
    """ManagedBridge (no ROS) over the real pty: error processing from ACTIVE vents, closes the link and leaves it
    UNCONFIGURED (commands counted, nothing sent); a configure against a missing device fails cleanly."""
    lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=WATCHDOG)
    with emulator(tmp_path) as emu:
        bridge = ManagedBridge(lambda: BridgeRunner(BridgeCore(SerialLink(emu.where, 115200, 0.1), lim), 200.0))
        assert bridge.configure() == "" and bridge.state is Lifecycle.INACTIVE
        assert bridge.activate() == "" and bridge.state is Lifecycle.ACTIVE
        with Feeder(bridge) as feed:
            feed.command = CMD
            assert wait_for(lambda: (s := pressure_sets(emu.entries())) and s[-1]["args"] == [40000] * 3, 5.0)
            t_err = time.monotonic()
            assert bridge.error() == ""
            assert bridge.state is Lifecycle.UNCONFIGURED and bridge.runner is None
            time.sleep(0.3)
        after = commands(emu.entries(), after=t_err)
        # (a SET already on the wire when the error came may land just before the vent; nothing after it)
        assert [e["verb"] for e in after if e["verb"] != "SET"] == ["VENT"] and after[-1]["verb"] == "VENT", after
        assert bridge.ignored_unconfigured > 10
        assert bridge.submit(CMD).reason.startswith("not configured")
    missing = ManagedBridge(
        lambda: BridgeRunner(BridgeCore(SerialLink(str(tmp_path / "nothing")), lim), 200.0), open_timeout=0.5
    )
    why = missing.configure()
    assert "did not answer" in why and missing.state is Lifecycle.UNCONFIGURED and missing.runner is None


def test_bringup_runs_the_bridge_when_a_bridge_parameter_is_set(repo):
    """``softarm bringup``'s node parameters: a bridge.* parameter adds the managed bridge, driven to active (or
    inactive on request), and puts the plant on the measured pressures unless the scenario says otherwise; without
    one there is no bridge in the graph."""
    from softarm_ros.graph import node_parameters

    scenario = repo / "config" / "scenarios" / "hil_setpoint.yaml"
    assert "regulator_bridge" not in node_parameters(scenario)
    params = node_parameters(scenario, sets=["bridge.port=/tmp/regulators"])
    assert params["regulator_bridge"] == {"bridge.port": "/tmp/regulators", "bridge.autostart": "active"}
    assert params["simulator"]["simulator.input"] == "pressure_measured"
    # its first answer (to S_0, answered once) waits for the bridge's match: the simulator's clock waits for it applied
    assert params["controller"]["controller_node.wait_for_subscriber"] == "regulator_bridge"
    by_hand = node_parameters(scenario, sets=["simulator.input=pressure_measured"])  # docs/hil.md's by-hand block
    assert by_hand["controller"]["controller_node.wait_for_subscriber"] == "regulator_bridge"
    held = node_parameters(
        scenario, sets=["bridge.port=/tmp/regulators", "bridge.autostart=inactive", "simulator.input=pressure_cmd"]
    )
    assert held["regulator_bridge"]["bridge.autostart"] == "inactive"
    assert held["simulator"]["simulator.input"] == "pressure_cmd"
    assert held["controller"].get("controller_node.wait_for_subscriber", "") == ""  # on the commands: no wait

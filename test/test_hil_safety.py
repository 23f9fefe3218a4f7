"""Safety tests that can fail (issue 11): each one was run once with its safety code removed and failed, then the
code was restored (the docstrings say which line and how it failed).

The device is the real emulator over a real pty (its own process); its log of every line it received is the
independent record of what reached the "device".
"""

from __future__ import annotations

import signal
import time

import pytest
import rclpy
from hil_util import Feeder, bridge_node, commands, emulator, pressure_sets, wait_for
from test_hil_bridge import NICE, Probe

from softarm_ros.hil import BridgeCore, BridgeRunner, SafetyLimits, SerialLink
from softarm_ros.hil.protocol import STATUS_LIMIT

P_MAX, SLEW = 100e3, 2e6
DEVICE_MAX = 50e3  # the device's own maximum, below bridge.p_max


def test_every_set_is_at_most_the_device_maximum(tmp_path):
    """The emulator at --p-max 50 kPa below bridge.p_max = 100 kPa, commands of 80 and 95 kPa (valid for the bridge):
    every SET the device receives is at most its maximum (none refused with ERR RANGE), the chambers sit at it.

    Removed once each, both failed: the output clamp in BridgeCore.step (``np.clip(self._output, 0.0,
    self._p_limit, ...)``): SETs of 50.4-80.5 kPa arrived, refused by the device; the device's reported maximum
    ignored (``self._p_limit = min(self.limits.p_max, dev_max) ...`` made ``self.limits.p_max``): SETs of up to
    82.9 kPa arrived, refused, until the bridge counted the device lost."""
    cmd = [80e3, 95e3, 20e3]
    with emulator(tmp_path, "--p-max", f"{DEVICE_MAX:g}") as emu:
        lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=0.5)
        runner = BridgeRunner(BridgeCore(SerialLink(emu.where, 115200, 0.1), lim), 200.0)
        with runner, Feeder(runner) as feed:
            assert wait_for(lambda: runner.core.state.value == "vented", 10.0), runner.core.snapshot()
            assert runner.core.device_info.p_max == DEVICE_MAX
            feed.command = cmd
            # the ramp takes 95 kPa / 2 MPa/s ~ 50 ms: wait for 40 SETs at the clamped values
            assert wait_for(
                lambda: (
                    len([e for e in pressure_sets(emu.entries()) if e["args"] == [DEVICE_MAX, DEVICE_MAX, 20e3]]) >= 40
                ),
                10.0,
            ), commands(emu.entries())[-3:]
            snap = runner.core.snapshot()
        sets = commands(emu.entries(), "SET")
    over = [e for e in sets if max(e["args"]) > DEVICE_MAX]
    assert not over, over[:3]
    assert all(e["valid"] for e in sets)
    assert snap["device_errors"] == 0 and snap["accepted"] > 40, snap
    last = next(e for e in reversed(commands(emu.entries())) if e["verb"] == "SET")
    assert last["args"] == [DEVICE_MAX, DEVICE_MAX, 20e3]


def test_watchdog_vents_on_the_first_cycle_past_its_timeout(tmp_path):
    """An injected clock, 5 ms device cycles, watchdog 0.2 s: the cycle at exactly 0.200 s after the last command
    still sends SET, the next one (0.205 s) sends VENT; no deadline slack is involved.

    With the watchdog's comparison changed it failed: ``now - self._last_cmd > self.limits.watchdog`` made
    ``> 1.4 * self.limits.watchdog`` (40 % late): VENT at k = 56 (0.280 s), 15 cycles late; made ``>=`` (one cycle
    early): VENT at k = 40.
    """
    ticks = [-20]

    def clock() -> float:
        return ticks[0] / 200.0  # exact multiples of 5 ms; the last command at k = 0, k / 200 == 0.2 at k = 40

    lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=0.2)
    sent: dict[int, str] = {}
    with emulator(tmp_path) as emu:
        core = BridgeCore(SerialLink(emu.where, 115200, 0.5), lim, clock=clock)
        try:
            core.step()
            assert core.state.value == "vented"
            for k in range(-19, 200):
                ticks[0] = k
                if k <= 0:  # commands for 0.1 s, the last one at t = 0, then none
                    assert core.submit([30e3, 30e3, 30e3]).accepted
                n = len(commands(emu.entries()))
                core.step()
                new = commands(emu.entries())[n:]
                assert len(new) == 1, new
                sent[k] = new[0]["verb"]
                if new[0]["verb"] == "VENT":
                    break
        finally:
            assert core.shutdown()
    vent_at = max(sent)
    assert sent[vent_at] == "VENT" and all(v == "SET" for k, v in sent.items() if k < vent_at), sent
    # 0.200 s after the last command (k = 40) is not past the timeout; k = 41 (0.205 s) is, and vents
    assert vent_at == 41, (vent_at, [sent[k] for k in range(36, vent_at + 1)])
    assert core.snapshot()["watchdog_vents"] == 1


@pytest.mark.parametrize(
    "device, bridge_sets", [(None, 0.0), (0.0, 0.3)], ids=["device-default-0.5s", "bridge-sets-0.3s-at-configure"]
)
def test_the_device_vents_by_itself_when_the_bridge_is_killed(tmp_path, ros_domain, device, bridge_sets):
    """SIGKILL the bridge node while it commands 40 kPa: the emulated device vents by itself within its link
    timeout of the last valid request (its default 0.5 s; or, with the device's own timeout off, the 0.3 s the bridge
    set with LINK when it was configured), and reads < 1 % a ramp later.

    With the emulator's default link timeout set back to 0 (``DEFAULT_LINK_TIMEOUT``) the first case failed: the
    device stayed at 40 kPa, no vent; with the LINK request removed from BridgeCore._try_connect
    (``self._set_device_link_timeout()``) the second case failed (no LINK reached the device)."""
    lt = 0.5 if device is None else bridge_sets
    emu_args = () if device is None else ("--link-timeout", f"{device:g}")
    params = {
        "bridge.port": "",
        "bridge.rate": 100.0,
        "bridge.p_max": P_MAX,
        "bridge.watchdog_timeout": 1.0,
        "bridge.reply_timeout": 0.25,  # as in the HIL loop: fewer reconnects on a loaded machine
        "bridge.device_link_timeout": bridge_sets,
        "bridge.autostart": "active",
        "bridge.diagnostics_rate": 20.0,
    }
    with (
        emulator(tmp_path, *emu_args, nice=NICE) as emu,
        rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])),
    ):
        probe = Probe()
        try:
            with bridge_node(
                ros_domain, {**params, "bridge.port": emu.where}, tmp_path / "bridge.log", nice=NICE
            ) as proc:
                probe.command = [40e3, 40e3, 40e3]
                assert probe.spin_until(lambda: probe.measured and min(probe.measured[-1][1]) > 39e3, 30.0), (
                    tmp_path / "bridge.log"
                ).read_text()
                # LINK at every open (a reconnect on a loaded machine sends it again), none when the bridge leaves it
                links = [e["args"] for e in commands(emu.entries(), "LINK")]
                assert (
                    (links and set(map(tuple, links)) == {(int(bridge_sets * 1000),)}) if bridge_sets else not links
                ), links
                proc.send_signal(signal.SIGKILL)
                proc.wait(5)
                t_kill = time.monotonic()
                vent = wait_for(
                    lambda: [e for e in emu.entries() if e.get("fault") == "device_watchdog_vent"], lt + 5.0
                )
        finally:
            probe.close()
        assert vent, commands(emu.entries())[-3:]
        log = emu.entries()
        last_valid = [e for e in commands(log) if e["valid"] and e["t"] < vent[0]["t"]][-1]
        assert last_valid["verb"] == "SET" and last_valid["args"] == [40000, 40000, 40000]
        after = vent[0]["t"] - last_valid["t"]
        # never early; late by at most the device's 10 ms poll and a few ms of scheduling
        assert lt <= after <= lt + 0.05, (after, lt)
        assert vent[0]["t"] - t_kill <= lt + 0.05
        # the device itself, asked afterwards over its pty: vented, at < 1 % of 40 kPa
        link = SerialLink(emu.where)
        link.open()
        try:
            reading = wait_for(lambda: (m := link.read()) and max(m.pressures) < 400.0 and m, 1.0, period=0.02)
        finally:
            link.close()
        assert reading and not reading.status & STATUS_LIMIT, reading
    print(f"\ndevice vented {after * 1e3:.1f} ms after the last request (link timeout {lt:g} s)")


def test_link_verb_sets_the_timeout_and_out_of_range_is_refused(tmp_path):
    """LINK over the pty: accepted and in force (the device vents that long after the last request); 70000 ms is
    ERR RANGE and changes nothing."""
    from softarm_ros.errors import DeviceError

    with emulator(tmp_path, "--link-timeout", "0", nice=NICE) as emu:
        link = SerialLink(emu.where, 115200, 0.5)
        link.open()
        try:
            link.set_link_timeout(0.1)
            link.set_pressures([20e3, 20e3, 20e3])
            t_set = time.monotonic()
            with pytest.raises(DeviceError, match="RANGE"):
                link._measurement("LINK", (70000,))
        finally:
            link.close()
        vent = wait_for(lambda: [e for e in emu.entries() if e.get("fault") == "device_watchdog_vent"], 2.0)
        assert vent and vent[0]["link_timeout"] == 0.1
        last = [e for e in commands(emu.entries()) if e["valid"] and e["t"] < vent[0]["t"]][-1]
        assert last["verb"] == "SET" and last["t"] <= t_set  # the refused LINK did not feed the device's watchdog
        assert 0.1 <= vent[0]["t"] - last["t"] <= 0.15, vent[0]["t"] - last["t"]  # its 10 ms poll, a little load

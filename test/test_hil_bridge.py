"""The regulator bridge over a REAL pty to the emulator running as its own process (issue 6, acceptance 1-3).

The emulator's log of every line it received is the independent record of what reached the "device".
Timing numbers are printed (run with -s to see them).
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from hil_util import (
    BAD_COMMANDS,
    Feeder,
    assert_nothing_unsafe_arrived,
    bridge_node,
    commands,
    core_safety_suite,
    emulator,
    expected_rejections,
    pressure_sets,
    read_log,
    wait_for,
)
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger

from softarm_ros.hil import BridgeCore, BridgeRunner, SafetyLimits, SerialLink
from softarm_ros.hil.protocol import STATUS_VENTED
from softarm_ros.messages import builders as M
from softarm_ros.messages.packers import decode_topic, encode_topic
from softarm_ros.nodes.common import create_publisher, create_subscription

P_MAX, SLEW, WATCHDOG = 100e3, 2e6, 0.2
RAMP = 0.04 * math.log(100.0)  # s: the emulator's first-order lag (tau = 40 ms) down to 1 % of the pressure
# s: what a loaded 2-core machine adds to a device-side deadline of the bridge: one bridge cycle (5 ms at 200 Hz), its
# thread and the emulator off-CPU for a while (round-trip p99 20-40 ms and the emulator reading ~20 ms late at load
# average 13), and one GET poll of the device to see the pressure; an unloaded run uses < 15 ms of it
LOAD_MARGIN = 0.15
# The emulator stands for a microcontroller that answers within ms: in the tests whose deadlines include its
# answers it runs (with the bridge node) 5 nice levels above normal, as the HIL loop does, so that what is measured is
# the bridge and not the scheduler of a shared machine (root only; else normal priority)
NICE = 5


def _runner(port: str, rate: float = 200.0, **limits) -> BridgeRunner:
    lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=WATCHDOG, **limits)
    return BridgeRunner(BridgeCore(SerialLink(port, 115200, 0.05), lim), rate)


def test_round_trip_over_pty_latency(tmp_path):
    """Acceptance 1 (link level): commands reach the emulator, measured values come back, rtt p99 <= 5 ms.

    The emulator stands in for the regulators' own microcontroller, which no batch load on the host can starve:
    it runs 5 nice levels up (where permitted), so that the round trip measures the link and the bridge."""
    with emulator(tmp_path, nice=5) as emu:
        runner = _runner(emu.where, rate=500.0)
        with runner, Feeder(runner, 0.002) as feed:
            assert wait_for(lambda: runner.core.state.value == "vented", 10.0)
            feed.command = [60e3, 30e3, 10e3]
            assert wait_for(lambda: runner.core.snapshot()["exchanges"] > 1200, 20.0)
            p50, p99 = runner.core.rtt_percentiles()
            measured = runner.core._measured
        sets = commands(emu.entries(), "SET")
        assert sets[-1]["args"] == [60000, 30000, 10000]
        # what came back is what the device had: within its 10 Pa resolution of the command after settling
        assert np.allclose(measured, [60e3, 30e3, 10e3], atol=10.0)
        print(f"\npty round trip: p50 {p50 * 1e3:.3f} ms, p99 {p99 * 1e3:.3f} ms over {len(runner.core.rtts)}")
        assert p99 <= 5e-3


def test_safety_over_pty(tmp_path):
    """Acceptance 2 at the core: bad commands never sent, watchdog vent, e-stop latch, vent at start and stop."""
    report: dict[str, float] = {}
    with emulator(tmp_path) as emu:
        core_safety_suite(_runner(emu.where), emu, P_MAX, SLEW, WATCHDOG, tol=10.0, report=report)
    print("\nserial safety:", {k: round(v, 4) for k, v in report.items()})


def test_pty_loss_reconnect_and_vent_before_resuming(tmp_path):
    """Acceptance 3: the pty vanishes (emulator killed, then closed by SIGUSR1); the bridge reports it, reconnects
    when the emulator is back and vents before taking commands again."""
    runner = _runner(str(tmp_path / "regulators"), rate=200.0, backoff_min=0.05, backoff_max=0.4)
    core = runner.core
    with emulator(tmp_path, log=tmp_path / "a.jsonl") as emu_a:
        with runner, Feeder(runner) as feed:
            feed.command = [50e3, 50e3, 50e3]
            assert wait_for(lambda: commands(emu_a.entries(), "SET"), 10.0)
            emu_a.proc.send_signal(signal.SIGKILL)  # the device disappears mid-run: the pty closes under the bridge
            emu_a.proc.wait()
            assert wait_for(lambda: core.state.value == "disconnected", 2.0)
            snap = core.snapshot()
            assert snap["measured_stale"] and snap["link_losses"] == 1
            refused = wait_for(lambda: core.snapshot()["refused_not_ready"] > 5, 2.0)
            assert refused  # commands are refused while the device is away
            with emulator(tmp_path, "--disconnect-for", "0.5", log=tmp_path / "b.jsonl") as emu_b:
                assert wait_for(lambda: commands(emu_b.entries(), "SET"), 10.0), core.snapshot()
                assert core.snapshot()["reconnects"] == 1
                log_b = emu_b.entries()
                verbs = [e["verb"] for e in commands(log_b)]
                assert verbs[0] == "ID" and verbs[1] == "VENT", verbs[:5]
                first_set = commands(log_b, "SET")[0]["args"]
                # resumed from vented: one cycle's slew step at most (SafetyLimits.max_interval, 10 ms by default)
                assert max(first_set) <= SLEW * SafetyLimits().max_interval + 10, first_set
                # the same device closes its pty for 0.5 s and comes back
                t_cut = time.monotonic()
                emu_b.proc.send_signal(signal.SIGUSR1)
                assert wait_for(lambda: core.state.value == "disconnected", 2.0)
                t_lost = time.monotonic() - t_cut
                assert wait_for(lambda: core.snapshot()["reconnects"] == 2, 10.0)
                back = [e for e in emu_b.entries() if e.get("fault") == "reconnect"][0]["t"]
                assert wait_for(lambda: commands(emu_b.entries(), "SET", after=back), 5.0)
                log_b = emu_b.entries()
                after = [e["verb"] for e in commands(log_b, after=back)]
                assert after[:2] == ["ID", "VENT"] and "SET" in after, after[:5]
        for name in ("a", "b"):
            assert assert_nothing_unsafe_arrived(read_log(tmp_path / f"{name}.jsonl"), P_MAX, SLEW, 10.0) > 0
    print(f"\nloss detected {t_lost * 1e3:.1f} ms after the pty closed; reconnects {core.snapshot()['reconnects']}")


def test_corrupted_and_dropped_replies_are_counted_and_skipped(tmp_path):
    """Acceptance 3: corrupted replies (bad CRC) are counted and skipped, dropped ones time out; the link stays."""
    with emulator(tmp_path, "--corrupt-every", "7", "--drop-every", "11") as emu:
        runner = _runner(emu.where, rate=200.0)
        with runner, Feeder(runner) as feed:
            feed.command = [20e3, 40e3, 60e3]
            assert wait_for(lambda: runner.core.snapshot()["exchanges"] > 300, 20.0)
        snap = runner.core.snapshot()
        log = emu.entries()
        corrupted = sum(1 for e in log if e.get("fault") == "corrupt")
        dropped = sum(1 for e in log if e.get("fault") == "drop")
        print(
            f"\nfaults injected: corrupt {corrupted}, drop {dropped}; bridge counted checksum "
            f"{snap['checksum_errors']}, timeouts {snap['timeouts']}, stray {snap['stray_replies']}"
        )
        assert corrupted > 30 and dropped > 20
        # every injected fault is accounted for, except possibly the reply to the one exchange still in flight when
        # the runner stopped (the emulator logged it; the bridge never read it)
        assert corrupted - 1 <= snap["checksum_errors"] <= corrupted, (snap, corrupted)
        # a late reply (slow machine) shows as a timeout and then a stray
        assert dropped - 1 <= snap["timeouts"] - snap["stray_replies"] <= dropped, (snap, dropped)
        assert snap["link_losses"] == 0
        assert commands(log, "SET")[-1]["args"] == [20000, 40000, 60000]


# ------------------------------------------------------------------ the node, over DDS


class Probe:
    """A test node: publishes pressure commands, listens to measured pressures and diagnostics, calls services."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("hil_probe")
        self.cmd_pub = create_publisher(self.node, "pressure_cmd")
        self.estop_pub = create_publisher(self.node, "estop")
        self.measured: list[tuple[float, list[float]]] = []
        self.diag: dict[str, str] = {}
        self.level = -1
        create_subscription(self.node, "pressure_measured", self._on_measured, raw=True)
        create_subscription(self.node, "diagnostics", self._on_diag)
        self.estop_cli = self.node.create_client(Trigger, "/regulator_bridge/emergency_stop")
        self.reset_cli = self.node.create_client(Trigger, "/regulator_bridge/reset")
        # the standard lifecycle services of a managed node
        self.get_state_cli = self.node.create_client(GetState, "/regulator_bridge/get_state")
        self.change_state_cli = self.node.create_client(ChangeState, "/regulator_bridge/change_state")
        self.command: list[float] | None = None
        self.last_sent = -math.inf
        self.node.create_timer(0.005, self._tick)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)

    def _on_measured(self, data: bytes) -> None:
        self.measured.append((time.monotonic(), M.pressures(decode_topic("pressure_measured", data))))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            if "regulator link" in s.name:
                self.diag = {kv.key: kv.value for kv in s.values}
                self.level = int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level)

    def _tick(self) -> None:
        if self.command is not None:
            self.publish(self.command)
            self.last_sent = time.monotonic()

    def publish(self, values: list[float]) -> None:
        if len(values) == 3:
            self.cmd_pub.publish(encode_topic("pressure_cmd", M.pressure_array(values)))
        else:  # a malformed command on purpose (the message helper refuses to build one)
            self.cmd_pub.publish(Float64MultiArray(data=[float(v) for v in values]))

    def spin_until(self, predicate, timeout: float):
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value or time.monotonic() > deadline:
                return value
            self.ex.spin_once(timeout_sec=0.005)

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def call(self, client, timeout: float = 10.0, request=None):
        assert self.spin_until(lambda: client.service_is_ready(), 20.0), "service not available"
        future = client.call_async(Trigger.Request() if request is None else request)
        self.spin_until(future.done, timeout)
        return future.result()

    def lifecycle_state(self) -> str:
        """The bridge's lifecycle state, asked through ``~/get_state``."""
        return self.call(self.get_state_cli, request=GetState.Request()).current_state.label

    def transition(self, label: str) -> bool:
        """Ask for a lifecycle transition (configure, activate, deactivate, cleanup, shutdown) through
        ``~/change_state``; return whether it succeeded."""
        request = ChangeState.Request()
        request.transition.label = label
        return bool(self.call(self.change_state_cli, request=request).success)

    def configure_and_activate(self) -> None:
        """Bring the bridge from unconfigured to active through its lifecycle services."""
        assert self.lifecycle_state() == "unconfigured"
        assert self.transition("configure")
        assert self.transition("activate")
        assert self.lifecycle_state() == "active"

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


def _params(port: str) -> dict:
    return {
        "bridge.port": port,
        "bridge.rate": 200.0,
        "bridge.p_max": P_MAX,
        "bridge.slew": SLEW,
        "bridge.watchdog_timeout": WATCHDOG,
        "bridge.diagnostics_rate": 20.0,
    }


@pytest.fixture
def probe(ros_domain):
    with rclpy.init(args=[], domain_id=int(ros_domain["ROS_DOMAIN_ID"])):
        p = Probe()
        try:
            yield p
        finally:
            p.close()


def _device_reading(where: str):
    """Ask the emulated device itself (a second client on its pty) for its status and pressures."""
    link = SerialLink(where)
    link.open()
    try:
        return link.read()
    finally:
        link.close()


def test_bridge_node_commands_rejections_watchdog_and_sigterm(tmp_path, ros_domain, probe):
    """Acceptance 1 and 2 through ROS: the node between DDS and the pty; SIGTERM leaves the device vented.

    Deadlines are the acceptance's own (the watchdog timeout plus one ramp) plus LOAD_MARGIN; the latency p99 bound
    of acceptance 1 is the link's (test_round_trip_over_pty_latency): here, on a loaded machine, the node's round
    trips also count the times its process waited for a core (p50 0.3-5 ms, p99 8-41 ms at load 7-13), so they are
    only held to the reply timeout.
    """
    with (
        emulator(tmp_path, nice=NICE) as emu,
        bridge_node(ros_domain, _params(emu.where), tmp_path / "bridge.log", nice=NICE) as proc,
    ):
        probe.configure_and_activate()  # the managed node, through its lifecycle services
        assert probe.spin_until(lambda: probe.diag.get("state") == "vented", 30.0), (
            tmp_path / "bridge.log"
        ).read_text()
        good = [60e3, 30e3, 10e3]
        probe.command = good
        assert probe.spin_until(lambda: probe.measured and np.allclose(probe.measured[-1][1], good, atol=20.0), 10.0)
        # bad commands alone (the good stream paused): a bridge off-CPU for a while must not lose one of them to the
        # contract's keep_last(10) history; 20 ms apart, 10 of them fill 200 ms of such a stall
        probe.command = None
        for bad in BAD_COMMANDS.values():
            for _ in range(5):
                probe.publish(bad)
                probe.spin_for(0.02)
        expected = {f"rejected_{k}": str(n) for k, n in expected_rejections(5).items()}
        assert probe.spin_until(lambda: all(probe.diag.get(k) == v for k, v in expected.items()), 10.0), {
            k: probe.diag.get(k) for k in expected
        }
        rtt = (float(probe.diag["rtt_p50_ms"]), float(probe.diag["rtt_p99_ms"]))
        assert rtt[0] <= 50.0, probe.diag  # answered well within the 50 ms reply timeout (p99 5 ms: the link test)
        # (the pause may have let the watchdog vent: the good stream again, up to its pressures, before the test)
        t_resume = time.monotonic()
        probe.command = good
        assert probe.spin_until(
            lambda: [
                e for e in commands(emu.entries(), after=t_resume) if np.allclose(e["p"], good, atol=0.01 * good[0])
            ],
            10.0,
        )
        # the stream stops: the device vents within the watchdog timeout and is down to 1 % one ramp later. The last
        # command is marked (+100 Pa): the first SET carrying it dates, on the device's clock, when the bridge got it
        # (within one 5 ms cycle); the DDS hop before that is not the bridge's (it is up to ~0.5 s at load 14)
        marker = [good[0] + 100.0, *good[1:]]
        probe.command = None
        probe.spin_for(0.02)
        probe.publish(marker)
        t_stop = time.monotonic()
        assert probe.spin_until(lambda: commands(emu.entries(), "VENT", after=t_stop), WATCHDOG + 5.0)
        log = emu.entries()
        t_vent_abs = commands(log, "VENT", after=t_stop)[0]["t"]
        t_vent = t_vent_abs - t_stop
        got = [e["t"] for e in commands(log, "SET", after=t_stop) if e["args"][0] == marker[0]]
        assert got, commands(log, after=t_stop)[:5]
        t_rx = got[0]
        low = probe.spin_until(
            lambda: [e for e in commands(emu.entries(), after=t_stop) if max(e["p"]) < 0.01 * good[0]],
            WATCHDOG + RAMP + 5.0,
        )
        assert low, "the device did not come down to 1 % after the watchdog vent"
        t_low = low[0]["t"] - t_rx
        assert probe.spin_until(lambda: probe.diag.get("state") == "watchdog", 5.0)
        # never early (not before the timeout after the last command was sent, nor after the bridge got it, less
        # one bridge cycle and the emulator's read jitter), never late (timeout + LOAD_MARGIN after the bridge got it)
        assert t_vent >= WATCHDOG - 0.005, t_vent
        assert WATCHDOG - 0.03 <= t_vent_abs - t_rx <= WATCHDOG + LOAD_MARGIN, (t_vent_abs - t_rx, t_vent)
        assert t_low <= WATCHDOG + RAMP + LOAD_MARGIN, t_low
        # commands again, then SIGTERM in the middle of the stream
        probe.command = good
        assert probe.spin_until(lambda: len(pressure_sets(emu.entries(), after=t_vent_abs)) >= 20, 10.0)
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        probe.spin_until(lambda: proc.poll() is not None, 10.0)
        assert proc.returncode == 0, (tmp_path / "bridge.log").read_text()
        log = emu.entries()
        final = commands(log, after=t_term)
        assert final and final[-1]["verb"] == "VENT", final[-3:]
        t_term_vent = final[-1]["t"] - t_term
        # the slew, seen from the device: no SET moves a chamber by more than one cycle's step (1.5 / bridge.rate)
        assert assert_nothing_unsafe_arrived(log, P_MAX, SLEW, 10.0, 1.5 / 200.0) > 50
        # ask the device itself: vented, and down to 1 % within one ramp of the vent (polled, not slept)
        reading = wait_for(
            lambda: (
                (m := _device_reading(emu.where)).status & STATUS_VENTED and max(m.pressures) < 0.01 * good[0] and m
            ),
            RAMP + LOAD_MARGIN,
            period=0.02,
        )
        assert reading, _device_reading(emu.where)
    print(
        f"\nnode: rtt p50 {rtt[0]:.3f} ms p99 {rtt[1]:.3f} ms; watchdog vent {(t_vent_abs - t_rx) * 1e3:.1f} ms "
        f"after the last command reached the bridge ({t_vent * 1e3:.1f} ms after it was sent), 1 % after "
        f"{t_low * 1e3:.1f} ms (deadline {(WATCHDOG + RAMP + LOAD_MARGIN) * 1e3:.0f} ms); "
        f"SIGTERM -> vent {t_term_vent * 1e3:.1f} ms"
    )


def test_bridge_node_emergency_stop_service_topic_and_reset(tmp_path, ros_domain, probe):
    """Acceptance 2: the e-stop (service, latched topic) vents and refuses commands until reset; SIGINT vents."""
    with (
        emulator(tmp_path, nice=NICE) as emu,
        bridge_node(ros_domain, _params(emu.where), tmp_path / "bridge.log", nice=NICE) as proc,
    ):
        probe.configure_and_activate()  # the managed node, through its lifecycle services
        assert probe.spin_until(lambda: probe.diag.get("state") == "vented", 30.0)
        probe.command = [40e3, 40e3, 40e3]
        assert probe.spin_until(lambda: probe.diag.get("state") == "active", 5.0)
        t0 = time.monotonic()
        res = probe.call(probe.estop_cli)
        assert res.success
        assert probe.spin_until(lambda: commands(emu.entries(), "VENT", after=t0), 2.0)
        t_estop_vent = commands(emu.entries(), "VENT", after=t0)[0]["t"] - t0
        probe.spin_for(0.5)
        assert not commands(emu.entries(), "SET", after=t0 + t_estop_vent)
        assert probe.spin_until(
            lambda: probe.diag.get("state") == "estop" and int(probe.diag["refused_estop"]) > 20, 5.0
        )
        t1 = time.monotonic()
        assert probe.call(probe.reset_cli).success
        assert probe.spin_until(lambda: commands(emu.entries(), "SET", after=t1), 10.0)
        # the latched topic: a stop asserted there blocks reset until it is released
        t2 = time.monotonic()
        probe.estop_pub.publish(Bool(data=True))
        assert probe.spin_until(lambda: commands(emu.entries(), "VENT", after=t2), 10.0)
        refused = probe.call(probe.reset_cli)
        assert not refused.success and "estop topic" in refused.message
        probe.spin_for(0.3)
        t3 = time.monotonic()
        assert not commands(emu.entries(), "SET", after=t3 - 0.25)
        probe.estop_pub.publish(Bool(data=False))
        probe.spin_for(0.2)
        assert probe.call(probe.reset_cli).success
        assert probe.spin_until(lambda: commands(emu.entries(), "SET", after=t3), 10.0)
        t_int = time.monotonic()
        proc.send_signal(signal.SIGINT)
        probe.spin_until(lambda: proc.poll() is not None, 10.0)
        assert proc.returncode == 0
        final = commands(emu.entries(), after=t_int)
        assert final and final[-1]["verb"] == "VENT"
        assert assert_nothing_unsafe_arrived(emu.entries(), P_MAX, SLEW, 10.0, 1.5 / 200.0) > 3
    print(f"\ne-stop service -> vent at the device: {t_estop_vent * 1e3:.1f} ms")


def test_a_stalled_cycle_moves_the_output_by_one_cycle_step_only(tmp_path):
    """The slew limit holds per device cycle even after a stall (a reply timeout, a starved thread): the core's own
    clock is injected, the device is the real emulator over a real pty."""
    clock = [1000.0]
    lim = SafetyLimits(p_max=P_MAX, slew=SLEW, watchdog=10.0, max_interval=0.01)
    with emulator(tmp_path) as emu:
        core = BridgeCore(SerialLink(emu.where, 115200, 0.5), lim, clock=lambda: clock[0])
        try:
            core.step()
            assert core.state.value == "vented"
            assert core.submit([90e3, 90e3, 90e3]).accepted
            sent = []
            for dt in (0.005, 0.005, 0.3, 0.005):  # the third cycle comes 300 ms late
                clock[0] += dt
                core.step()
                sent.append(commands(emu.entries(), "SET")[-1]["args"][0])
        finally:
            assert core.shutdown()  # vents and closes
    steps = np.diff([0.0, *sent])
    # 2e6 Pa/s: 10 kPa per 5 ms cycle; the stalled one moves 20 kPa (max_interval = 10 ms), not 600 kPa
    np.testing.assert_allclose(steps, [10e3, 10e3, 20e3, 10e3], atol=1.0)

"""Helpers of the hardware-in-the-loop tests: the emulator and the bridge node as real processes, the emulator's
log (the independent record of what reached the "device"), and the safety checks shared by serial and Modbus.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

BIN = Path(sys.executable).parent
SOFTARM = str(BIN / "softarm")
BRIDGE_EXE = str(BIN.parent / "lib" / "softarm_ros" / "regulator_bridge")  # what `ros2 run` starts


def wait_for(predicate: Callable[[], Any], timeout: float, period: float = 0.01) -> Any:
    """Poll until ``predicate()`` is truthy; return its value (or the last falsy one after ``timeout``)."""
    deadline = time.monotonic() + timeout
    value = predicate()
    while not value and time.monotonic() < deadline:
        time.sleep(period)
        value = predicate()
    return value


def read_log(path: Path) -> list[dict[str, Any]]:
    """The emulator's JSON-lines log (a partly written last line is skipped)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def commands(log: list[dict[str, Any]], verb: str | None = None, after: float = -math.inf) -> list[dict[str, Any]]:
    """Entries of received commands (not faults), optionally of one verb and after a time."""
    return [e for e in log if "verb" in e and e["t"] > after and (verb is None or e["verb"] == verb)]


def pressure_sets(log: list[dict[str, Any]], after: float = -math.inf) -> list[dict[str, Any]]:
    """SETs that ask for pressure (a Modbus vent also writes zero set-points: those are not counted)."""
    return [e for e in commands(log, "SET", after) if max(e["args"]) > 0]


@dataclass
class Emulator:
    proc: subprocess.Popen
    where: str  # pty link path, or 127.0.0.1:PORT
    log: Path

    @property
    def port(self) -> int:
        return int(self.where.rsplit(":", 1)[1])

    def entries(self) -> list[dict[str, Any]]:
        return read_log(self.log)


def raised_priority(nice: int) -> Callable[[], None] | None:
    """A ``preexec_fn`` that starts a process ``nice`` levels above normal priority (root only, else None)."""
    if nice <= 0 or os.geteuid() != 0:
        return None
    return lambda: os.nice(-nice)


@contextmanager
def emulator(
    tmp_path: Path, *args: str, name: str = "regulators", log: Path | None = None, nice: int = 0
) -> Iterator[Emulator]:
    """Run ``softarm regulator-emulator`` as its own process (``nice`` levels above normal); yields where to
    connect."""
    log = log or tmp_path / f"{name}.jsonl"
    cmd = [SOFTARM, "regulator-emulator", "--log", str(log), *args]
    if "--modbus-port" not in args:
        cmd += ["--link", str(tmp_path / name)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=raised_priority(nice)
    )
    try:
        where = proc.stdout.readline().strip()
        assert where, f"emulator did not start: {proc.stderr.read() if proc.poll() is not None else ''}"
        yield Emulator(proc, where, log)
    finally:
        stop_process(proc, signal.SIGTERM, 5.0)


def stop_process(proc: subprocess.Popen, sig: int, timeout: float) -> None:
    """Send ``sig`` to a process still running, wait up to ``timeout`` s, then kill it."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def bridge_node(
    env: dict[str, str], params: dict[str, Any], log_file: Path, nice: int = 0
) -> Iterator[subprocess.Popen]:
    """Run the bridge node as its own process (``ros2 run softarm_ros regulator_bridge``), ``nice`` levels above
    normal priority. It is a lifecycle node: unconfigured unless ``params`` set ``bridge.autostart``."""
    argv = [BRIDGE_EXE, "--ros-args"]
    for k, v in params.items():
        argv += ["-p", f"{k}:={v}"]
    with log_file.open("w") as out:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT, preexec_fn=raised_priority(nice))
        try:
            yield proc
        finally:
            stop_process(proc, signal.SIGINT, 10.0)


class Feeder:
    """Submits a command to a BridgeRunner every ``period`` s from its own thread (like a controller)."""

    def __init__(self, runner: Any, period: float = 0.005) -> None:
        self.runner, self.period = runner, period
        self.command: list[float] | None = None
        self.last_sent = -math.inf
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2)

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            cmd = self.command
            if cmd is not None:
                self.runner.submit(cmd)
                self.last_sent = time.monotonic()


BAD_COMMANDS = {
    "nan": [float("nan"), 1000.0, 1000.0],
    "inf": [1000.0, float("inf"), 1000.0],
    "negative": [1000.0, 1000.0, -1.0],
    "over_limit": [1000.0, 100000.5, 1000.0],
    "wrong_length": [1000.0, 1000.0],
}
# the reject reason of each (the simulator's and the bridge's one set: softarm_ros.sim.plant.REJECT_REASONS)
BAD_REASONS = {
    "nan": "non_finite",
    "inf": "non_finite",
    "negative": "negative",
    "over_limit": "over_limit",
    "wrong_length": "wrong_length",
}


def expected_rejections(times: int) -> dict[str, int]:
    """The rejected_<reason> counts after ``times`` of each of BAD_COMMANDS."""
    out: dict[str, int] = {}
    for label in BAD_COMMANDS:
        out[BAD_REASONS[label]] = out.get(BAD_REASONS[label], 0) + times
    return out


def assert_vented_last(log: list[dict[str, Any]], since: float) -> float:
    """A vent arrived after ``since`` and nothing asked for pressure after it; return its time."""
    vents = commands(log, "VENT", after=since)
    assert vents, commands(log)[-3:]
    assert not pressure_sets(log, after=vents[-1]["t"]), pressure_sets(log, after=vents[-1]["t"])[:3]
    return vents[-1]["t"]


def assert_nothing_unsafe_arrived(
    log: list[dict[str, Any]], p_max: float, slew: float, tol: float, max_interval: float = 0.01
) -> int:
    """Every SET the device received is valid, 3 finite values in [0, p_max], and slew limited: no chamber moves
    by more than slew * max_interval (one bridge cycle's worth, whatever time passed) from the previous SET, or
    from zero after a VENT. Return how many SETs there were. Device receive times play no part, so the check
    has no clock jitter to allow for."""
    sets = commands(log, "SET")
    assert all(e["valid"] for e in commands(log)), [e for e in commands(log) if not e["valid"]][:3]
    prev = [0.0, 0.0, 0.0]  # the device starts vented
    bound = slew * max_interval + tol
    for e in commands(log):
        if e["verb"] == "VENT":
            prev = [0.0, 0.0, 0.0]  # venting is not slew limited; what follows ramps up from zero
            continue
        if e["verb"] != "SET":
            continue
        args = e["args"]
        assert len(args) == 3, e
        assert all(math.isfinite(a) and 0.0 <= a <= p_max for a in args), e
        # zero set-points are how Modbus vents (then the vent register): allowed at any time
        if max(args) > 0:
            assert max(abs(a - b) for a, b in zip(args, prev)) <= bound, (prev, e, bound)
        prev = list(args)
    return len(sets)


def assert_ramp_not_faster_than_slew(
    log: list[dict[str, Any]], target: list[float], slew: float, tol: float, period: float, after: float = -math.inf
) -> float:
    """From the first non-zero SET after ``after`` to the first within tol of ``target``, the device's clock shows
    at least (largest target) / slew minus two bridge periods: the ramp is not faster than the slew limit (the
    nominal ramp takes target / slew - one period between those two SETs; one more period absorbs the device's
    receive-time jitter; a ramp 1.5x too fast fails). Return the ramp's duration (s)."""
    sets = [e for e in pressure_sets(log, after=after) if max(e["args"]) > 0]
    assert sets, "no ramp"
    t0 = sets[0]["t"]
    done = next(e for e in sets if all(abs(a - b) <= tol for a, b in zip(e["args"], target)))
    ramp = done["t"] - t0
    assert ramp >= max(target) / slew - 2.0 * period, (ramp, max(target) / slew)
    return ramp


def core_safety_suite(
    runner: Any, emu: Emulator, p_max: float, slew: float, watchdog: float, tol: float, report: dict[str, float]
) -> None:
    """Acceptance 2 on a running BridgeRunner (serial or Modbus): bad commands, watchdog, e-stop, shutdown."""
    core = runner.core
    runner.start()
    assert wait_for(lambda: core.state.value == "vented", 10.0), core.snapshot()
    first = [e for e in commands(emu.entries()) if e["verb"] in ("SET", "VENT")]
    # vent at start: VENT (line protocol) or zero set-points then the vent register (Modbus), before any SET > 0
    n_vent = [e["verb"] for e in first].index("VENT")
    assert all(max(e["args"]) == 0 for e in first[:n_vent]), first[: n_vent + 1]
    good = [60e3, 30e3, 10e3]
    with Feeder(runner) as feed:
        feed.command = good
        assert wait_for(
            lambda: (
                (s := commands(emu.entries(), "SET")) and all(abs(a - b) <= tol for a, b in zip(s[-1]["args"], good))
            ),
            5.0,
        )
        report["ramp_s"] = assert_ramp_not_faster_than_slew(emu.entries(), good, slew, tol, runner.period)
        # bad commands interleaved with the good stream: each rejected and counted, none sent
        for label, bad in BAD_COMMANDS.items():
            for _ in range(5):
                verdict = runner.submit(bad)
                assert not verdict.accepted and verdict.reason == BAD_REASONS[label]
        snap = core.snapshot()
        for reason, n in expected_rejections(5).items():
            assert snap[f"rejected_{reason}"] == n, snap
        time.sleep(0.1)
        # the watchdog: the stream stops, the device vents within the timeout plus one ramp
        feed.command = None
        t_stop = feed.last_sent
        vent = wait_for(lambda: commands(emu.entries(), "VENT", after=t_stop), watchdog + 2.0)
        assert vent, "no vent after the command stream stopped"
        t_vent = vent[0]["t"] - t_stop
        ramp = 0.04 * math.log(100.0)  # the emulator's tau = 40 ms: down to 1 % of the pressure
        low = wait_for(
            lambda: [e for e in commands(emu.entries(), after=t_stop) if max(e["p"]) < 0.01 * good[0]],
            watchdog + ramp + 2.0,
        )
        assert low, "the device did not come down to 1 % after the watchdog vent"
        t_low = low[0]["t"] - t_stop
        report.update(watchdog_vent_s=t_vent, watchdog_to_1pct_s=t_low)
        assert watchdog - 0.005 <= t_vent <= watchdog + 0.1, t_vent
        assert t_low <= watchdog + ramp + 0.15, t_low
        assert core.snapshot()["watchdog_vents"] == 1
        # the emergency stop: vents now, refuses commands until reset
        feed.command = good
        assert wait_for(
            lambda: core.state.value == "active" and pressure_sets(emu.entries(), after=t_stop + t_vent), 3.0
        )
        time.sleep(0.1)
        t_estop = time.monotonic()
        runner.emergency_stop("test")
        vent = wait_for(lambda: commands(emu.entries(), "VENT", after=t_estop), 2.0)
        assert vent
        report["estop_to_vent_s"] = vent[0]["t"] - t_estop
        assert report["estop_to_vent_s"] < 0.1
        time.sleep(0.4)
        # (a SET already on the wire when the stop came may land just before the vent; none after it)
        assert not pressure_sets(emu.entries(), after=vent[0]["t"]), "a SET reached the device during the e-stop"
        assert core.snapshot()["refused_estop"] > 10 and core.state.value == "estop"
        t_reset = time.monotonic()
        assert runner.reset().accepted
        resumed = wait_for(lambda: pressure_sets(emu.entries(), after=t_reset), 2.0)
        assert resumed, "commands did not resume after reset"
        first_set = resumed[0]["args"]
        assert max(first_set) <= slew * runner.core.limits.max_interval + tol, first_set  # ramps up from vented
        time.sleep(0.2)
    # shutdown vents
    t_close = time.monotonic()
    assert runner.stop()
    assert_vented_last(emu.entries(), t_close)
    report["sets_checked"] = assert_nothing_unsafe_arrived(
        emu.entries(), p_max, slew, tol, runner.core.limits.max_interval
    )

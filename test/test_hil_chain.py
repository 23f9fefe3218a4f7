"""The emulated HIL chain: the regulator emulator's dead time, and ``softarm bringup`` running the emulator itself.

trajectory -> controller -> regulator bridge -> pty -> regulator emulator (lag and dead time from ``regulator.*``)
-> measured pressures -> simulator (``simulator.input: pressure_measured``, its own regulator model not applied again)
(docs/hil.md, "The emulated chain in bringup").

References: the dead time and lag against the closed form of a delayed first-order step response,
p(t) = P (1 - exp(-(t - Td) / tau)) for t >= Td, 0 before; the plant on the measured pressures against the bare rod
engine stepped with the same pressures; the chain's recording against a first-order-plus-dead-time fit.
"""

from __future__ import annotations

import math
import re
import subprocess
import time

import numpy as np
import pytest
from hil_util import SOFTARM, commands, emulator

from softarm_ros import contract
from softarm_ros.bag.reader import BagReader
from softarm_ros.errors import ScenarioError, SoftarmError
from softarm_ros.graph import emulator_command, node_parameters, regulator_emulation
from softarm_ros.hil.emulator import RegulatorBank, RegulatorSpec
from softarm_ros.hil.transport import SerialLink
from softarm_ros.sim.scenario import scenario_from_text

TAU, DEAD = 0.03, 0.005  # s: the chain's regulators (the task's 30 ms lag and 5 ms dead time)

CHAIN = """\
duration: 3.5
description: the emulated HIL chain (test_hil_chain.py)
overrides:
  solver.dt: 0.01                 # s, the bridge's 100 Hz cycle (config/scenarios/hil_setpoint.yaml says why)
  regulator.time_constant: 0.03   # s
  regulator.dead_time: 0.005      # s
hil: {emulator: true}
controller: {k1: 20.0, k2: 20.0, c3: 0.5}   # the HIL gain set of config/scenarios/hil_setpoint.yaml
trajectory:
  type: setpoints
  start: home
  t0: 0.5
  blend: 0.3
  points:
    - {z: 0.18, hold: 1000.0}
"""
Z_SET = 0.18  # m


def _delayed_step(p_final: float, t: float, tau: float, dead: float) -> float:
    """The closed form: a step to ``p_final`` at 0 through a dead time and a first-order lag, at ``t``."""
    return 0.0 if t < dead else p_final * -math.expm1(-(t - dead) / tau)


def test_dead_time_delays_each_set_point_then_the_lag_follows_the_closed_form():
    """On an injected clock: nothing moves during the dead time, then exactly 1 - exp(-t/tau); a second set-point sent
    during the dead time switches the lag dead_time after it was sent; a vent goes through the same delay line; the
    newest set-point is what the device reports as its set-point at once."""
    bank = RegulatorBank(RegulatorSpec(tau=TAU, resolution=0.0, dead_time=0.05))
    t0 = 100.0
    bank.pressures(t0)
    bank.command([40e3, 20e3, 0.0], t0)
    assert bank.targets() == [40e3, 20e3, 0.0]
    for t in (0.0, 0.01, 0.049999):
        assert bank.pressures(t0 + t) == [0.0, 0.0, 0.0]
    for t in (0.05, 0.051, 0.06, 0.065):
        p = bank.pressures(t0 + t)
        assert p[0] == pytest.approx(_delayed_step(40e3, t, TAU, 0.05), rel=1e-9, abs=1e-9)
        assert p[1] == pytest.approx(_delayed_step(20e3, t, TAU, 0.05), rel=1e-9, abs=1e-9)
    bank.command([10e3, 20e3, 0.0], t0 + 0.07)  # reaches the lag at 0.12
    p_switch = bank.pressures(t0 + 0.12)[0]
    assert p_switch == pytest.approx(_delayed_step(40e3, 0.12, TAU, 0.05), rel=1e-9)  # still on its way to 40 kPa
    later = bank.pressures(t0 + 0.12 + TAU)[0]
    assert later == pytest.approx(10e3 + (p_switch - 10e3) * math.exp(-1.0), rel=1e-9)
    # a set-point sent while the one before is still in the delay line: each reaches the lag in its turn
    two = RegulatorBank(RegulatorSpec(tau=TAU, resolution=0.0, dead_time=0.05))
    two.command([40e3, 0.0, 0.0], t0)
    two.command([0.0, 0.0, 0.0], t0 + 0.02)  # reaches the lag at 0.07: 20 ms of rise towards 40 kPa before it
    peak = _delayed_step(40e3, 0.07, TAU, 0.05)
    assert two.pressures(t0 + 0.07)[0] == pytest.approx(peak, rel=1e-9)
    assert two.pressures(t0 + 0.07 + TAU)[0] == pytest.approx(peak * math.exp(-1.0), rel=1e-9)
    bank.vent(t0 + 0.2)
    assert bank.vented and bank.targets() == [0.0, 0.0, 0.0]
    held = bank.pressures(t0 + 0.25)  # the vent is 50 ms on its way: until then the lag goes on towards 10 and 20 kPa
    assert held[0] == pytest.approx(10e3 + (p_switch - 10e3) * math.exp(-0.13 / TAU), rel=1e-9)
    assert held[1] == pytest.approx(_delayed_step(20e3, 0.25, TAU, 0.05), rel=1e-9)
    assert bank.pressures(t0 + 0.25 + TAU)[1] == pytest.approx(held[1] * math.exp(-1.0), rel=1e-9)
    # no dead time: the set-point reaches the lag at once (the closed form of test_hil_protocol.py)
    plain = RegulatorBank(RegulatorSpec(tau=TAU, resolution=0.0))
    plain.pressures(t0)
    plain.command([40e3, 0.0, 0.0], t0)
    assert plain.pressures(t0 + 0.01)[0] == pytest.approx(40e3 * -math.expm1(-0.01 / TAU), rel=1e-9)


def test_dead_time_through_the_real_pty(tmp_path):
    """``softarm regulator-emulator --tau 0.03 --dead-time 0.05`` as its own process, a SET of 40 kPa and GETs every
    ~2 ms over its pty: the emulator's log (its own clock, the true pressure after each request) reads 0 Pa until the
    dead time has passed, then the delayed first-order step; a fit of both recovers them within its timing."""
    dead, p_set = 0.05, 40e3
    with emulator(tmp_path, "--tau", str(TAU), "--dead-time", str(dead), "--resolution", "0") as emu:
        link = SerialLink(emu.where, 115200, 0.5)
        link.open()
        try:
            link.set_pressures([p_set, 0.0, 0.0])
            end = time.monotonic() + dead + 6 * TAU
            while time.monotonic() < end:
                link.read()
                time.sleep(0.0015)
        finally:
            link.close()
        log = emu.entries()
    sets = commands(log, "SET")
    assert len(sets) == 1 and sets[0]["args"] == [p_set, 0, 0]
    t_set = sets[0]["t"]
    gets = commands(log, "GET", after=t_set)
    e = np.array([g["t"] - t_set for g in gets])
    p = np.array([g["p"][0] for g in gets])
    assert e.size >= 50 and e.max() > dead + 4 * TAU, (e.size, e.max())
    tol = 0.003  # s: the log's time is taken just after the pressure it logs (a few us idle, ms under load)
    assert np.all(p[e < dead - tol] == 0.0), "pressure rose within the dead time"
    assert np.all(p[e > dead + tol] > 0.0), "no pressure after the dead time"
    # a least-squares fit of (dead time, tau) to the samples after the step
    grid_dead = np.arange(0.03, 0.07, 0.0005)
    grid_tau = np.arange(0.02, 0.04, 0.0005)
    cost = [
        (float(np.median(np.abs(p - p_set * np.where(e >= d, -np.expm1(-(e - d) / tau), 0.0)))), d, tau)
        for d in grid_dead
        for tau in grid_tau
    ]
    best, d_fit, tau_fit = min(cost)
    print(f"\npty: dead time {d_fit * 1e3:.1f} ms, tau {tau_fit * 1e3:.1f} ms (median residual {best:.0f} Pa)")
    assert abs(d_fit - dead) <= 0.002 and abs(tau_fit - TAU) <= 0.002, (d_fit, tau_fit)
    inside = np.abs(p - np.array([_delayed_step(p_set, t, TAU, dead) for t in e])) <= p_set * tol / TAU
    assert inside.mean() >= 0.9, f"only {inside.mean():.0%} of the samples on the closed form within {tol * 1e3} ms"


def test_emulator_refuses_a_bad_dead_time():
    out = subprocess.run([SOFTARM, "regulator-emulator", "--dead-time", "-0.1"], capture_output=True, text=True)
    assert out.returncode == 2 and "--dead-time -0.1: must be in [0, 1] s" in out.stderr, out.stderr


BASE = "duration: 1.0\ncontroller: {}\ntrajectory: {type: setpoints, points: [{z: 0.18, hold: 1.0}]}\n"


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ("hil: {emulator: 1}", "hil.emulator = 1: must be"),
        ("hil: {emulator: 'yes'}", "hil.emulator = 'yes': must be"),
        ("hil: {emulate: true}", "hil: unknown key 'emulate' (allowed: emulator)"),
        ("hil: [emulator]", "hil: expected a mapping"),
    ],
)
def test_the_hil_section_is_validated(section, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        scenario_from_text(BASE + section)


def test_the_hil_section_reads_and_needs_a_closed_loop():
    assert scenario_from_text(BASE + "hil: {emulator: true}").hil_emulator is True
    assert scenario_from_text(BASE + "hil: {emulator: false}").hil_emulator is False
    assert scenario_from_text(BASE).hil_emulator is False
    with pytest.raises(ScenarioError, match="closed-loop scenario only"):
        scenario_from_text("duration: 1.0\npressure: [{t: 0.0, value: [0, 0, 0]}]\nhil: {emulator: true}\n")


def test_node_parameters_of_the_emulated_chain(tmp_path):
    """The bridge on the emulator's private link (its Python-process timeouts unless the scenario sets its own), the
    plant on the measured pressures, the controller's first answer waiting for the bridge; the emulator's options
    from regulator.*; what cannot work is refused with its reason."""
    path = tmp_path / "chain.yaml"
    path.write_text(CHAIN, encoding="utf-8")
    link = tmp_path / "regulators"
    params = node_parameters(path, emulator_link=link)
    assert params["regulator_bridge"] == {
        "bridge.port": str(link),
        "bridge.autostart": "active",
        "bridge.reply_timeout": 0.25,
        "bridge.watchdog_timeout": 0.5,
    }
    assert params["simulator"]["simulator.input"] == "pressure_measured"
    assert params["controller"]["controller_node.wait_for_subscriber"] == "regulator_bridge"
    assert params["controller"]["solver.dt"] == 0.01  # the states' grid, for its loop check (not the default 1 ms)
    own = node_parameters(path, emulator_link=link, sets=["bridge.watchdog_timeout=0.3"])
    assert own["regulator_bridge"]["bridge.watchdog_timeout"] == 0.3
    emu = regulator_emulation(path)
    assert emu is not None and (emu.tau, emu.dead_time, emu.resolution) == (TAU, DEAD, 0.0)
    faster = regulator_emulation(path, sets=["regulator.time_constant=0.01"])
    assert faster is not None and faster.tau == 0.01
    argv = emulator_command(emu, link, tmp_path / "log.jsonl", 20)
    assert argv[1:3] == ["-m", "softarm_ros.cli.regulator_emulator"]
    i = argv.index
    assert (
        argv[i("--tau") + 1] == "0.03" and argv[i("--dead-time") + 1] == "0.005" and argv[i("--link") + 1] == str(link)
    )
    assert argv[i("--priority") + 1] == "20"
    plain = tmp_path / "plain.yaml"
    plain.write_text(CHAIN.replace("hil: {emulator: true}\n", ""), encoding="utf-8")
    assert regulator_emulation(plain) is None and "regulator_bridge" not in node_parameters(plain)
    assert regulator_emulation(plain, emulate=True) is not None  # bringup --emulate-regulators
    assert "regulator_bridge" in node_parameters(plain, emulator_link=link, emulate=True)
    for kwargs, reason in (
        ({"emulator_link": link, "mode": "lockstep"}, "needs --mode realtime"),
        ({"emulator_link": link, "sets": ["bridge.port=/dev/ttyACM0"]}, "leave bridge.port unset"),
        ({"emulator_link": link, "sets": ["bridge.transport=modbus_tcp"]}, "bridge.transport must be serial"),
        ({}, "start 'softarm regulator-emulator --link PATH' yourself"),
    ):
        with pytest.raises(SoftarmError, match=re.escape(reason)):
            node_parameters(path, **kwargs)
    by_hand = node_parameters(path, sets=["bridge.port=/tmp/regulators"])  # the launch file's bridge_port:=
    assert by_hand["regulator_bridge"]["bridge.port"] == "/tmp/regulators"


def test_the_emulator_status_and_its_summary_line(tmp_path):
    """The emulator's status is its command log's counts (data, not its log text): ok with what reached it, WARN
    naming invalid requests, its own link-timeout vents and a non-zero exit; bringup's flag asks for the chain."""
    import json

    from softarm_ros.cli import build_parser
    from softarm_ros.cli.bringup import options
    from softarm_ros.graph import GraphResult, RegulatorEmulation, emulator_status

    emu = RegulatorEmulation(TAU, DEAD, 0.0)
    log = tmp_path / "regulators.jsonl"
    entries = [
        {"t": 1.0, "verb": "ID", "valid": True},
        *({"t": 1.0 + i, "verb": "SET", "args": [1000, 0, 0], "valid": True} for i in range(3)),
        {"t": 5.0, "verb": "VENT", "valid": True},
    ]
    log.write_text("".join(json.dumps(e) + "\n" for e in entries) + '{"t": 6.0, "verb"', encoding="utf-8")
    st = emulator_status(log, emu, 0)
    assert (st["sets"], st["vents"], st["invalid"], st["watchdog_vents"]) == (3, 1, 0, 0)
    line = GraphResult(0, "", {}, statuses={"regulator_emulator": st}).summary()[-1]
    assert line == "regulator_emulator: ok: 3 set-points received, 1 vents (tau 30 ms, dead time 5 ms)", line
    with log.open("a", encoding="utf-8") as fh:
        fh.write("\n" + json.dumps({"t": 7.0, "raw": "R1 x", "valid": False, "error": "syntax"}) + "\n")
        fh.write(json.dumps({"t": 8.0, "fault": "device_watchdog_vent", "p": [0, 0, 0]}) + "\n")
    bad = GraphResult(1, "", {}, statuses={"regulator_emulator": emulator_status(log, emu, 1)}).summary()[-1]
    assert bad.startswith(
        "regulator_emulator: WARN: 1 invalid requests; vented by its own link timeout 1 times; exited with status 1"
    ), bad
    assert emulator_status(tmp_path / "none.jsonl", emu, None)["sets"] == 0
    args = build_parser("bringup").parse_args(["bringup", "x.yaml", "--emulate-regulators"])
    assert options(args).emulate_regulators is True
    assert options(build_parser("bringup").parse_args(["bringup", "x.yaml"])).emulate_regulators is False


def _core(tmp_path, source: str):
    from softarm_ros import config
    from softarm_ros.sim.simulator import Simulator

    path = tmp_path / "chain.yaml"
    path.write_text(CHAIN, encoding="utf-8")
    values = config.defaults()
    for name in ("controller.yaml", "nodes.yaml"):
        values = config.validate(config.load_parameters(config.config_path(name)), base=values)
    sets = {
        "simulator.mode": "fast",
        "simulator.scenario": str(path),
        "simulator.input": source,
        "solver.dt": 0.01,
        "regulator.time_constant": TAU,
        "regulator.dead_time": DEAD,
    }

    class _Out:
        def __getattr__(self, name):
            return lambda *a, **k: None

    return Simulator(config.validate(sets, base=values), _Out()), values | sets


def test_on_measured_pressures_the_plant_does_not_lag_them_again(tmp_path):
    """The simulator on ``pressure_measured`` with regulator.time_constant and dead_time set: the rod gets the
    measured pressures as they come (its state equals the bare engine's stepped with them), where on ``pressure_cmd``
    the same regulator model lags the command (no bridge: the plant is the regulators too, and publishes their
    measured pressures)."""
    from softarm_ros.model import CosseratArm

    measured, params = _core(tmp_path, "pressure_measured")
    assert measured.plant.regulator is None and not measured.publishes_measured
    bare = CosseratArm.from_config(params)
    bare.reset(pressure=list(measured.initial_pressure), t=0.0)
    for p in (8000.0, 8000.0, 9000.0):
        got = measured.plant.step([p, p, p])
        ref = bare.step([p, p, p])
        assert np.array_equal(got.state.tip_position, ref.state.tip_position)
    commanded, _ = _core(tmp_path, "pressure_cmd")
    assert commanded.plant.regulator is not None and commanded.publishes_measured
    lagged = commanded.plant.step([8000.0] * 3)
    assert lagged.state.tip_position[2] < got.state.tip_position[2] - 1e-4  # the lag and dead time held it back


def _recorded(bag_path):
    """(wall s, 3 pressures) of the commands and the measured pressures (publish times), (sim s, z) of the tip."""
    names = {k: contract.topic(k).name for k in ("pressure_cmd", "pressure_measured", "tip_pose")}
    rows: dict[str, list] = {k: [] for k in names}
    by_name = {v: k for k, v in names.items()}
    with BagReader(bag_path) as bag:
        for m, d in bag.decoded(list(names.values())):
            key = by_name[m.topic]
            if key == "tip_pose":
                st = d["header"]["stamp"]
                rows[key].append((st["sec"] + st["nanosec"] * 1e-9, d["pose"]["position"]["z"]))
            else:
                rows[key].append((m.publish_time * 1e-9, *d["data"]))
    return (np.array(rows[k]) for k in ("pressure_cmd", "pressure_measured", "tip_pose"))


def _fit_lag(cmd: np.ndarray, meas: np.ndarray) -> tuple[float, float, float]:
    """Fit a first-order lag tau after a delay D to the measured pressures from the commands (held between messages,
    on a 0.5 ms grid); return (tau, D, RMS residual in Pa)."""
    from scipy.signal import lfilter

    h = 0.0005
    grid = np.arange(cmd[0, 0], cmd[-1, 0], h)
    idx = np.searchsorted(cmd[:, 0], grid, side="right") - 1
    u = cmd[idx, 1:]
    on = (meas[:, 0] > cmd[0, 0] + 0.2) & (meas[:, 0] < cmd[-1, 0])  # while commands come
    tm, pm = meas[on, 0], meas[on, 1:]
    best = (math.inf, 0.0, 0.0)
    for tau in np.arange(0.01, 0.0601, 0.0025):
        a = -math.expm1(-h / tau)
        for delay in np.arange(0.0, 0.0401, 0.001):
            n = int(round(delay / h))
            ud = np.vstack([np.zeros((n, 3)), u[: len(u) - n]]) if n else u
            y = lfilter([a], [1.0, a - 1.0], ud, axis=0)
            fit = np.column_stack([np.interp(tm, grid, y[:, j]) for j in range(3)])
            rms = float(np.sqrt(np.mean((pm - fit) ** 2)))
            if rms < best[0]:
                best = (rms, float(tau), float(delay))
    return best[1], best[2], best[0]


def test_bringup_runs_the_emulated_chain(tmp_path, ros_domain):
    """``softarm bringup CHAIN --record`` with ``hil: {emulator: true}``, tau 30 ms and dead time 5 ms: bringup starts
    the emulator itself (a supervised child on a private link, in the summary), the bridge on it, the plant on the
    measured pressures. From the recording: a first-order-plus-dead-time fit of measured against commanded pressures
    explains them (residual <= 2 % of their swing) with a lag tau + delay of dead_time + tau plus the bridge's
    transport (its 100 Hz cycle, a DDS hop, the pty: 0-25 ms; 5 ms below for the grid and the publish stamps' jitter);
    the tip holds its set-point within 1 mm over the last second. Measured here, loaded: lag 38-46.5 ms; tau and
    delay alone trade against each other under load (tau 22.5-42.5 ms), so only their sum is checked.

    The 5 ms dead time alone is within the transport's jitter here: test_dead_time_through_the_real_pty pins it and
    the lag against the closed form. Ideal regulators (no lag, no dead time) give 15 ms (the transport, the grid's
    floor) and fail.
    """
    scenario = tmp_path / "chain.yaml"
    scenario.write_text(CHAIN, encoding="utf-8")
    bag = tmp_path / "chain.mcap"
    proc = subprocess.run(
        [SOFTARM, "bringup", str(scenario), "--record", str(bag)],
        env=ros_domain,
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    assert "bringup: regulator emulator (tau 30 ms, dead time 5 ms)" in out, out[-3000:]
    assert "[regulator_emulator] " in out and "active: applying pressure commands" in out, out[-3000:]
    summary = re.search(r"regulator_emulator: ok: (\d+) set-points received, (\d+) vents", out)
    assert summary and int(summary.group(1)) > 100 and int(summary.group(2)) >= 1, out[-3000:]  # the last: a vent
    cmd, meas, tip = _recorded(bag)
    assert len(cmd) > 200 and len(meas) > 200 and cmd[:, 1:].max() > 5e3, (len(cmd), len(meas))
    tau, delay, rms = _fit_lag(cmd, meas)
    span = float(np.ptp(meas[:, 1:]))
    print(
        f"\nchain: measured vs commanded fit: tau {tau * 1e3:.1f} ms, delay {delay * 1e3:.1f} ms (dead time "
        f"{DEAD * 1e3:g} ms + transport), lag {(tau + delay) * 1e3:.1f} ms; residual {rms:.0f} Pa of {span:.0f} Pa"
    )
    assert rms <= 0.02 * span, (rms, span)
    assert DEAD + TAU - 0.005 <= tau + delay <= DEAD + TAU + 0.025, (tau, delay)
    z_end = tip[tip[:, 0] >= tip[-1, 0] - 1.0, 1]
    worst = float(np.max(np.abs(z_end - Z_SET)))
    print(f"chain: worst |z - z_set| over the last 1 s: {worst * 1e3:.3f} mm")
    assert tip[-1, 0] >= 3.5 - 0.011 and worst <= 1e-3, (tip[-1, 0], worst)

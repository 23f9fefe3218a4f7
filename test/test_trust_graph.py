"""Trust what a run says (issue 27, the graph's side): one run a domain, safe lock files, lost links in the exit status.

- Item 1: a second ``softarm bringup`` on a ROS_DOMAIN_ID another run holds is refused in one line (exit 2), and the
  first run's recording stays clean (each tip pose once, stamps strictly increasing).
- Item 4: the regulator emulator killed mid-run, in bringup (supervised) or outside it (the bridge's link lost):
  bringup exits non-zero and its summary names the lost link and the vent; a bridge on /dev/zero says on
  /diagnostics that its configure failed and that nothing was vented (not "the regulators are vented").
- Item 5: the domain lock files live in a private directory (0700, the user's, checked), are opened without
  following a symlink and never truncated; ``simulate --csv X --out X`` is refused in one line.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hil_util import emulator
from hypothesis import given
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st
from rosgraph_helpers import Probe, children_of, cmdline, pressure_command, write_scenario

from softarm_ros import contract, rosenv
from softarm_ros.bag.reader import BagReader
from softarm_ros.cli.common import check_distinct_files
from softarm_ros.errors import ConfigError
from softarm_ros.messages.packers import pack_setpoint
from softarm_ros.sim.compare import trust_warnings

SOFTARM = os.path.join(sys.prefix, "bin", "softarm")
LIB = Path(sys.prefix) / "lib" / "softarm_ros"
SHORT = """
duration: {duration}
controller: {{}}
trajectory: {{type: setpoints, start: home, t0: 0.1, blend: 0.3, points: [{{z: 0.18, hold: 100.0}}]}}
"""
# the HIL gain set and step of config/scenarios/hil_setpoint.yaml, on the 100 Hz grid of the bridge's cycle
HIL = """
duration: {duration}
overrides:
  solver.dt: 0.01
controller: {{k1: 20.0, k2: 20.0, c3: 0.5}}
trajectory: {{type: setpoints, start: home, t0: 0.3, blend: 0.3, points: [{{z: 0.18, hold: 1000.0}}]}}
"""


def _user_env(**extra: str) -> dict[str, str]:
    """This session's environment without the domain it chose (what a user's shell has), plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ("ROS_DOMAIN_ID", "SOFTARM_DOMAIN_LOCKED")}
    env.update(extra)
    return env


def _free_domain() -> int:
    """A domain (150-232: never drawn as a private one) that no run holds now; given back for the test to use."""
    domain = rosenv.allocate_domain_id(150, 232)
    rosenv.release_domain(domain)
    return domain


# --- item 5: the lock files --------------------------------------------------------------------------------------


@pytest.fixture
def lock_dir(tmp_path, monkeypatch):
    """A private lock directory of this test (SOFTARM_LOCK_DIR), made by rosenv itself."""
    where = tmp_path / "locks"
    monkeypatch.setenv("SOFTARM_LOCK_DIR", str(where))
    return where


def test_lock_dir_is_made_private_and_an_unsafe_one_is_refused(tmp_path, lock_dir, monkeypatch):
    assert rosenv.lock_domain(201)
    rosenv.release_domain(201)
    st = os.lstat(lock_dir)
    assert oct(st.st_mode & 0o777) == oct(0o700) and st.st_uid == os.getuid()
    lock = lock_dir / "201.lock"
    assert lock.is_file() and oct(lock.stat().st_mode & 0o777) == oct(0o600)

    os.chmod(lock_dir, 0o755)  # group and others may enter (and plant files)
    with pytest.raises(ConfigError, match=r"mode 0755 lets others in \(must be 0700\): refused"):
        rosenv.lock_domain(202)
    os.chmod(lock_dir, 0o700)

    real = tmp_path / "elsewhere"
    real.mkdir(mode=0o700)
    (tmp_path / "linked").symlink_to(real)
    monkeypatch.setenv("SOFTARM_LOCK_DIR", str(tmp_path / "linked"))
    with pytest.raises(ConfigError, match="not a directory .a symlink or a file.: refused"):
        rosenv.lock_domain(203)
    assert list(real.iterdir()) == []  # nothing made through the symlink


def test_a_symlink_planted_at_the_lock_path_is_refused_and_its_victim_untouched(tmp_path, lock_dir):
    rosenv.lock_dir()  # the directory exists (an attacker would plant into a shared one)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    before = victim.stat()
    (lock_dir / "204.lock").symlink_to(victim)
    with pytest.raises(ConfigError, match=r"204\.lock: a symlink: refused"):
        rosenv.lock_domain(204)
    with pytest.raises(ConfigError, match="symlink"):
        rosenv.user_ros_env({"ROS_DOMAIN_ID": "204"})
    assert victim.read_text() == "precious\n"
    after = victim.stat()
    assert (after.st_size, after.st_mtime_ns, after.st_nlink) == (before.st_size, before.st_mtime_ns, 1)

    hard = lock_dir / "205.lock"
    os.link(victim, hard)  # a hard link to another file: two links, refused too
    with pytest.raises(ConfigError, match="one link: refused"):
        rosenv.lock_domain(205)
    assert victim.read_text() == "precious\n"


def test_a_lock_file_is_never_truncated(lock_dir):
    rosenv.lock_dir()
    lock = lock_dir / "206.lock"
    lock.write_text("left by an earlier run\n")
    os.chmod(lock, 0o600)
    assert rosenv.lock_domain(206)
    rosenv.release_domain(206)
    assert lock.read_text() == "left by an earlier run\n"


def test_a_domain_held_by_another_process_is_refused_in_one_line(lock_dir):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from softarm_ros import rosenv; "
            "assert rosenv.lock_domain(207); print('held', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, SOFTARM_LOCK_DIR=str(lock_dir)),
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        assert not rosenv.lock_domain(207)
        with pytest.raises(rosenv.DomainHeld, match="ROS_DOMAIN_ID=207 is held by another softarm run"):
            rosenv.user_ros_env({"ROS_DOMAIN_ID": "207"})
    finally:
        holder.kill()
        holder.wait()
    assert rosenv.lock_domain(207)  # given back when its holder is gone
    rosenv.release_domain(207)


def test_simulate_refuses_outputs_that_name_the_same_file(tmp_path, repo):
    scenario = repo / "config" / "scenarios" / "open_loop_step.yaml"
    same = tmp_path / "run.out"
    same.write_text("kept\n")
    for argv in (
        ["--csv", str(same), "--out", str(same)],
        ["--csv", str(same), "--out", str(tmp_path / "." / "run.out")],
        ["--csv", str(tmp_path / "a.csv"), "--out", str(scenario)],
    ):
        proc = subprocess.run(
            [SOFTARM, "simulate", str(scenario), "--duration", "0.01", *argv],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
        print(proc.stderr.strip())
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "name the same file" in lines[0] and "Traceback" not in proc.stderr
    assert same.read_text() == "kept\n" and not (tmp_path / "a.csv").exists()


# --- item 1: one run a domain --------------------------------------------------------------------------------------


def test_a_second_bringup_on_a_held_domain_is_refused_and_the_first_recording_is_clean(tmp_path):
    domain = _free_domain()
    scenario = write_scenario(tmp_path / "short.yaml", SHORT.format(duration=1.5))
    bag = tmp_path / "first.mcap"
    env = _user_env(ROS_DOMAIN_ID=str(domain))
    first = subprocess.Popen(
        [SOFTARM, "bringup", str(scenario), "--mode", "lockstep", "--record", str(bag)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = first.stdout.readline()
        assert f"ROS domain {domain} (from ROS_DOMAIN_ID)" in line, line
        t0 = time.monotonic()
        second = subprocess.run(
            [SOFTARM, "bringup", str(scenario), "--mode", "lockstep", "--record", str(tmp_path / "second.mcap")],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        took = time.monotonic() - t0
        print(f"second bringup: exit {second.returncode} in {took:.2f} s: {second.stderr.strip()}")
        assert second.returncode == 2 and second.stdout == "", second.stdout + second.stderr
        err = second.stderr.strip().splitlines()
        assert len(err) == 1 and f"ROS_DOMAIN_ID={domain} is held by another softarm run" in err[0]
        assert not (tmp_path / "second.mcap").exists()
        out, _ = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0, out[-3000:]
    with BagReader(bag) as reader:
        stamps = np.array(
            [
                d["header"]["stamp"]["sec"] * 10**9 + d["header"]["stamp"]["nanosec"]
                for _, d in reader.decoded([contract.topic("tip_pose").name])
            ],
            dtype=np.int64,
        )
    # S_0 is republished until the controller answers it (docs/graph.md); after it every state comes once, in order
    running = stamps[stamps > 0]
    steps = np.diff(running)
    print(
        f"first recording: {len(stamps)} tip poses ({len(stamps) - len(running)} of S_0), "
        f"{int(np.sum(steps <= 0))} not after the one before"
    )
    assert np.all(stamps[: len(stamps) - len(running)] == 0) and np.all(steps == 1_000_000) and len(running) == 1500


# --- item 4: lost links end in non-zero ------------------------------------------------------------------------


def _kill_child(parent: subprocess.Popen, needle: str) -> int:
    """SIGKILL the child of ``parent`` whose command line holds ``needle``; return its pid."""
    for pid in children_of(parent.pid):
        if needle in cmdline(pid):
            os.kill(pid, signal.SIGKILL)
            return pid
    raise AssertionError(f"no child running {needle}")


def _wait_line(proc: subprocess.Popen, needle: str, lines: list[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return
    raise AssertionError(f"no {needle!r} within {timeout:g} s:\n" + "".join(lines[-30:]))


def test_bringup_exits_non_zero_naming_the_link_when_its_emulator_is_killed(tmp_path, ros_domain):
    scenario = write_scenario(tmp_path / "hil.yaml", HIL.format(duration=6.0))
    proc = subprocess.Popen(
        [SOFTARM, "bringup", str(scenario), "--emulate-regulators"],
        env=ros_domain,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    try:
        _wait_line(proc, "clock started", lines, 60)
        time.sleep(1.0)
        _kill_child(proc, "softarm_ros.cli.regulator_emulator")
        out = "".join(lines) + proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    summary = [ln for ln in out.splitlines() if ln.startswith("bringup: ")]
    print("\n".join(summary))
    assert proc.returncode == 1, out[-3000:]
    assert "bringup: lost the regulator link (the regulator emulator exited with status -9 mid-run)" in out
    assert re.search(r"bringup: regulator_bridge: WARN: regulator link lost 1 times", out), out[-3000:]
    assert "its final vent was not acknowledged" in out  # the bridge could not vent a device that is gone
    assert "done (" not in out


def test_bringup_exits_non_zero_when_the_bridge_loses_its_link_mid_run(tmp_path, ros_domain):
    """The emulator run by hand (docs/hil.md, "Running it by hand"), the bridge in bringup's graph: killed mid-run,
    the simulator vents for want of measured pressures and the run still reaches its end: exit 4, both named."""
    scenario = write_scenario(tmp_path / "hil.yaml", HIL.format(duration=4.0))
    with emulator(tmp_path) as emu:
        proc = subprocess.Popen(
            [
                SOFTARM,
                "bringup",
                str(scenario),
                "--set",
                f"bridge.port={tmp_path / 'regulators'}",
                "--set",
                "bridge.reply_timeout=0.25",
                "--set",
                "bridge.watchdog_timeout=0.5",
            ],
            env=ros_domain,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        lines: list[str] = []
        try:
            _wait_line(proc, "clock started", lines, 60)
            time.sleep(1.0)
            emu.proc.kill()
            out = "".join(lines) + proc.communicate(timeout=60)[0]
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    summary = [ln for ln in out.splitlines() if ln.startswith("bringup: ")]
    print("\n".join(summary))
    assert proc.returncode == 4, out[-3000:]
    assert re.search(r"bringup: simulator: WARN: vented 1 times for want of a command", out), out[-3000:]
    assert "bringup: regulator_bridge: WARN: regulator link lost 1 times" in out
    assert "the run reached its end, but: the simulator vented 1 times for want of a command" in out
    assert "done (" not in out


def test_a_bridge_on_dev_zero_says_its_configure_failed_and_that_nothing_was_vented(tmp_path, ros_domain):
    probe = Probe(ros_domain, name="zero_probe")
    log = tmp_path / "bridge.log"
    try:
        with log.open("w") as fh:
            proc = subprocess.Popen(
                [
                    str(LIB / "regulator_bridge"),
                    "--ros-args",
                    "-p",
                    "bridge.port:=/dev/zero",
                    "-p",
                    "bridge.autostart:=active",
                ],
                env=ros_domain,
                stdout=fh,
                stderr=subprocess.STDOUT,
            )
            proc.wait(60)
        text = log.read_text()

        def failed() -> list:
            return [
                s
                for m in probe.get("diagnostics")
                for s in m.status
                if s.name.startswith("regulator_bridge") and "configure failed" in s.message
            ]

        probe.wait(lambda: bool(failed()), 5.0, "the failed configure on /diagnostics")
        status = failed()[-1]
        level = int.from_bytes(status.level, "little") if isinstance(status.level, bytes) else int(status.level)
        print(f"/diagnostics: level {level}: {status.message}")
    finally:
        probe.close()
    assert proc.returncode == 2, text
    assert level == 2 and "no regulator answered on /dev/zero and no vent was acknowledged" in status.message
    assert "the regulators are vented" not in text, text
    said = [ln for ln in text.splitlines() if "bridge.autostart = active: configure failed" in ln]
    assert len(said) == 1 and "no vent was acknowledged" in said[0], text


# --- item 7 (the DDS part): what a node binds --------------------------------------------------------------------

NODE = """
import os, time, rclpy
rclpy.init()
node = rclpy.create_node("bind_check")
print(os.getpid(), flush=True)
time.sleep(30)
"""


def _udp_binds(pid: int) -> list[tuple[str, int]]:
    """The (address, port) of every UDP/IPv4 socket process ``pid`` holds (from /proc: no tool needed)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            addr, port = fields[1].split(":")
            ip = ".".join(str(b) for b in reversed(bytes.fromhex(addr)))
            out.append((ip, int(port, 16)))
    return sorted(out)


def _binds_of_a_node(env: dict[str, str]) -> list[tuple[str, int]]:
    proc = subprocess.Popen([sys.executable, "-c", NODE], env=env, stdout=subprocess.PIPE, text=True)
    try:
        pid = int(proc.stdout.readline())
        time.sleep(1.5)  # its participant's transports are open once the node is
        return _udp_binds(pid)
    finally:
        proc.kill()
        proc.wait()


def test_dds_binds_its_receiving_sockets_on_loopback_only(tmp_path, ros_domain):
    """local_ros_env's Fast DDS profile: every socket on a port of its own (the domain's discovery and data ports,
    and the others it listens on) is bound to 127.0.0.1. What is left elsewhere are Fast DDS's sender sockets on
    ephemeral ports (docs/graph.md, "Domains"); without the profile the listening ports are on 0.0.0.0."""
    lo_port, _hi_port = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    binds = _binds_of_a_node(ros_domain)
    print(f"\nwith the profile: {binds}")
    listening = [(a, p) for a, p in binds if p < lo_port]
    assert listening and all(a == "127.0.0.1" for a, _ in listening), binds
    elsewhere = [(a, p) for a, p in binds if a != "127.0.0.1"]
    assert len(elsewhere) <= 2 and all(p >= lo_port for _, p in elsewhere), binds

    blank = tmp_path / "blank.xml"
    blank.write_text('<?xml version="1.0" encoding="UTF-8" ?><dds xmlns="http://www.eprosima.com"/>\n')
    without = _binds_of_a_node(dict(ros_domain, FASTDDS_DEFAULT_PROFILES_FILE=str(blank)))
    print(f"without it: {without}")
    assert any(a == "0.0.0.0" and p < lo_port for a, p in without), without  # the test can fail


# --- item 1: foreign commands and set-points -------------------------------------------------------------------


def test_foreign_commands_and_set_points_are_rejected_and_counted_over_dds(tmp_path, ros_domain):
    """A second publisher on pressure_cmd (90 kPa) and set-points in a wrong frame or stamped in 2038 (z 0.24 m),
    while a lockstep bringup runs: the simulator rejects every foreign command (by its publisher's gid) and names the
    publisher (WARN in the summary, exit 4), the controller rejects and counts both kinds of set-point; the tip stays
    at the run's own set-point (0.18 m), never driven to the intruder's pressures or 0.24 m."""
    # 6 s of sim time: the intruder (found by discovery, then 1 s of messages) is heard while the run goes on
    scenario = write_scenario(tmp_path / "short.yaml", SHORT.format(duration=6.0))
    proc = subprocess.Popen(
        [SOFTARM, "bringup", str(scenario), "--mode", "lockstep", *os.environ.get("TRUST_TEST_SETS", "").split()],
        env=ros_domain,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    probe = Probe(ros_domain, name="intruder")
    try:
        cmd = probe.publisher("pressure_cmd")
        sp = probe.publisher("setpoint")
        probe.wait(lambda: probe.sim_time() > 0.2, 60.0, "the run to start")
        # matched first: a message published before discovery pairs the publisher with a subscriber is not delivered
        probe.wait(lambda: sp.get_subscription_count() > 0 and cmd.get_subscription_count() > 0, 30.0, "the match")
        base = contract.frames()["base"]
        zero = np.zeros(3)
        wrong_frame = pack_setpoint(int(probe.sim_time() * 1e9), "map", np.array([0.0, 0.0, 0.24]), zero, zero)
        far_future = pack_setpoint(2_145_916_800 * 10**9, base, np.array([0.0, 0.0, 0.24]), zero, zero)
        for _ in range(20):
            cmd.publish(pressure_command([90e3, 90e3, 90e3]))
            sp.publish(wrong_frame)
            sp.publish(far_future)
            time.sleep(0.05)
        time.sleep(1.0)  # the simulator's look at the graph (every 0.5 s) sees the intruder while it is there
        states = probe.get("controller_state")
        tips = [m.pose.position.z for m in probe.get("tip_pose")]
        out = proc.communicate(timeout=120)[0]
    finally:
        probe.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    summary = [ln for ln in out.splitlines() if ln.startswith("bringup: ")]
    print("\n".join(summary))
    assert proc.returncode == 4, out[-3000:]
    assert re.search(r"bringup: simulator: WARN: foreign publishers on its input \(not this run's\): /intruder", out)
    m = re.search(r"bringup: controller: (\d+) inputs rejected \{([^}]*)\}", out)
    assert m, out[-3000:]
    print(f"controller rejected: {m.group(2)}")
    assert "'setpoint_wrong_frame': 20" in m.group(2) and "'setpoint_stamp_outside_run': 20" in m.group(2)
    z = [m.data[[d.label for d in m.layout.dim].index("z_des")] for m in states]
    assert z and max(z) < 0.2, max(z)  # the run's own set-point (0.18 m), never the intruder's 0.24 m
    assert re.search(r"bringup: simulator: 20 inputs rejected \{'foreign_publisher': 20\}", out), out[-3000:]
    assert "periods late" in out and "controller: loop check ok (0 of" in out  # no step taken on a foreign command
    print(f"highest tip: {max(tips):.5f} m")
    assert 0.179 < max(tips) < 0.1815, max(tips)


# --- item 1: compare warns on foreign or backward data ---------------------------------------------------------


def test_trust_warnings_name_backward_stamps_conflicts_and_several_publishers():
    ms = 1_000_000
    clean = np.array([0, 0, 0, 1 * ms, 2 * ms, 3 * ms], dtype=np.int64)  # S_0 republished, then one state a step
    assert trust_warnings(clean, 0, {}, "/softarm/tip_pose") == []
    mixed = np.array([0, 1 * ms, 2 * ms, 0, 3 * ms, 1 * ms, 4 * ms], dtype=np.int64)  # a second graph's, interleaved
    out = trust_warnings(mixed, 2, {"state_topics_with_several_publishers": "/softarm/tip_pose"}, "/softarm/tip_pose")
    assert len(out) == 3
    assert out[0].startswith("2 of 7 /softarm/tip_pose messages are stamped before the one before them")
    assert out[1].startswith("2 /softarm/tip_pose messages repeat a stamp at another position")
    assert "more than one publisher on /softarm/tip_pose" in out[2]


@pytest.mark.long  # a whole graph run of 10-20 s: make long (make test's 10 minutes)
def test_two_graphs_forced_onto_one_domain_reject_each_others_commands_and_compare_warns(tmp_path):
    """The lock bypassed (SOFTARM_DOMAIN_LOCKED: a child of a run that chose the domain), two realtime graphs on one
    domain, their nodes of the same names: each simulator rejects the other controller's commands and each controller
    the other simulator's tip states (by the run id their processes say; exit 4, named), and ``softarm compare`` on the
    first run's recording, which took the second's tip poses too, warns of them. (The trajectory nodes still take
    both clocks and the controllers both runs' set-points, stamp and frame permitting: a lockstep run can stall on
    that, docs/graph.md "Run identity": realtime mode here.)"""
    domain = _free_domain()
    env = dict(_user_env(ROS_DOMAIN_ID=str(domain)), SOFTARM_DOMAIN_LOCKED="1")
    runs = []
    for name, z in (("one", 0.18), ("two", 0.19)):
        scenario = write_scenario(tmp_path / f"{name}.yaml", SHORT.format(duration=1.5).replace("0.18", str(z)))
        argv = [SOFTARM, "bringup", str(scenario), "--loop-priority", "0", "--record", str(tmp_path / f"{name}.mcap")]
        runs.append(subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        time.sleep(0.5)
    try:
        outs = [p.communicate(timeout=120)[0] for p in runs]
    finally:
        for p in runs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p, out in zip(runs, outs, strict=True):
        summary = [ln for ln in out.splitlines() if ln.startswith("bringup: ")]
        print("\n".join(summary))
        rejected = re.search(r"bringup: simulator: (\d+) inputs rejected \{'foreign_publisher': (\d+)\}", out)
        assert p.returncode == 4 and rejected and int(rejected.group(2)) > 100, out[-3000:]
        assert re.search(r"simulator: WARN: foreign publishers on its input \(not this run's\): /controller", out)
        states = re.search(r"bringup: controller: \d+ inputs rejected \{[^}]*'state_foreign': (\d+)", out)
        assert states and int(states.group(1)) > 100, out[-3000:]
    proc = subprocess.run([SOFTARM, "compare", str(tmp_path / "one.mcap")], capture_output=True, text=True, timeout=300)
    print(proc.stderr.strip())
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"warning: \d+ of \d+ /softarm/tip_pose messages are stamped before the one before", proc.stderr)
    assert "warning: the recorder saw more than one publisher on /softarm/tip_pose" in proc.stderr


_NAME = st.text(alphabet="abcdef", min_size=1, max_size=3)  # (never "zz" nor "zlink", made below)


@hyp_settings(max_examples=80, deadline=None)
@given(a=_NAME, b=_NAME, dots=st.integers(min_value=0, max_value=2), sub=st.booleans(), exists=st.booleans())
def test_outputs_are_refused_exactly_when_they_resolve_to_one_file(tmp_path_factory, a, b, dots, sub, exists):
    """Property: two outputs are refused iff they are one file (however spelt: ``./``, ``zz/..``, a symlink)."""
    root = tmp_path_factory.mktemp("outs")
    (root / "zz").mkdir()
    first = root / a
    if exists:
        first.write_text("x")
    spelt = str(root) + "/" + "./" * dots + ("zz/../" if sub else "") + b
    link = root / "zlink"
    link.symlink_to(first)
    same = a == b
    try:
        check_distinct_files({"--out": str(first), "--csv": spelt})
        refused = False
    except ConfigError as exc:
        refused = True
        assert "name the same file" in str(exc) and "\n" not in str(exc)
    assert refused == same
    with pytest.raises(ConfigError, match="name the same file"):
        check_distinct_files({"--out": str(first), "--csv": str(link)})

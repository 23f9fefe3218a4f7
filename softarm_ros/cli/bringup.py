"""``softarm bringup SCENARIO.yaml``: the ROS 2 graph of a scenario, one process per node, over real DDS.

Starts the simulator, controller and trajectory nodes (``python -m softarm_ros.nodes.<name> --ros-args
--params-file ...``, the parameters built from the scenario) and, with ``--record``, the recorder first;
forwards every node's log lines prefixed with its name; ends when the simulator reaches the duration
(it exits 0), or on Ctrl-C/SIGTERM, by stopping the nodes with SIGINT (the recorder last, so that the
file is complete; the recorder asks for SCHED_FIFO, ``--record-priority``, and runs normally where that is
refused). A node that dies on its own stops the rest, and bringup exits 1 with that node's
last log lines. DDS stays on loopback, on the user's ``ROS_DOMAIN_ID`` when it is set, else on a private domain
(:func:`softarm_ros.rosenv.user_ros_env`); the domain is printed.

Nothing silent (docs/graph.md): the recorder is a sink at normal scheduling (below the loop); in realtime mode the
controller runs the realtime gain set (``config/controller_realtime.yaml``; ``--gains``) unless the scenario sets
its own gains, and the simulator is told the loop delay those gains tolerate. The simulator and the controller
write their final status as JSON (``simulator.status_file``, ``controller_node.status_file``); the summary gives
their loop check (WARN above 1 % late or unanswered periods or above the tolerated delay) and bringup exits 3
when the simulator ended with a persistent error (a step it could not solve up to the end).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError, SoftarmError
from ..rosenv import local_ros_env, user_ros_env

__all__ = ["GraphResult", "NodeProcess", "add_arguments", "node_parameters", "run", "run_graph", "with_loop_priority"]

NODES = ("simulator", "controller", "trajectory")
# SCHED_FIFO priority of the recorder under ``--record``, below the loop's: the recorder is a sink (a reader queue of
# 5000 messages per topic, written in batches) and may lag and catch up, but at the loop's priority it took the CPU
# from the 1 kHz loop on two cores (issue 11: 4,610-5,941 of 8,000 states answered at FIFO 20 beside it). At
# normal scheduling on a loaded machine it is starved instead, and the publishers' history (keep_last 10) then
# drops what it has not fetched. So: between the two; in realtime mode only with the loop above it (a realtime
# loop at normal scheduling gets a recorder at normal scheduling); lockstep and fast mode do not wait on the wall
# clock, so there the recorder may take the CPU first and nothing is lost.
RECORD_PRIORITY = 10
LOOP_PRIORITY = 20  # realtime mode: the simulator and the controller (README, Speed)
_PR_SET_PDEATHSIG = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the bringup options."""
    parser.add_argument("scenario", help="scenario file (closed loop: controller + trajectory sections)")
    parser.add_argument("--record", metavar="FILE.mcap", help="record the contract's topics to this MCAP file")
    parser.add_argument("--record-priority", type=int, default=RECORD_PRIORITY, metavar="P",
                        help="SCHED_FIFO priority of the recorder where permitted (1-98; in realtime mode below "
                             "--loop-priority, else normal scheduling; 0: normal scheduling; default "
                             f"{RECORD_PRIORITY}: a sink between the loop and everything else, docs/graph.md)")
    parser.add_argument("--gains", choices=("auto", "paper", "realtime"), default="auto",
                        help="controller gain set: 'paper' (config/controller.yaml), 'realtime' (config/"
                             "controller_realtime.yaml, a phase margin for the graph's loop delay); 'auto' (default): "
                             "realtime in realtime mode, the paper's in lockstep and fast mode; a scenario's own "
                             "gains and --set win")
    parser.add_argument("--loop-priority", type=int, default=LOOP_PRIORITY, metavar="P",
                        help="realtime mode: SCHED_FIFO priority of the simulator and the controller where permitted "
                             f"(simulator.priority, controller_node.priority; 0: normal scheduling; default "
                             f"{LOOP_PRIORITY}; the README's Speed section says why)")
    parser.add_argument("--duration", type=float, metavar="S", help="sim time to run (default: the scenario's)")
    parser.add_argument("--mode", choices=("realtime", "fast", "lockstep"), default="realtime",
                        help="simulator pacing (default realtime)")
    parser.add_argument("--rate-factor", type=float, default=1.0, help="sim s per wall s in realtime mode")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a parameter")
    parser.add_argument("--log-lines", type=int, default=20, help="log lines shown of a node that died")


def _nested(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = list(value) if isinstance(value, (list, tuple)) else value
    return out


GAIN_KEYS = ("controller.c1", "controller.c2", "controller.c3", "controller.k1", "controller.k2", "controller.phi",
             "controller.saturation", "controller.max_loop_delay")


def realtime_gains() -> dict[str, Any]:
    """Return the realtime gain set (``config/controller_realtime.yaml``; its comments give the argument)."""
    from ..config import config_path, load_parameters, validate_value

    path = config_path("controller_realtime.yaml")
    return {k: validate_value(k, v, str(path)) for k, v in load_parameters(path).items()}


def _own_gains(path: Path, sets: Sequence[str]) -> set[str]:
    """The controller keys a scenario file (its controller section and overrides) or a --set gives itself."""
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        doc = {}
    own: set[str] = set()
    if isinstance(doc, Mapping):
        if isinstance(doc.get("controller"), Mapping):
            own |= {f"controller.{k}" for k in doc["controller"]}
        if isinstance(doc.get("overrides"), Mapping):
            own |= {str(k) for k in doc["overrides"] if str(k).startswith("controller.")}
    own |= {s.split("=", 1)[0].strip() for s in sets if s.strip().startswith("controller.")}
    return own


def node_parameters(scenario_path: str | Path, duration: float | None = None, mode: str = "realtime",
                    rate_factor: float = 1.0, sets: Sequence[str] = (), gains: str = "auto"
                    ) -> dict[str, dict[str, Any]]:
    """Return every node's flat ROS parameters for a scenario (the params file bringup writes).

    ``gains`` (see ``--gains``): in realtime mode ('auto') the realtime gain set replaces the paper's, key by key,
    where the scenario and ``sets`` do not give their own. The simulator gets ``simulator.max_loop_delay``, the
    delay the controller's gains tolerate (:func:`softarm_ros.control.loopcheck.tolerated_delay`).
    """
    from ..config import validate_value
    from ..control.loopcheck import tolerated_delay
    from ..sim.scenario import load_scenario

    path = Path(scenario_path).resolve()
    sc = load_scenario(path, sets=sets)
    if not sc.closed_loop:
        raise SoftarmError(f"{scenario_path}: bringup runs closed-loop scenarios (controller + trajectory); "
                           "use 'softarm simulate' for an open-loop one")
    run_for = sc.duration if duration is None else float(duration)
    if not run_for > 0:
        raise SoftarmError(f"--duration {duration!r}: must be > 0 (s)")
    validate_value("simulator.rate_factor", rate_factor, "--rate-factor")
    plant = {k: v for k, v in sc.plant_params.items() if k.startswith(("arm.", "solver."))}
    nominal = {k: v for k, v in sc.params.items() if k.startswith(("arm.", "controller.", "workspace."))}
    if gains == "realtime" or (gains == "auto" and mode == "realtime"):
        own = _own_gains(path, sets)
        nominal.update({k: v for k, v in realtime_gains().items() if k not in own})
    tolerated = tolerated_delay(nominal, dt=float(sc.plant_params["solver.dt"]))
    # The one-process runner starts from the controller's reset command, clip(0, p_min, p_max) per chamber.
    p0 = min(max(0.0, float(sc.params["controller.p_min"])), float(sc.params["controller.p_max"]))
    initial = list(sc.params.get("simulator.initial_pressure", [p0, p0, p0]))

    def own(prefix: str) -> dict[str, Any]:  # node parameters a scenario sets in 'overrides'
        return {k: v for k, v in sc.params.items() if k.startswith(prefix)}

    out = {
        "simulator": {
            **plant,
            **own("simulator."),
            "simulator.mode": mode,
            "simulator.rate_factor": float(rate_factor),
            "simulator.duration": run_for,
            "simulator.scenario": str(path),
            "simulator.initial_pressure": initial,
            "simulator.max_pressure": float(sc.params["controller.p_max"]),
            "simulator.max_loop_delay": float(min(tolerated, 10.0)),
        },
        "controller": {
            **nominal,
            **own("controller_node."),
            "controller_node.sync": "exact" if mode == "lockstep" else "latest",
        },
        "trajectory": {
            **plant,
            **{k: v for k, v in sc.params.items() if k.startswith("workspace.")},
            **own("trajectory_node."),
            "use_sim_time": True,  # (its fallback timer then waits for /clock instead of stamping wall time)
            "simulator.initial_pressure": initial,
            "trajectory_node.scenario": str(path),
        },
    }
    # A scenario (or --set) that sets any bridge.* parameter runs the regulator bridge in the graph, configured and
    # activated (bridge.autostart: inactive to start it inactive), the plant on its measured pressures (docs/hil.md)
    if bridge := own("bridge."):
        out["regulator_bridge"] = {**bridge, "bridge.autostart": bridge.get("bridge.autostart", "active")}
        out["simulator"].setdefault("simulator.input", "pressure_measured")
    return out


def write_params_file(params: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """Write ROS 2 parameter YAML with one section per node."""
    doc = {f"/{node}": {"ros__parameters": _nested(values)} for node, values in params.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=True), encoding="utf-8")
    return path


def _die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class NodeProcess:
    """A node running as a child process, its log forwarded line by line."""

    name: str
    argv: list[str]
    env: dict[str, str]
    echo: Callable[[str], None] | None = print
    keep: int = 200
    lines: deque[str] = field(default_factory=deque)
    proc: subprocess.Popen | None = None
    _thread: threading.Thread | None = None
    _seen: threading.Condition = field(default_factory=threading.Condition)

    def start(self) -> NodeProcess:
        """Start the process (own session: a terminal's Ctrl-C reaches bringup only)."""
        self.lines = deque(maxlen=self.keep)
        self.proc = subprocess.Popen(self.argv, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_die_with_parent, text=True, bufsize=1, cwd=tempfile.gettempdir())
        self._thread = threading.Thread(target=self._pump, name=f"log-{self.name}", daemon=True)
        self._thread.start()
        return self

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = raw.rstrip("\n")
            with self._seen:
                self.lines.append(line)
                self._seen.notify_all()
            if self.echo is not None:
                self.echo(f"[{self.name}] {line}")

    def wait_for_line(self, text: str, timeout: float) -> bool:
        """Wait until a log line containing ``text`` appears (False on timeout or exit)."""
        deadline = time.monotonic() + timeout
        with self._seen:
            while True:
                if any(text in line for line in self.lines):
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc is not None and self.proc.poll() is not None):
                    return False
                self._seen.wait(min(left, 0.1))

    def poll(self) -> int | None:
        """Return the exit status, or None while running."""
        return None if self.proc is None else self.proc.poll()

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; return the exit status."""
        if self.proc is None:
            return None
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        if self._thread is not None:
            self._thread.join(2.0)
        return self.proc.poll()

    def tail(self, n: int) -> list[str]:
        """Return the last n log lines."""
        with self._seen:
            return list(self.lines)[-n:]


@dataclass
class GraphResult:
    """How a bringup run ended."""

    status: int  # 0 done, 1 a node died, 3 the simulator ended with a persistent error, 130 interrupted
    reason: str
    processes: dict[str, NodeProcess]
    failed: str | None = None
    wall_time: float = 0.0
    statuses: dict[str, dict[str, Any]] = field(default_factory=dict)  # node -> its final status (JSON)
    domain: int | None = None

    def summary(self) -> list[str]:
        """Return the summary lines of the nodes' final status: loop check, errors, inputs rejected, clamps."""
        out = []
        for name in ("simulator", "controller"):
            st = self.statuses.get(name)
            if not st:
                continue
            loop = st.get("loop", {})
            problems = list(st.get("loop_problems", []))
            if loop.get("periods"):
                check = "WARN: " + "; ".join(problems) if problems else "ok"
                out.append(f"{name}: loop check {check} ({loop.get('late_periods')} of {loop.get('periods')} "
                           f"periods late or unanswered, {loop.get('delayed_periods', 0)} with any delay, delay mean "
                           f"{float(loop.get('loop_delay_mean', 0)) * 1e3:.3g} ms, tolerated "
                           f"{float(loop.get('loop_delay_tolerated', 0)) * 1e3:.3g} ms)")
            if st.get("persistent_error"):
                out.append(f"{name}: ERROR to the end: {st.get('message')}")
            elif st.get("solver_gaps"):
                out.append(f"{name}: WARN: recovered from {st['solver_gaps']} solver gaps "
                           f"({float(st.get('solver_gap_time', 0)):.3g} s of sim time held)")
            if st.get("rejected_inputs"):
                bad = {k: v for k, v in st.get("rejected", {}).items() if v}
                out.append(f"{name}: {st['rejected_inputs']} inputs rejected {bad}")
            if st.get("clamped_setpoints"):
                out.append(f"{name}: {st['clamped_setpoints']} set-points clamped to the workspace")
            if st.get("estops"):
                out.append(f"{name}: estop asserted {st['estops']} times")
        return out

    @property
    def loop_ok(self) -> bool:
        """Whether no node's loop check warned."""
        return not any(st.get("loop_problems") for st in self.statuses.values())


def node_command(name: str, params_file: Path, extra: Sequence[str] = ()) -> list[str]:
    """Return the argv of one node: ``python -m softarm_ros.nodes.<name> --ros-args --params-file F``."""
    return [sys.executable, "-m", f"softarm_ros.nodes.{name}", "--ros-args", "--params-file", str(params_file),
            *extra]


def child_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """Return the environment for the nodes: loopback DDS and this run's domain, unbuffered, plain logs."""
    out = dict(os.environ if env is None else env)
    local_ros_env(out)
    out.update(PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0", RCUTILS_LOGGING_BUFFERED_STREAM="0")
    out.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return out


class _Stop(Exception):
    pass


def with_loop_priority(params: dict[str, dict[str, Any]], mode: str, priority: int) -> dict[str, dict[str, Any]]:
    """In realtime mode, run the simulator and the controller at SCHED_FIFO ``priority`` (0: leave them); a
    ``--set`` of either parameter wins. Lockstep and fast mode do not wait on the wall clock: left alone."""
    if mode == "realtime" and priority:
        params["simulator"].setdefault("simulator.priority", int(priority))
        params["controller"].setdefault("controller_node.priority", int(priority))
    return params


def run_graph(scenario: str | Path, record: str | Path | None = None, duration: float | None = None,
              mode: str = "realtime", rate_factor: float = 1.0, sets: Sequence[str] = (), log_lines: int = 20,
              echo: Callable[[str], None] | None = print, env: Mapping[str, str] | None = None,
              extra_args: Mapping[str, Sequence[str]] | None = None,
              record_priority: int = RECORD_PRIORITY, loop_priority: int = 0, gains: str = "auto") -> GraphResult:
    """Run the graph of a scenario to its end; return how it ended (see module docstring).

    The nodes' final status files are read into ``statuses``; a persistent simulator error makes the status 3.
    """
    env_ = child_env(env)  # the domain is chosen once, here
    with tempfile.TemporaryDirectory(prefix="softarm_status_") as tmp:
        files = {"simulator": Path(tmp) / "simulator.json", "controller": Path(tmp) / "controller.json"}
        result = _run_graph(scenario, record, duration, mode, rate_factor, sets, log_lines, echo, env_, extra_args,
                            record_priority, loop_priority, gains, files)
        result.domain = int(env_["ROS_DOMAIN_ID"])
        for name, path in files.items():
            try:
                result.statuses[name] = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                pass
    sim = result.statuses.get("simulator", {})
    if result.status == 0 and sim.get("persistent_error"):
        result.status, result.failed = 3, "simulator"
        result.reason = f"the simulator ended with a persistent error: {sim.get('message')}"
    return result


def _run_graph(scenario: str | Path, record: str | Path | None, duration: float | None, mode: str,
               rate_factor: float, sets: Sequence[str], log_lines: int, echo: Callable[[str], None] | None,
               env: Mapping[str, str] | None, extra_args: Mapping[str, Sequence[str]] | None, record_priority: int,
               loop_priority: int, gains: str, status_files: Mapping[str, Path]) -> GraphResult:
    params = with_loop_priority(node_parameters(scenario, duration, mode, rate_factor, sets, gains), mode,
                                loop_priority)
    params["simulator"]["simulator.status_file"] = str(status_files["simulator"])
    params["controller"]["controller_node.status_file"] = str(status_files["controller"])
    if record is not None:
        from ..nodes.recorder import NODE_NAME

        params["simulator"]["simulator.wait_for_subscriber"] = NODE_NAME
        # the controller's and the trajectory's first messages must not go out before the recorder takes them
        params["controller"]["controller_node.wait_for_subscriber"] = NODE_NAME
        params["trajectory"]["trajectory_node.wait_for_subscriber"] = NODE_NAME
    env_ = child_env(env)
    say = echo or (lambda _line: None)
    procs: dict[str, NodeProcess] = {}
    t0 = time.monotonic()
    old_term = signal.getsignal(signal.SIGTERM)

    def _on_term(signum: int, frame: Any) -> None:
        raise _Stop()

    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, _on_term)
    with tempfile.TemporaryDirectory(prefix="softarm_bringup_") as tmp:
        params_file = write_params_file(params, Path(tmp) / "params.yaml")
        try:
            if record is not None:
                from ..nodes import recorder

                record = Path(record).resolve()
                record.parent.mkdir(parents=True, exist_ok=True)
                # realtime: only below a loop at SCHED_FIFO; lockstep and fast do not wait on the wall clock
                below_loop = mode != "realtime" or 0 < record_priority < loop_priority
                rec = NodeProcess("recorder", recorder.command(record, scenario=Path(scenario).resolve(),
                                                               priority=record_priority if below_loop else 0), env_,
                                  echo=echo).start()
                procs["recorder"] = rec
                if not rec.wait_for_line("recording", 30.0):
                    return _fail(procs, "recorder", "the recorder did not start", log_lines, say, t0)
            for name in [n for n in ("regulator_bridge", "trajectory", "controller", "simulator") if n in params]:
                extra = list((extra_args or {}).get(name, ()))
                procs[name] = NodeProcess(name, node_command(name, params_file, extra), env_, echo=echo).start()
            while True:
                for name, p in procs.items():
                    status = p.poll()
                    if status is None:
                        continue
                    if name == "simulator" and status == 0 and _reached_end(status_files["simulator"]):
                        _stop_all(procs)
                        return GraphResult(0, "the simulator reached the end of the run", procs,
                                           wall_time=time.monotonic() - t0)
                    return _fail(procs, name, f"node '{name}' exited with status {status}", log_lines, say, t0)
                time.sleep(0.05)
        except (KeyboardInterrupt, _Stop):
            say("bringup: interrupted, stopping the nodes")
            _stop_all(procs)
            return GraphResult(130, "interrupted", procs, wall_time=time.monotonic() - t0)
        finally:
            _stop_all(procs)
            if in_main:
                signal.signal(signal.SIGTERM, old_term)


def _stop_all(procs: Mapping[str, NodeProcess]) -> None:
    """Stop the nodes (trajectory, controller, simulator), the recorder last."""
    order = [n for n in ("trajectory", "controller", "simulator", "regulator_bridge") if n in procs]
    threads = [threading.Thread(target=procs[n].stop) for n in order]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if "recorder" in procs and procs["recorder"].poll() is None:
        time.sleep(0.3)  # let the last messages reach the file
        procs["recorder"].stop(timeout=20.0)


def _fail(procs: dict[str, NodeProcess], name: str, reason: str, log_lines: int, say: Callable[[str], None],
          t0: float) -> GraphResult:
    _stop_all(procs)
    say(f"bringup: {reason}; stopped the other nodes. Last log lines of {name}:")
    for line in procs[name].tail(log_lines):
        say(f"  {name}| {line}")
    return GraphResult(1, reason, procs, failed=name, wall_time=time.monotonic() - t0)


def _reached_end(status_file: Path) -> bool:
    """Whether the simulator's status file (written as it exits) says it reached the end of the run.

    Data, not log text: the pipe's last lines may still be on their way when the process is gone.
    """
    try:
        return bool(json.loads(Path(status_file).read_text(encoding="utf-8")).get("finished"))
    except (OSError, ValueError, AttributeError):
        return False


def recording_summary(path: str | Path) -> tuple[str, bool]:
    """Return the summary line of a recording (the recorder's own count in its metadata) and whether it is whole.

    The recorder counts what it received and wrote, and the publishers' sequence numbers it never saw (messages
    the graph published and it did not get: a starved recorder behind a full publisher history).
    """
    from ..bag.reader import BagReader
    from ..errors import BagReadError

    try:
        with BagReader(path) as bag:
            meta = bag.metadata_dict("softarm_recorder")
    except BagReadError as exc:
        return f"recording WARN: cannot read it back ({exc})", False
    if not meta:
        return f"recording WARN: {path} has no recorder summary (the recorder did not finish it)", False
    received, written, lost = (int(meta.get(k, 0)) for k in ("received", "written", "lost_by_sequence"))
    whole = lost == 0 and written == received
    text = f"{written} of {received} received messages written, {lost} lost to publisher sequence gaps"
    if whole:
        return f"recording ok: {text}", True
    return (f"recording WARN: {text} (the recorder could not keep up with the loop on this machine; "
            "docs/graph.md, Priorities)"), False


def run(args: argparse.Namespace) -> int:
    """Entry point of ``softarm bringup``."""
    for option, value in (("--record-priority", args.record_priority), ("--loop-priority", args.loop_priority)):
        if not 0 <= value <= 99:
            raise ConfigError(f"{option} must be in 0..99 (0: normal scheduling), got {value}")
    if args.record and args.mode == "realtime" and args.loop_priority and args.record_priority >= args.loop_priority:
        raise ConfigError(f"--record-priority {args.record_priority} must be below --loop-priority "
                          f"{args.loop_priority}: the recorder is a sink and must not take the CPU from the loop")
    domain, how = user_ros_env()
    print(f"bringup: ROS domain {domain} ({how}); watch it with: ROS_DOMAIN_ID={domain} "
          "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ros2 topic list", flush=True)
    result = run_graph(args.scenario, record=args.record, duration=args.duration, mode=args.mode,
                       rate_factor=args.rate_factor, sets=args.set, log_lines=args.log_lines,
                       record_priority=args.record_priority, loop_priority=args.loop_priority, gains=args.gains)
    for line in result.summary():
        print(f"bringup: {line}")
    recording_ok = True
    if args.record and result.status in (0, 3):
        line, recording_ok = recording_summary(args.record)
        print(f"bringup: {line}")
    if result.status == 0:
        print(f"bringup: done ({result.reason}) in {result.wall_time:.1f} s wall"
              + (f"; recording in {args.record}" if args.record else "")
              + ("" if result.loop_ok else "; loop check WARN (docs/graph.md, Troubleshooting)")
              + ("" if recording_ok else "; recording WARN: messages lost"))
    elif result.status in (1, 3):
        print(f"bringup: {result.reason}", file=sys.stderr)
    return result.status

"""Run the graph of a scenario to its end, one process per node, and return how it ended (no ROS import).

Starts the simulator, controller and trajectory nodes (``python -m softarm_ros.nodes.<name> --ros-args
--params-file ...``, the parameters from :func:`softarm_ros.graph.params.node_parameters`) and, with a recording,
the recorder first; forwards every node's log lines prefixed with its name (``echo``); ends when the simulator
reaches the duration (it exits 0 and its status file says ``finished``), or on Ctrl-C/SIGTERM, by stopping the
nodes with SIGINT (the recorder last, so that the file is complete). A node that dies on its own stops the rest.
The result is data: the exit kind, the reason, the nodes' final status files (``simulator.status_file``,
``controller_node.status_file``) read into :attr:`GraphResult.statuses`.

The emulated chain (``hil: {emulator: true}``, or ``emulate_regulators``) also runs the regulator emulator as a
supervised child (``python -m softarm_ros.cli.regulator_emulator``, its lag and dead time from ``regulator.*``) on a
port private to the run, before the bridge that opens it; it is stopped after the bridge has vented it, and its
command log's counts are its status (``statuses["regulator_emulator"]``: :func:`~.status.emulator_status`).
"""

from __future__ import annotations

import dataclasses
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .params import (
    RECORD_PRIORITY,
    RegulatorEmulation,
    node_parameters,
    regulator_emulation,
    with_loop_priority,
    with_subscriber,
    write_params_file,
)
from .process import NodeProcess, child_env, emulator_command, node_command
from .status import emulator_status, reached_end, read_statuses

__all__ = ["GraphOptions", "GraphResult", "run_graph"]


RECORDER_START_TIMEOUT = 30.0  # s for the recorder to take its subscriptions (a started rclpy process: ~1-3 s)
EMULATOR_START_TIMEOUT = 20.0  # s for the regulator emulator to open its pty (a Python process, no ROS: < 1 s idle)
EMULATOR = "regulator_emulator"  # the emulator's name among the processes, its log lines and its status
BRIDGE = "regulator_bridge"  # the regulator bridge's name among the processes and its status


@dataclass(frozen=True)
class GraphOptions:
    """How to run the graph of a scenario (``softarm bringup``'s options; every field has bringup's default).

    What runs: ``duration`` (sim s; None: the scenario's), ``mode`` (realtime, fast, lockstep), ``rate_factor``
    (sim s per wall s in realtime mode), ``sets`` (KEY=VALUE overrides), ``gains`` (auto, paper, realtime).
    Recording and scheduling: ``record`` (an MCAP file; None: no recorder), ``record_priority`` and
    ``loop_priority`` (SCHED_FIFO where permitted, 0: normal scheduling; see bringup's ``--record-priority``).
    Supervision: ``log_lines`` (lines shown of a node that died), ``echo`` (where the nodes' log lines go; None:
    nowhere), ``env`` (the nodes' environment; None: this process's), ``extra_args`` (node -> more ``--ros-args``).
    ``emulate_regulators``: run the emulated chain (regulator emulator and bridge) whatever the scenario says.
    """

    duration: float | None = None
    mode: str = "realtime"
    rate_factor: float = 1.0
    sets: Sequence[str] = ()
    gains: str = "auto"
    record: str | Path | None = None
    record_priority: int = RECORD_PRIORITY
    loop_priority: int = 0
    log_lines: int = 20
    echo: Callable[[str], None] | None = print
    env: Mapping[str, str] | None = None
    extra_args: Mapping[str, Sequence[str]] | None = None
    emulate_regulators: bool = False
    twin: bool = False  # run the twin node beside the loop (bringup --twin; a scenario's twin.enabled does too)


@dataclass
class GraphResult:
    """How a bringup run ended."""

    status: int  # 0 done, 1 a node died, 3 the simulator ended with a persistent error, 4 a link lost or a vent, 130
    # interrupted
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
                out.append(
                    f"{name}: loop check {check} ({loop.get('late_periods')} of {loop.get('periods')} "
                    f"periods late or unanswered, {loop.get('delayed_periods', 0)} with any delay, delay mean "
                    f"{float(loop.get('loop_delay_mean', 0)) * 1e3:.3g} ms, tolerated "
                    f"{float(loop.get('loop_delay_tolerated', 0)) * 1e3:.3g} ms)"
                )
            if st.get("persistent_error"):
                out.append(f"{name}: ERROR to the end: {st.get('message')}")
            elif st.get("solver_gaps"):
                out.append(
                    f"{name}: WARN: recovered from {st['solver_gaps']} solver gaps "
                    f"({float(st.get('solver_gap_time', 0)):.3g} s of sim time held)"
                )
            if st.get("rejected_inputs"):
                bad = {k: v for k, v in st.get("rejected", {}).items() if v}
                out.append(f"{name}: {st['rejected_inputs']} inputs rejected {bad}")
            if st.get("clamped_setpoints"):
                out.append(f"{name}: {st['clamped_setpoints']} set-points clamped to the workspace")
            if st.get("estops"):
                out.append(f"{name}: estop asserted {st['estops']} times")
            if st.get("foreign_publishers"):
                who = ", ".join(st["foreign_publishers"])
                out.append(f"{name}: WARN: foreign publishers on its input (not this run's): {who}")
            if st.get("vents"):
                first = st.get("first_vent_t")
                out.append(
                    f"{name}: WARN: vented {st['vents']} times for want of a command (simulator.command_timeout), "
                    f"{float(st.get('vented_time', 0)):.3g} s of sim time vented"
                    + (f", first at t = {float(first):.4g} s" if first is not None else "")
                )
        if bridge := self.statuses.get(BRIDGE):
            problems = self._bridge_problems()
            text = f"WARN: {'; '.join(problems)}" if problems else f"ok: {bridge.get('message')}"
            late = int(bridge.get("watchdog_vents", 0)) - self._mid_run_watchdog_vents()
            out.append(
                f"{BRIDGE}: {text}" + (f" (vented by its watchdog {late} times as the run stopped)" if late else "")
            )
        if feedback := self.statuses.get("controller", {}).get("feedback"):
            out.append(_feedback_line(feedback))
        if twin := self.statuses.get("twin"):
            out.append(_twin_line(twin))
        if emu := self.statuses.get(EMULATOR):
            out.append(_emulator_line(emu))
        return out

    def _mid_run_watchdog_vents(self) -> int:
        """The bridge's command-watchdog vents while the loop ran: after the simulator's clock started (before it, no
        command was due) and before it finished (after it, the controller's stop)."""
        times = self.statuses.get(BRIDGE, {}).get("watchdog_vent_times") or []
        sim = self.statuses.get("simulator", {})
        start, end = sim.get("started_wall"), sim.get("finished_wall")
        return sum(
            1 for t in times if (start is None or float(t) > float(start)) and (end is None or float(t) < float(end))
        )

    def _bridge_problems(self) -> list[str]:
        """What went wrong at the regulator bridge: its own problems and its watchdog's vents mid-run."""
        problems = list(self.statuses.get(BRIDGE, {}).get("problems") or [])
        if n := self._mid_run_watchdog_vents():
            problems.append(f"vented by its command watchdog {n} times while the run went on")
        return problems

    def lost_links(self) -> list[str]:
        """Return what the run lost on the way (a regulator link, a vent for want of commands), one phrase each."""
        lost = []
        sim = self.statuses.get("simulator", {})
        if sim.get("vents"):
            lost.append(f"the simulator vented {sim['vents']} times for want of a command")
        if sim.get("foreign_publishers"):
            lost.append(f"foreign publishers on the simulator's input: {', '.join(sim['foreign_publishers'])}")
        lost.extend(self._bridge_problems())
        feedback = self.statuses.get("controller", {}).get("feedback") or {}
        if feedback.get("updates_vent"):  # measured feedback: the capture stream stale past the vent (docs/real-arm.md)
            lost.append(f"the controller vented {feedback['updates_vent']} updates for want of a capture pose")
        return lost

    @property
    def feedback_ok(self) -> bool:
        """Whether the controller (measured feedback) never vented nor ran degraded on a stale pose."""
        f = self.statuses.get("controller", {}).get("feedback") or {}
        return not (f.get("updates_vent") or f.get("updates_degraded"))

    @property
    def loop_ok(self) -> bool:
        """Whether no node's loop check warned."""
        return not any(st.get("loop_problems") for st in self.statuses.values())


def _feedback_line(f: Mapping[str, Any]) -> str:
    """The summary line of the controller's measured feedback (docs/real-arm.md, the dropout policy)."""
    bad = f.get("updates_vent") or f.get("updates_degraded")
    return (
        f"controller: measured feedback {'WARN' if bad else 'ok'}: {f.get('fused')} of {f.get('poses_received')} "
        f"poses fused ({f.get('outliers')} outliers, {f.get('frozen')} frozen, {f.get('bad_poses')} malformed); "
        f"updates tracking {f.get('updates_tracking')}, waiting {f.get('updates_waiting')}, degraded "
        f"{f.get('updates_degraded')}, vent {f.get('updates_vent')}; longest gap "
        f"{float(f.get('longest_gap_s') or 0.0):.3g} s"
        + (f"; {f['late_setpoints']} updates on a set-point older than 0.1 s" if f.get("late_setpoints") else "")
        + (
            f"; the twin's model taken {f['twin_model_updates']} times (E {f['twin_model'][0]:.4g} Pa, tip mass "
            f"{f['twin_model'][1]:.4g} kg)"
            if f.get("twin_model_updates")
            else ""
        )
    )


def _twin_line(st: Mapping[str, Any]) -> str:
    """The summary line of the twin node (its fit and the faults it named: docs/model.md, "The twin")."""
    p = st.get("parameters", {})
    fit = ", ".join(
        f"{k.split('.', 1)[1]} {v['value']:.4g} [{v['ci95'][0]:.4g}, {v['ci95'][1]:.4g}]"
        for k, v in p.items()
        if v.get("identified", True)
    )
    faults = st.get("faults", [])
    named = "; ".join(
        f"{f['kind']}{' in chamber ' + str(f['chamber']) if f.get('chamber') else ''} at t = {f['t_detected']:g} s"
        for f in faults
    )
    poses, expected = int(st.get("poses", 0)), int(st.get("poses_expected", 0))
    behind = poses < 0.8 * expected
    warn = ("faults named: " + named + "; " if faults else "") + (
        f"took {poses} of about {expected} capture poses (the node fell behind); " if behind else ""
    )
    return f"twin: {'WARN: ' + warn if warn else 'ok: '}{poses} of {expected} poses; {fit} (95 %)"


def _emulator_line(st: Mapping[str, Any]) -> str:
    """The summary line of the regulator emulator's status (its command log's counts, its exit status)."""
    problems = []
    if st.get("invalid"):
        problems.append(f"{st['invalid']} invalid requests")
    if st.get("watchdog_vents"):
        problems.append(f"vented by its own link timeout {st['watchdog_vents']} times")
    if st.get("exit_status") not in (0, None):
        problems.append(f"exited with status {st['exit_status']}")
    what = (
        f"{st.get('sets', 0)} set-points received, {st.get('vents', 0)} vents (tau {float(st['tau']) * 1e3:.3g} ms, "
        f"dead time {float(st['dead_time']) * 1e3:.3g} ms)"
    )
    return f"{EMULATOR}: " + (f"WARN: {'; '.join(problems)}; " if problems else "ok: ") + what


class _Stop(Exception):
    pass


def run_graph(scenario: str | Path, options: GraphOptions | None = None, **fields: Any) -> GraphResult:
    """Run the graph of a scenario to its end; return how it ended (see the module docstring).

    ``options`` (default :class:`GraphOptions`), any of its fields given as keywords on top
    (``run_graph(path, mode="lockstep", echo=None)``). The nodes' final status files are read into ``statuses``; a
    persistent simulator error makes the status 3.
    """
    if options is not None and not isinstance(options, GraphOptions):
        raise TypeError(f"run_graph: options must be a GraphOptions, got {type(options).__name__}")
    opts = dataclasses.replace(options or GraphOptions(), **fields)  # an unknown keyword: TypeError
    env_ = child_env(opts.env)  # the domain is chosen once, here
    with tempfile.TemporaryDirectory(prefix="softarm_status_") as tmp:
        files = {
            "simulator": Path(tmp) / "simulator.json",
            "controller": Path(tmp) / "controller.json",
            "twin": Path(tmp) / "twin.json",
            BRIDGE: Path(tmp) / "regulator_bridge.json",
        }
        emulation = regulator_emulation(scenario, opts.sets, opts.emulate_regulators)
        result = _run_graph(scenario, opts, env_, files, (emulation, Path(tmp)) if emulation is not None else None)
        result.domain = int(env_["ROS_DOMAIN_ID"])
        result.statuses.update(read_statuses(files))
        if emulation is not None and EMULATOR in result.processes:
            result.statuses[EMULATOR] = emulator_status(
                Path(tmp) / "regulators.jsonl", emulation, result.processes[EMULATOR].poll()
            )
    sim = result.statuses.get("simulator", {})
    if result.status == 0 and sim.get("persistent_error"):
        result.status, result.failed = 3, "simulator"
        result.reason = f"the simulator ended with a persistent error: {sim.get('message')}"
    lost = result.lost_links()
    if result.failed == EMULATOR:
        code = result.processes[EMULATOR].poll() if EMULATOR in result.processes else None
        lost.insert(0, f"the regulator link (the regulator emulator exited with status {code} mid-run)")
        result.reason = "lost " + "; ".join(lost)
    elif result.status == 0 and lost:
        result.status, result.failed = 4, BRIDGE if result._bridge_problems() else "simulator"
        result.reason = "the run reached its end, but: " + "; ".join(lost)
    return result


def _run_graph(
    scenario: str | Path,
    opts: GraphOptions,
    env: Mapping[str, str],
    status_files: Mapping[str, Path],
    emulator: tuple[RegulatorEmulation, Path] | None = None,
) -> GraphResult:
    """Run the graph (``emulator``: the emulated chain's emulator and the directory of its private link and log)."""
    mode, record, echo, log_lines = opts.mode, opts.record, opts.echo, opts.log_lines
    link = emulator[1] / "regulators" if emulator is not None else None
    params = with_loop_priority(
        node_parameters(
            scenario,
            opts.duration,
            mode,
            opts.rate_factor,
            opts.sets,
            opts.gains,
            emulator_link=link,
            emulate=opts.emulate_regulators,
            twin=opts.twin,
        ),
        mode,
        opts.loop_priority,
    )
    params["simulator"]["simulator.status_file"] = str(status_files["simulator"])
    params["controller"]["controller_node.status_file"] = str(status_files["controller"])
    if "twin" in params:
        params["twin"]["twin_node.status_file"] = str(status_files["twin"])
    if BRIDGE in params:
        params[BRIDGE]["bridge.status_file"] = str(status_files[BRIDGE])
    if record is not None:
        from ..nodes.recorder import NODE_NAME  # optional: rclpy (the graph's library imports no ROS until it records)

        params["simulator"]["simulator.wait_for_subscriber"] = NODE_NAME
        # the controller's and the trajectory's first messages must not go out before the recorder takes them
        ctl = params["controller"]
        ctl["controller_node.wait_for_subscriber"] = with_subscriber(
            ctl.get("controller_node.wait_for_subscriber", ""), NODE_NAME
        )
        params["trajectory"]["trajectory_node.wait_for_subscriber"] = NODE_NAME
    env_ = child_env(env)
    say = echo or (lambda _line: None)
    if run_id := params["simulator"].get("simulator.run_id"):
        say(f"bringup: run {run_id}: the simulator takes only the commands of the controller saying it (/diagnostics)")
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
                from ..nodes import recorder  # optional: rclpy (as above)

                record = Path(record).resolve()
                record.parent.mkdir(parents=True, exist_ok=True)
                # realtime: only below a loop at SCHED_FIFO; lockstep and fast do not wait on the wall clock
                below_loop = mode != "realtime" or 0 < opts.record_priority < opts.loop_priority
                ready = Path(tmp) / "recorder.ready"
                rec = NodeProcess(
                    "recorder",
                    recorder.command(
                        record,
                        scenario=Path(scenario).resolve(),
                        priority=opts.record_priority if below_loop else 0,
                        ready_file=ready,
                    ),
                    env_,
                    echo=echo,
                ).start()
                procs["recorder"] = rec
                if not _wait_ready(rec, ready, RECORDER_START_TIMEOUT):
                    return _fail(procs, "recorder", "the recorder did not start", log_lines, say, t0)
            if emulator is not None and link is not None:
                emulation, where = emulator
                # beside the loop as the bridge is: at its SCHED_FIFO priority in realtime mode (docs/hil.md)
                priority = params.get("regulator_bridge", {}).get("bridge.priority", 0)
                argv = emulator_command(emulation, link, where / "regulators.jsonl", int(priority))
                say(
                    f"bringup: regulator emulator (tau {emulation.tau * 1e3:g} ms, dead time "
                    f"{emulation.dead_time * 1e3:g} ms) on {link}, the regulator bridge on it"
                )
                procs[EMULATOR] = NodeProcess(EMULATOR, argv, env_, echo=echo).start()
                if not _wait_ready(procs[EMULATOR], link, EMULATOR_START_TIMEOUT):
                    return _fail(procs, EMULATOR, "the regulator emulator did not start", log_lines, say, t0)
            order: list[str] = ["regulator_bridge", "twin", "trajectory", "controller", "simulator"]
            for name in [n for n in order if n in params]:
                extra = list((opts.extra_args or {}).get(name, ()))
                procs[name] = NodeProcess(name, node_command(name, params_file, extra), env_, echo=echo).start()
            while True:
                for name, p in procs.items():
                    status = p.poll()
                    if status is None:
                        continue
                    if name == "simulator" and status == 0 and reached_end(status_files["simulator"]):
                        _stop_all(procs)
                        return GraphResult(
                            0, "the simulator reached the end of the run", procs, wall_time=time.monotonic() - t0
                        )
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


def _wait_ready(proc: NodeProcess, ready: Path, timeout: float) -> bool:
    """Wait until a child's ready file is there (the recorder's: its subscriptions taken; the emulator's link: its pty
    open); False on exit or timeout."""
    deadline = time.monotonic() + timeout
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _stop_all(procs: Mapping[str, NodeProcess]) -> None:
    """Stop the nodes (trajectory, controller, simulator, bridge), then the regulator emulator (the bridge's vent has
    reached it), the recorder last."""
    order = [n for n in ("trajectory", "controller", "simulator", "regulator_bridge", "twin") if n in procs]
    threads = [threading.Thread(target=procs[n].stop) for n in order]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if EMULATOR in procs:
        procs[EMULATOR].stop()
    if "recorder" in procs and procs["recorder"].poll() is None:
        time.sleep(0.3)  # let the last messages reach the file
        procs["recorder"].stop(timeout=20.0)


def _fail(
    procs: dict[str, NodeProcess], name: str, reason: str, log_lines: int, say: Callable[[str], None], t0: float
) -> GraphResult:
    _stop_all(procs)
    say(f"bringup: {reason}; stopped the other nodes. Last log lines of {name}:")
    for line in procs[name].tail(log_lines):
        say(f"  {name}| {line}")
    return GraphResult(1, reason, procs, failed=name, wall_time=time.monotonic() - t0)

"""Benchmarks of the real-time graph: ``graph_realtime(duration)`` and ``graph_record(runs)`` (docs/benchmarks.md).

Runs ``softarm bringup`` of a hold scenario in real time (1 kHz control: controller.rate 1000 Hz at
solver.dt 1 ms) with a probe node on the graph and reports:

- ``real_time_factor``: sim time / wall time of the simulator (its diagnostics);
- ``late_share``: share of control periods whose command was published more than 1 ms after the
  period's end (the publication of S_k plus dt), a period without any answer counting as late;
  times are the DDS source timestamps (same machine, same clock); ``unanswered`` / ``answered_late`` split the
  late ones; ``simulator_burst_share``: share of states published less than 0.3 ms after the one before (stepped
  in a catch-up burst after a late tick of the simulator; the controller answers the newest of a burst only);
- ``latency_median_ms`` / ``latency_p99_ms``: command-to-apply latency measured by the simulator, from a
  command's arrival (its subscription callback) to the start of the step that applies it;
- ``command_transport_median_ms`` / ``_p99_ms``: DDS transport of the controller's output (its publication to the
  DDS reception in the probe, source and reception timestamps of the controller state, published right after the
  pressure command by the same node), to add to the above for the latency from the controller's publication;
- ``response_median_ms`` / ``_p99_ms``: publication of S_k to the controller's answer for S_k (transport of the
  state, the controller's update, the answer's publication).

The probe takes raw messages and reads only the stamps it needs, so that it loads the machine little. This module
imports rclpy: ``softarm_ros.bench`` loads it only for these cases.
"""

from __future__ import annotations

import os
import struct
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor

from .. import contract
from ..bag import BagReader
from ..graph import LOOP_PRIORITY, RECORD_PRIORITY, run_graph
from ..nodes.common import message_class, qos_profile
from ..nodes.rclpy_private import take_waiting
from ..paths import config_path
from ..rosenv import local_ros_env
from ..sim.delayed import hold_checks, holds
from ..sim.scenario import load_scenario

__all__ = ["graph_realtime", "graph_record", "record_run_check"]

SCENARIO = """
duration: {duration}
description: benchmark - hold z = 0.18 m in real time
controller: {{}}
trajectory: {{type: setpoints, start: home, t0: 0.5, blend: 0.3, points: [{{z: 0.18, hold: {hold}}}]}}
"""


# SCHED_FIFO priority of the simulator and the controller (the 1 kHz loop) in the benchmark (docs/graph.md, Priorities)
PRIORITY = 20


def graph_realtime(duration: float = 60.0, priority: int = PRIORITY) -> dict[str, Any]:
    """Run the real-time graph of a hold scenario with a probe node on it.

    Parameters
    ----------
    duration:
        Simulated seconds.
    priority:
        ``simulator.priority`` and ``controller_node.priority`` (SCHED_FIFO where permitted; 0: normal scheduling).

    Returns
    -------
    The figures of the module's docstring (real-time factor, late share, latencies, ...) and the simulator's final
    word, JSON-ready.
    """
    env = local_ros_env(dict(os.environ), new_domain=True)
    publish_ns: dict[int, int] = {}  # state stamp -> source time of S_k
    answer_ns: dict[int, int] = {}  # state stamp -> source time of the controller state answering it
    transport_ns: list[int] = []  # controller output: DDS reception - source time
    diags: list[dict[str, str]] = []
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_probe", context=ctx)

    def on_pose(data: bytes, info: Any) -> None:
        sec, nsec = struct.unpack_from("<iI", data, 4)  # header.stamp, after the CDR encapsulation header
        publish_ns[sec * 1_000_000_000 + nsec] = int(info["source_timestamp"])

    def on_state(data: bytes, info: Any) -> None:
        (t,) = struct.unpack_from("<d", data, len(data) - 8)  # "t", the controller state's last value
        answer_ns[round(t * 1e9)] = int(info["source_timestamp"])
        transport_ns.append(int(info["received_timestamp"]) - int(info["source_timestamp"]))

    def on_diag(msg: Any) -> None:
        for s in msg.status:
            if s.name == "softarm/simulator":
                diags.append({kv.key: kv.value for kv in s.values})

    def draining(cb: Any, holder: list[Any]) -> Any:
        def callback(data: bytes, info: Any) -> None:
            cb(data, info)
            for got in take_waiting(holder[0], 1000, info=True):  # one executor dispatch per burst, not per message
                cb(*got)

        return callback

    for key, cb in (("tip_pose", on_pose), ("controller_state", on_state)):
        t = contract.topic(key)
        holder: list[Any] = []
        # The contract's QoS with a deeper reader queue: the probe must not lose the periods it measures when
        # the machine stalls it (the depth is the reader's own; it does not change what the writers offer).
        qos = qos_profile(t.qos)
        qos.depth = 5000
        holder.append(node.create_subscription(message_class(t.type), t.name, draining(cb, holder), qos, raw=True))
    t = contract.topic("diagnostics")
    node.create_subscription(message_class(t.type), t.name, on_diag, qos_profile(t.qos))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and ctx.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    with tempfile.TemporaryDirectory(prefix="softarm_bench_") as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(SCENARIO.format(duration=duration, hold=duration + 10.0), encoding="utf-8")
        t0 = time.monotonic()
        result = run_graph(
            path,
            mode="realtime",
            echo=None,
            env=env,
            extra_args={
                "simulator": [
                    "-p",
                    "simulator.wait_for_subscriber:=bench_probe",
                    "-p",
                    f"simulator.priority:={int(priority)}",
                ],
                "controller": ["-p", f"controller_node.priority:={int(priority)}"],
            },
        )
        wall = time.monotonic() - t0
    time.sleep(0.5)
    stop.set()
    spinner.join(2.0)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    dt_ns = 1_000_000
    stamps = sorted(publish_ns)
    late = 0
    answered_late = 0
    for ns in stamps:
        answer = answer_ns.get(ns)
        if answer is None or answer - publish_ns[ns] > dt_ns + 1_000_000:
            late += 1
            answered_late += answer is not None
    # The simulator's own pacing: a state published less than 0.3 dt after the one before was stepped in a
    # catch-up burst (the simulator's tick came late), and the controller then answers the newest of a burst only.
    pairs = [(publish_ns[b] - publish_ns[a]) for a, b in zip(stamps, stamps[1:]) if b - a == dt_ns]
    burst = float(np.mean(np.array(pairs) < 0.3 * dt_ns)) if pairs else float("nan")
    # The simulator's final diagnostics (at the last step) hold the whole run's statistics; the periodic ones only
    # the newest 1000 commands. If the final message was lost at the exit, its final status (simulator.status_file,
    # written as it exits) has the same figures.
    n_steps = int(round(duration / 1e-3))
    final = [d for d in diags if d.get("step") == str(n_steps) and d.get("latency_over") == "run"]
    last = final[-1] if final else {}
    status = result.statuses.get("simulator", {})
    if not last and "latency_median" in status:
        last = {k: str(status.get(k, "nan")) for k in ("real_time_factor", "latency_median", "latency_p99")}

    def num(key: str) -> float:
        try:
            return float(last.get(key, "nan"))
        except ValueError:
            return float("nan")

    response = np.array([answer_ns[ns] - publish_ns[ns] for ns in stamps if ns in answer_ns], dtype=float) * 1e-6
    transport = np.array(transport_ns, dtype=float) * 1e-6

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else float("nan")

    return {
        "status": result.status,
        "duration_sim_s": duration,
        "priority": int(priority),
        "wall_s": round(wall, 2),
        "real_time_factor": num("real_time_factor"),
        "control_periods": len(stamps),
        "late_share": late / len(stamps) if stamps else float("nan"),
        "unanswered": sum(1 for ns in stamps if ns not in answer_ns),
        "answered_late": answered_late,
        "simulator_burst_share": burst,
        "response_median_ms": pct(response, 50),
        "response_p99_ms": pct(response, 99),
        "latency_median_ms": num("latency_median") * 1e3,
        "latency_p99_ms": num("latency_p99") * 1e3,
        "command_transport_median_ms": pct(transport, 50),
        "command_transport_p99_ms": pct(transport, 99),
        "statistics_from": "final diagnostics" if final else ("simulator status" if last else "none"),
        # the simulator's final word, from its status file (not its log)
        "simulator": (
            f"stopped at t = {float(status.get('t', 'nan')):.6g} s ({status.get('steps')} steps), "
            f"{status.get('level')}: {status.get('message')}"
        )
        if status
        else "",
    }


def record_run_check(scenario: str | Path, bag: str | Path, result: Any) -> dict[str, Any]:
    """Check one recorded bringup run: late share, kicks in holds, recorder drops (docs/graph.md, "Realtime pacing").

    Late or unanswered periods: the simulator's own loop check over the run (its final status). Kicks: from the
    recorded tip poses against the scenario's set-point (:func:`softarm_ros.sim.delayed.hold_checks`: in every
    hold, from 0.5 s after it starts, |z - z_set| never rises more than 0.1 mm above its value then, and is
    within 0.1 mm over the last 0.3 s). Recorder: what it received it wrote, no publisher sequence gap, and every
    step's tip pose S_1..S_N is in the file.

    Parameters
    ----------
    scenario:
        The scenario file the run was started with.
    bag:
        The run's recording.
    result:
        The run's :class:`~softarm_ros.graph.GraphResult`.

    Returns
    -------
    The run's late share and periods, the holds' rise and end error, the recorder's counts, the tip poses missing
    and the wall time, JSON-ready.
    """
    sc = load_scenario(scenario)
    tip = contract.topic("tip_pose").name
    t, z = [], []
    with BagReader(bag) as reader:
        stats = reader.metadata_dict("softarm_recorder")
        for _message, data in reader.decoded(topics=[tip]):
            st = data["header"]["stamp"]
            t.append(st["sec"] + st["nanosec"] * 1e-9)
            z.append(data["pose"]["position"]["z"])
    t_arr, z_arr = np.array(t), np.array(z)
    order = np.argsort(t_arr, kind="stable")
    t_arr, z_arr = t_arr[order], z_arr[order]
    dt = sc.dt  # the plant's solver.dt
    steps = {int(round(x / dt)) for x in t_arr}
    n = int(round(float(result.statuses.get("simulator", {}).get("t", sc.duration)) / dt))
    traj = sc.make_trajectory(np.array([0.0, 0.0, z_arr[0]])) if len(z_arr) else None
    z_des = np.array([traj.sample(float(x)).position[2] for x in t_arr]) if traj is not None else np.zeros(0)
    checks = hold_checks(t_arr, z_arr, z_des, holds(traj, sc.duration)) if traj is not None else []
    loop = result.statuses.get("simulator", {}).get("loop", {})
    return {
        "status": result.status,
        "late_share": float(loop.get("late_share", "nan")),
        "late_periods": loop.get("late_periods"),
        "periods": loop.get("periods"),
        # any delay at all, the schedule's one period included: the share a synchronous loop would call late
        "delayed_periods": loop.get("delayed_periods"),
        "loop_delay_mean_ms": float(loop.get("loop_delay_mean", "nan")) * 1e3,
        "hold_rise_mm": [round(c.rise * 1e3, 4) for c in checks],
        "hold_end_error_mm": [round(c.end_error * 1e3, 4) for c in checks],
        "holds_ok": bool(checks) and all(c.ok() for c in checks),
        "recorder_received": int(stats.get("received", -1)),
        "recorder_written": int(stats.get("written", -1)),
        "recorder_sequence_gaps": int(stats.get("lost_by_sequence", -1)),
        "tip_poses_missing": len(set(range(1, n + 1)) - steps),
        "wall_s": round(result.wall_time, 1),
    }


def graph_record(runs: int = 3, duration: float | None = None) -> dict[str, Any]:
    """``softarm bringup config/scenarios/setpoint.yaml --record`` with every default, ``runs`` times in a row.

    Parameters
    ----------
    runs:
        How many runs.
    duration:
        Simulated seconds of each (None: the scenario's own).

    Returns
    -------
    Every run's :func:`record_run_check`, the median late share and whether every run met the targets (``all_ok``).
    """
    scenario = config_path("scenarios/setpoint.yaml")
    out = []
    for _ in range(runs):
        env = local_ros_env(dict(os.environ), new_domain=True)
        with tempfile.TemporaryDirectory(prefix="softarm_bench_rec_") as tmp:
            bag = Path(tmp) / "run.mcap"
            result = run_graph(
                scenario,
                record=bag,
                duration=duration,
                mode="realtime",
                echo=None,
                env=env,
                record_priority=RECORD_PRIORITY,
                loop_priority=LOOP_PRIORITY,
            )
            out.append(record_run_check(scenario, bag, result))
    shares = [r["late_share"] for r in out]
    return {
        "case": "bringup setpoint.yaml --record, every default (realtime, realtime gains, recorder at SCHED_FIFO "
        "10 below the loop's 20, where permitted)",
        "late_share_median": float(np.median(shares)) if shares else float("nan"),
        "all_ok": all(
            r["status"] == 0
            and r["late_share"] <= 0.01
            and r["holds_ok"]
            and r["recorder_received"] == r["recorder_written"]
            and r["recorder_sequence_gaps"] == 0
            and r["tip_poses_missing"] == 0
            for r in out
        ),
        "runs": out,
    }


def graph_real_arm(runs: int = 3) -> dict[str, Any]:
    """``softarm bringup config/scenarios/real_arm_setpoint.yaml --record``, ``runs`` times: the whole chain (emulated
    mocap, the regulator emulator behind the bridge on a pty, the controller on ``feedback: measured``), with the
    one-process figures of the same scenario beside it (docs/validation.md, "Control from a measured pose").

    Returns
    -------
    Per run the figures of its recording (:func:`~softarm_ros.bench.real_arm.recording_figures`), the controller's
    feedback summary, the loop check and the recorder's counts; the median RMS; the machine's load average.
    """
    from .real_arm import recording_figures, run_figures

    path = config_path("scenarios/real_arm_setpoint.yaml")
    scenario = load_scenario(path)
    out = []
    for _ in range(runs):
        env = local_ros_env(dict(os.environ), new_domain=True)
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory(prefix="softarm_bench_real_arm_") as tmp:
            bag = Path(tmp) / "run.mcap"
            result = run_graph(path, record=bag, mode="realtime", echo=None, env=env, loop_priority=LOOP_PRIORITY)
            run: dict[str, Any] = {"status": result.status, "load_average_1min": load}
            if result.status == 0:
                run["figures"] = recording_figures(scenario, bag)
                run["feedback"] = result.statuses.get("controller", {}).get("feedback", {})
                run["summary"] = result.summary()
            out.append(run)
    rms = [r["figures"]["rms_mm"] for r in out if "figures" in r]
    one_process, _ = run_figures("real_arm_setpoint")
    return {
        "case": "bringup config/scenarios/real_arm_setpoint.yaml --record: emulated mocap 120 Hz, 0.1 mm / 0.05 deg, "
        "5 ms; the regulator emulator (30 ms + 5 ms) behind the bridge at 100 Hz; config/controller_hardware.yaml",
        "rms_mm_median": float(np.median(rms)) if rms else float("nan"),
        "runs": out,
        "one_process": one_process,
    }

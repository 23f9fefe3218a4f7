"""The one config loader: ROS 2 parameter YAML (``/**: ros__parameters:``), validated on load.

Every parameter the package knows is declared once in :data:`SPECS` (type, shape, range, unit).
Files, ``--set KEY=VALUE`` and scenario ``overrides`` all go through :func:`validate`, so an error
always names the key, the value and the allowed range. ROS nodes declare their parameters from the
same table (``descriptor_for``).
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import functools
import math
import re
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from .errors import ConfigError
from .paths import config_path

__all__ = [
    "ROS_BUILTIN",
    "SPECS",
    "ConfigError",
    "Spec",
    "check_value",
    "defaults",
    "closest_key",
    "flatten",
    "load_file",
    "load_parameters",
    "parse_parameters",
    "load_yaml",
    "package_defaults",
    "parse_set",
    "read_text",
    "settings",
    "settings_keys",
    "validate",
    "validate_value",
]


@dataclass(frozen=True)
class Spec:
    """What one parameter may hold."""

    kind: str  # "float", "int", "bool", "str", "vec" (a list of floats of length `size`)
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # lo excluded
    hi_open: bool = False  # hi excluded
    size: int = 3
    unit: str = ""
    doc: str = ""
    choices: tuple[str, ...] = ()
    each_lo: bool = True  # for "vec": the range applies to every element

    def describe_range(self) -> str:
        """Return the allowed range as text, e.g. ``(0, inf)`` or ``[-0.5, 0]``."""
        if self.kind == "str":
            return ("one of " + ", ".join(self.choices)) if self.choices else "any text"
        if self.kind == "bool":
            return "true or false"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        left = "(" if (self.lo is None or self.lo_open) else "["
        right = ")" if (self.hi is None or self.hi_open) else "]"
        rng = f"{left}{lo}, {hi}{right}"
        if self.kind == "vec":
            return f"a list of {self.size} finite numbers, each in {rng}"
        if self.kind == "int":
            return f"an integer in {rng}"
        return f"a finite number in {rng}"


def _pos(unit: str, doc: str) -> Spec:
    return Spec("float", 0.0, None, lo_open=True, unit=unit, doc=doc)


# Every parameter of the package, by topic: its type, range, unit and meaning (docs/parameters.md is generated
# from it; nodes declare their parameters from it; config files and --set are validated against it).
SPECS: dict[str, Spec] = {
    # --- the arm (Table 3; docs/model.md) ---
    "arm.length": _pos("m", "L0, reference length"),
    "arm.area": _pos("m^2", "A, cross-section area"),
    "arm.second_moment": Spec("vec", 0.0, None, lo_open=True, unit="m^4", doc="J = diag(I11, I22, I33)"),
    "arm.youngs_modulus": _pos("Pa", "E"),
    "arm.poisson_ratio": Spec("float", -1.0, 0.5, lo_open=True, unit="", doc="nu; G = E/(2(1+nu))"),
    "arm.density": _pos("kg/m^3", "rho"),
    "arm.viscosity": Spec("float", 0.0, None, unit="Pa s", doc="eta, Kelvin-Voigt shear viscosity (eq. 12)"),
    "arm.chamber_radius": Spec("float", 0.0, None, unit="m", doc="chamber radius; 0 means a plain rod"),
    "arm.chamber_offset": Spec("float", 0.0, None, unit="m", doc="d, chamber centre distance (eq. 10)"),
    "arm.tip_mass": Spec("float", 0.0, None, unit="kg", doc="m_t"),
    "arm.tip_inertia": Spec("vec", 0.0, None, unit="kg m^2", doc="J_t, body frame"),
    "arm.gravity": Spec("vec", None, None, unit="m/s^2", doc="G, base frame"),
    # --- the solver (docs/engine.md) ---
    "solver.n_nodes": Spec("int", 2, 10000, unit="", doc="N, spatial steps (N + 1 nodes)"),
    "solver.dt": Spec("float", 0.0, 1.0, lo_open=True, unit="s", doc="time step"),
    "solver.alpha": Spec("float", -0.5, 0.0, unit="", doc="BDF-alpha parameter (eq. 28)"),
    "solver.tolerance": Spec("float", 0.0, 1.0, lo_open=True, unit="N, N m", doc="shooting residual norm"),
    "solver.max_iterations": Spec("int", 1, 10000, unit="", doc="Newton iterations per solve"),
    "solver.shooting": Spec(
        "str",
        choices=("auto", "multiple"),
        unit="",
        doc="auto: single shooting, multiple shooting where it fails and lambda*L > 8 "
        "(every wave family, docs/engine.md), after an integration overflows, or "
        "always beyond lambda*L = 20; multiple: always multiple shooting",
    ),
    "solver.startup_steps": Spec(
        "int",
        0,
        1000,
        unit="",
        doc="steps after the initial condition taken in "
        "sub-steps, the first an implicit-Euler one (the restart of a multistep scheme "
        "after an input jump); 0: plain BDF-alpha from the rest history",
    ),
    "solver.startup_jump": Spec(
        "float",
        0.0,
        1e7,
        unit="Pa",
        doc="a held pressure that changes by more than "
        "this (any chamber) is an input jump and restarts the scheme; smaller changes "
        "are taken plainly (their first-order error is about 5 um of tip path per kPa "
        "at dt = 1 ms, docs/model.md); 0: every change after a hold",
    ),
    # --- the chambers' regulators of the simulated plant (docs/model.md, "The regulators and the sensor") ---
    "regulator.time_constant": Spec(
        "float", 0.0, 10.0, unit="s", doc="tau: each applied pressure follows its command with this lag; 0: none"
    ),
    "regulator.dead_time": Spec(
        "float", 0.0, 1.0, unit="s", doc="Td: the command reaches the regulator this late (whole steps); 0: none"
    ),
    "regulator.noise": Spec(
        "float", 0.0, 1e5, unit="Pa", doc="std of the white noise on the measured pressures (not the applied)"
    ),
    "regulator.resolution": Spec(
        "float", 0.0, 1e5, unit="Pa", doc="the applied pressures are multiples of this; 0: continuous"
    ),
    "regulator.seed": Spec("int", 0, 2**31 - 1, unit="", doc="seed of the measurement noise (a run is reproducible)"),
    # --- the emulated motion capture of the simulated plant (docs/model.md, "The regulators and the sensor") ---
    "sensor.rate": Spec("float", 0.0, 1e5, unit="Hz", doc="samples per second, each at a step; 0: every step"),
    "sensor.position_noise": Spec("float", 0.0, 1.0, unit="m", doc="std of the white noise on each position axis"),
    "sensor.orientation_noise": Spec(
        "float", 0.0, math.pi, unit="rad", doc="std of each axis of a random rotation vector applied to the pose"
    ),
    "sensor.latency": Spec(
        "float", 0.0, 10.0, unit="s", doc="a pose true at t is delivered at t + latency (stamped t)"
    ),
    "sensor.seed": Spec("int", 0, 2**31 - 1, unit="", doc="seed of the noise (a run is reproducible)"),
    "sensor.world_to_base": Spec(
        "vec",
        None,
        None,
        size=7,
        unit="m, quaternion",
        doc="[x, y, z, qx, qy, qz, qw]: the base frame's pose in the capture frame, p_world = R(q) p_base + "
        "[x, y, z] (q normalised; not zero)",
    ),
    "sensor.marker_offset": Spec(
        "vec", None, None, unit="m", doc="the rigid body's origin in the tip section's frame: r(L) + R(L) offset"
    ),
    "sensor.frame_id": Spec("str", unit="", doc="the capture frame's name (the emulated pose's header frame)"),
    # --- the simulator node (docs/graph.md) ---
    "simulator.mode": Spec(
        "str",
        choices=("realtime", "fast", "lockstep"),
        unit="",
        doc="realtime (paced by the wall clock), fast (as fast as possible), lockstep "
        "(each step waits for the controller's command for that step)",
    ),
    "simulator.rate_factor": Spec(
        "float", 0.0, 100.0, lo_open=True, unit="", doc="sim seconds per wall second in realtime mode"
    ),
    "simulator.input": Spec(
        "str",
        choices=("pressure_cmd", "pressure_measured"),
        unit="",
        doc="which pressures drive the model: the commands or the bridge's measurements",
    ),
    "simulator.command_timeout": Spec(
        "float",
        0.0,
        3600.0,
        unit="s",
        doc="sim time the last command is held when commands stop arriving; then the chambers vent to zero",
    ),
    "simulator.answer_wait": Spec(
        "float",
        0.0,
        10.0,
        unit="s",
        doc="realtime mode: wall time a step may wait past its due time for the "
        "controller's answer to the state before it (the loop stays closed "
        "through the graph's jitter; docs/graph.md); 0: never wait, as a physical "
        "plant does not",
    ),
    "simulator.lockstep_timeout": Spec(
        "float",
        0.0,
        3600.0,
        lo_open=True,
        unit="s",
        doc="lockstep: wall time to wait for a step's command before the step goes ahead with the held command",
    ),
    "simulator.initial_pressure": Spec(
        "vec",
        0.0,
        None,
        unit="Pa",
        doc="pressures of the initial static state and of the command held until the first one arrives",
    ),
    "simulator.max_pressure": Spec(
        "float", 0.0, 1.0e7, lo_open=True, unit="Pa", doc="commands above this (gauge) are rejected as over-limit"
    ),
    "simulator.duration": Spec(
        "float", 0.0, None, unit="s", doc="sim time at which the simulator stops and exits; 0 runs until stopped"
    ),
    "simulator.backbone_every": Spec("int", 1, 100000, unit="steps", doc="publish the backbone every n steps"),
    "simulator.diagnostics_period": Spec(
        "float", 0.0, 3600.0, lo_open=True, unit="s", doc="sim time between /diagnostics messages"
    ),
    "simulator.wait_for_command": Spec(
        "bool",
        unit="",
        doc="hold the initial state (republishing it) until the first command arrives, then start the clock",
    ),
    "simulator.wait_for_subscriber": Spec(
        "str",
        unit="",
        doc="node (e.g. the recorder) that must be subscribed to "
        "the simulator's topics (those it takes), all matched, before the clock "
        "starts; empty: none",
    ),
    "simulator.scenario": Spec(
        "str",
        unit="",
        doc="scenario file whose disturbance schedule the simulator "
        "applies (empty: none; the disturbance topic adds to it)",
    ),
    "simulator.priority": Spec(
        "int",
        0,
        99,
        unit="",
        doc="SCHED_FIFO priority of the simulator in realtime "
        "and lockstep mode where permitted (0: normal scheduling; not in fast mode)",
    ),
    "simulator.max_disturbance_force": Spec(
        "float",
        0.0,
        1e6,
        lo_open=True,
        unit="N",
        doc="largest disturbance force |F| accepted from the disturbance topic; a larger one is rejected and counted",
    ),
    "simulator.max_disturbance_moment": Spec(
        "float",
        0.0,
        1e5,
        lo_open=True,
        unit="N m",
        doc="largest disturbance moment |M| accepted from the disturbance topic; a larger one is rejected and counted",
    ),
    "simulator.max_loop_delay": Spec(
        "float",
        0.0,
        10.0,
        unit="s",
        doc="loop delay the controller's gains tolerate (bringup derives it from "
        "the gains, docs/graph.md); above it the simulator's loop check warns; "
        "0: no delay check",
    ),
    "simulator.command_period": Spec(
        "float",
        0.0,
        10.0,
        unit="s",
        doc="period between new commands by design (a controller on measured feedback updates at controller.rate, "
        "not once a state; bringup derives it): the loop check counts a step late only when its command is older "
        "than that; 0: a command every step",
    ),
    "simulator.status_file": Spec(
        "str", unit="", doc="JSON file the simulator writes its final status to (bringup reads it); empty: none"
    ),
    "simulator.run_id": Spec(
        "str",
        unit="",
        doc="the run the simulator belongs to (bringup draws one): with simulator.command_sources, only commands "
        "of a publisher whose process says this run id in its /diagnostics (the controller's run_id) are taken; "
        "empty: sources by node name only",
    ),
    "simulator.command_sources": Spec(
        "str",
        unit="",
        doc="node names (comma-separated, in the simulator's namespace) whose messages on its input are taken; "
        "any other publisher's are rejected and counted (foreign_publisher); bringup: the controller, or the "
        "regulator bridge on pressure_measured; empty: every publisher's are taken",
    ),
    # --- the control law's gains and limits (docs/model.md, "The control law in one frame") ---
    "controller.c1": Spec("float", 0.0, 1e6, unit="", doc="sliding surface weight of e1 (eq. 19)"),
    "controller.c2": Spec("float", 0.0, 1e6, lo_open=True, unit="s", doc="sliding surface weight of e2 (eq. 19)"),
    "controller.c3": Spec("float", 0.0, 1e6, unit="1/s", doc="sliding surface weight of the integral of e1"),
    "controller.k1": Spec("float", 0.0, 1e7, unit="1/s", doc="reaching law gain on sigma (eq. 23)"),
    "controller.k2": Spec("float", 0.0, 1e7, unit="", doc="reaching law gain on sat(sigma/phi) (eq. 23)"),
    "controller.phi": Spec("float", 0.0, 1e6, lo_open=True, unit="m", doc="boundary layer of sat (eq. 21)"),
    "controller.saturation": Spec("str", choices=("printed", "clip"), doc="eq. 21 as printed, or clip(sigma/phi)"),
    "controller.rate": Spec("float", 0.0, 1e5, lo_open=True, unit="Hz", doc="controller update rate"),
    "controller.p_min": Spec("float", -1e5, 1e6, unit="Pa", doc="lowest chamber pressure command (gauge)"),
    "controller.p_max": Spec("float", -1e5, 1e6, unit="Pa", doc="highest chamber pressure command (gauge)"),
    "controller.slew_rate": Spec("float", 0.0, 1e10, lo_open=True, unit="Pa/s", doc="max command change rate"),
    "controller.mode": Spec(
        "str",
        choices=("extension", "position3d"),
        doc="extension: the paper's law on the tip height (eq. 18-27); position3d: inverse-statics feedforward and "
        "task-space PID on the 3-D tip (docs/model.md, \"3-D position control\")",
    ),
    "controller.position3d.kp": Spec(
        "vec", 0.0, 1e4, unit="", doc="position3d: proportional gains along base x, y, z (static loop gains)"
    ),
    "controller.position3d.kd": Spec("vec", 0.0, 1e3, unit="s", doc="position3d: derivative gains along x, y, z"),
    "controller.position3d.ki": Spec("vec", 0.0, 1e5, unit="1/s", doc="position3d: integral gains along x, y, z"),
    "controller.position3d.lead": Spec(
        "vec", 0.0, 10.0, unit="s", doc="position3d: feedforward at r_des + lead v_des + lead2 a_des, per axis"
    ),
    "controller.position3d.lead2": Spec(
        "vec", 0.0, 100.0, unit="s^2", doc="position3d: the feedforward's acceleration lead per axis (1/omega_n^2)"
    ),
    "controller.position3d.model_period": Spec(
        "float", 0.0, 10.0, lo_open=True, unit="s", doc="position3d: period of the exact inverse-statics refresh"
    ),
    "controller.position3d.jacobian_period": Spec(
        "float", 0.0, 100.0, lo_open=True, unit="s", doc="position3d: period of the tip Jacobian's refresh"
    ),
    "controller.allocation": Spec("str", choices=("equal", "orientation_hold"), doc="eq. 27, or F_z + tip moment"),
    "controller.force_source": Spec(
        "str",
        choices=("plant", "estimate", "setpoint"),
        doc="where n_L comes from: the plant's state, the estimate from the measured tip, or the model at the "
        "set-point ahead of the regulators' lag (docs/model.md, \"Control from a measured pose\")",
    ),
    "controller.feedback": Spec(
        "str",
        choices=("state", "measured"),
        doc="what the law is fed: the tip state (pose, twist, wrench) or the tip estimated from a measured pose stream",
    ),
    "controller.kp_theta": Spec("float", 0.0, 1e6, unit="1/s^2", doc="orientation hold: tilt stiffness"),
    "controller.kd_theta": Spec("float", 0.0, 1e4, unit="1/s", doc="orientation hold: tilt damping"),
    "controller.projection": Spec(
        "str", choices=("base_z", "tip_axis"), doc="axial force from F_p: F_p,z / (R_L e3)_z, or (R_L^T F_p)_z"
    ),
    "controller.max_loop_delay": Spec(
        "float",
        0.0,
        10.0,
        unit="s",
        doc="loop delay the gains tolerate; 0: derived from the gains (delay "
        "margin of the linearised loop to 30 deg, docs/graph.md)",
    ),
    # --- the live digital twin (docs/model.md, "The twin") ---
    "twin.enabled": Spec("bool", unit="", doc="run the twin beside the loop (needs controller.feedback: measured)"),
    "twin.adapt": Spec("bool", unit="", doc="the controller's model takes the twin's fitted stiffness and tip mass"),
    "twin.forgetting": Spec(
        "float", 0.9, 1.0, lo_open=True, unit="", doc="the fit's forgetting factor per capture pose (1: none)"
    ),
    "twin.window": _pos("s", "the residuals' averaging window"),
    "twin.threshold": _pos("", "standard errors of a window's mean residual that name a fault"),
    "twin.update_period": _pos("s", "between two hand-overs of the fitted parameters to the controller"),
    "twin.max_change": _pos(
        "", "largest relative change of a parameter the controller takes at one hand-over (a bumpless hand-over)"
    ),
    "twin.stiffness_prior": _pos("", "relative std of the stiffness scale before any data"),
    "twin.viscosity_prior": _pos("", "relative std of the viscosity scale before any data"),
    "twin.tip_mass_prior": _pos("", "relative std of the tip mass before any data"),
    # --- the tip estimator of a measured pose stream (docs/model.md, "The tip estimator") ---
    "estimator.vent_after": Spec(
        "float",
        0.0,
        3600.0,
        lo_open=True,
        unit="s",
        doc="stale this long (no pose fused): the controller vents (zero command; the node stops commanding)",
    ),
    "estimator.process_noise": _pos(
        "m s^-5/2", "sqrt of the white jerk's spectral density (constant-acceleration model)"
    ),
    "estimator.angular_process_noise": _pos(
        "rad s^-3/2", "sqrt of the white angular acceleration's spectral density (constant-rate model)"
    ),
    "estimator.position_noise": Spec(
        "float", 0.0, 1.0, unit="m", doc="the measurement's std per axis; 0: the sensor's (sensor.position_noise)"
    ),
    "estimator.orientation_noise": Spec(
        "float",
        0.0,
        math.pi,
        unit="rad",
        doc="the measurement's std per axis; 0: the sensor's (sensor.orientation_noise)",
    ),
    "estimator.outlier_restart": Spec(
        "int",
        1,
        1000,
        unit="",
        doc="this many outliers in a row restart the track from the newest pose (the model lost the motion)",
    ),
    "estimator.gate": Spec(
        "float", 0.5, 1.0, hi_open=True, unit="", doc="probability of the chi-square gate (3 dof) on the innovation"
    ),
    "estimator.hold_after": _pos("s", "no sample fused for longer than this (stamp to control instant): HOLD"),
    "estimator.max_horizon": _pos("s", "prediction beyond this: STALE (the state held at the bound)"),
    "estimator.hold_extrapolation": Spec(
        "str",
        choices=("acceleration", "velocity", "position"),
        doc="beyond hold_after the prediction carries on with the acceleration (the model), the velocity, or "
        "holds the position",
    ),
    "estimator.initial_velocity": _pos("m/s", "std of the first sample's velocity (taken as zero)"),
    "estimator.initial_acceleration": _pos("m/s^2", "std of the first sample's acceleration (taken as zero)"),
    "estimator.initial_angular_velocity": _pos("rad/s", "std of the first sample's angular velocity (taken as zero)"),
    # --- the controller node (docs/graph.md) ---
    "controller_node.sync": Spec(
        "str",
        choices=("latest", "exact"),
        unit="",
        doc="set-point used for the state of t_k: the newest one (latest), or "
        "wait for the one stamped t_k (exact, lockstep)",
    ),
    "controller_node.wait_for_subscriber": Spec(
        "str",
        unit="",
        doc="node (e.g. the recorder) that must be "
        "subscribed to the controller's topics, all matched, before it "
        "publishes a command; empty: none",
    ),
    "controller_node.priority": Spec(
        "int", 0, 99, unit="", doc="SCHED_FIFO priority of the controller where permitted (0: normal scheduling)"
    ),
    "controller_node.status_file": Spec(
        "str", unit="", doc="JSON file the controller writes its final status to (bringup reads it); empty: none"
    ),
    "controller_node.run_id": Spec(
        "str",
        unit="",
        doc="the run the controller belongs to (bringup draws one), said in its /diagnostics (value run_id) so that "
        "its simulator knows its commands; empty: none",
    ),
    # --- the twin node (docs/model.md, "The twin") ---
    "twin_node.save_path": Spec(
        "str", unit="", doc="parameter file the twin's ~/save service writes the fitted arm to (relative: the cwd)"
    ),
    "twin_node.priority": Spec(
        "int", 0, 99, unit="", doc="SCHED_FIFO priority of the twin where permitted (0: normal scheduling)"
    ),
    "twin_node.status_file": Spec(
        "str", unit="", doc="JSON file the twin writes its run's summary to at shutdown (bringup reads it); empty: none"
    ),
    # --- the trajectory node (docs/graph.md) ---
    "trajectory_node.scenario": Spec("str", unit="", doc="scenario file whose trajectory section is published"),
    "trajectory_node.section": Spec(
        "str", unit="", doc="the trajectory section as inline YAML (used when trajectory_node.scenario is empty)"
    ),
    "trajectory_node.rate": Spec(
        "float",
        0.0,
        1e5,
        lo_open=True,
        unit="Hz",
        doc="publishing rate without sim time (with /clock: one set-point per tick)",
    ),
    "trajectory_node.wait_for_subscriber": Spec(
        "str",
        unit="",
        doc="node (e.g. the recorder) that must be "
        "subscribed to the set-point, all matched, before it is published; "
        "empty: none",
    ),
    "trajectory_node.priority": Spec(
        "int",
        0,
        99,
        unit="",
        doc="SCHED_FIFO priority of the trajectory node where permitted (0: normal scheduling)",
    ),
    # --- the workspace set-points are clamped to (docs/graph.md) ---
    "workspace.z_min": Spec(
        "float",
        None,
        None,
        unit="m",
        doc="lowest reachable tip height (base frame); set-points below are clamped and counted",
    ),
    "workspace.z_max": Spec(
        "float",
        None,
        None,
        unit="m",
        doc="highest reachable tip height (base frame); set-points above are clamped and counted",
    ),
    "workspace.radius": Spec(
        "float",
        0.0,
        None,
        unit="m",
        doc="largest reachable distance of the tip from the base axis; set-points beyond are clamped and counted",
    ),
    "workspace.source": Spec(
        "str",
        choices=("box", "computed"),
        doc="box: clamp to z_min, z_max, radius only; computed: also to the reachable set of the pressure cube "
        "(softarm workspace, cached per arm; docs/model.md, \"The workspace\")",
    ),
    "workspace.resolution": Spec(
        "int",
        3,
        101,
        unit="",
        doc="pressure grid points per axis of the computed workspace (resolution^3 static solves, cached)",
    ),
    # --- the regulator bridge (docs/hil.md) ---
    "bridge.transport": Spec(
        "str",
        choices=("serial", "modbus_tcp", "modbus_rtu"),
        doc="link to the regulators: the line protocol on a serial port, or Modbus",
    ),
    "bridge.port": Spec("str", doc="serial port (line protocol or Modbus RTU), e.g. /dev/ttyACM0"),
    "bridge.baud": Spec("int", 50, 12_000_000, unit="bit/s", doc="serial baud rate (8N1)"),
    "bridge.reply_timeout": Spec("float", 0.0, 5.0, lo_open=True, unit="s", doc="wait for one reply"),
    "bridge.rate": Spec(
        "float",
        0.0,
        5000.0,
        lo_open=True,
        unit="Hz",
        doc="device cycle rate (one exchange, one measured message per cycle)",
    ),
    "bridge.p_max": Spec(
        "float",
        0.0,
        1e6,
        lo_open=True,
        unit="Pa",
        doc="highest chamber pressure; commands above are rejected, output clamped",
    ),
    "bridge.slew": Spec("float", 0.0, 1e10, lo_open=True, unit="Pa/s", doc="max change of a sent pressure"),
    "bridge.watchdog_timeout": Spec(
        "float", 0.0, 60.0, lo_open=True, unit="s", doc="vent when no valid command arrives for this long"
    ),
    "bridge.lost_after": Spec("int", 1, 1000, doc="failed exchanges in a row that mean the device is lost"),
    "bridge.backoff_min": Spec("float", 0.0, 60.0, lo_open=True, unit="s", doc="first reconnect delay"),
    "bridge.backoff_max": Spec("float", 0.0, 600.0, lo_open=True, unit="s", doc="reconnect delay cap"),
    "bridge.diagnostics_rate": Spec("float", 0.0, 100.0, lo_open=True, unit="Hz", doc="/diagnostics rate"),
    "bridge.modbus.host": Spec("str", doc="Modbus TCP host"),
    "bridge.modbus.port": Spec("int", 0, 65535, doc="Modbus TCP port"),
    "bridge.modbus.unit": Spec("int", 0, 247, doc="Modbus unit (device) id"),
    "bridge.modbus.setpoint_register": Spec("int", 0, 65533, doc="first of 3 set-point holding registers"),
    "bridge.modbus.measured_register": Spec("int", 0, 65533, doc="first of 3 measured holding registers"),
    "bridge.modbus.vent_register": Spec("int", -1, 65535, doc="register written 1 to vent (-1: none)"),
    "bridge.modbus.scale": Spec("float", 0.0, 1e6, lo_open=True, unit="Pa/count", doc="register scaling"),
    "bridge.device_link_timeout": Spec(
        "float",
        0.0,
        60.0,
        unit="s",
        doc="set on the device when the link opens (line protocol LINK): it "
        "vents by itself after this long without a request (0: leave "
        "the device's own)",
    ),
    "bridge.priority": Spec(
        "int",
        0,
        99,
        unit="",
        doc="SCHED_FIFO priority of the bridge where permitted (0: normal scheduling); beside a realtime graph at "
        "SCHED_FIFO it should have the loop's, or its DDS threads starve and commands reach it late or not at all",
    ),
    "bridge.autostart": Spec(
        "str",
        choices=("unconfigured", "inactive", "active"),
        doc="lifecycle state the node drives itself to at start (unconfigured: wait for "
        "configure/activate on ~/change_state; bringup and the launch file: active)",
    ),
    "bridge.status_file": Spec(
        "str",
        unit="",
        doc="JSON file the bridge writes its final status to (link losses, vents, failed transitions; bringup reads "
        "it); empty: none",
    ),
    # --- softarm simulate (docs/configuration.md) ---
    "simulate.wall_time_warning": Spec(
        "float",
        0.0,
        None,
        unit="s",
        doc="softarm simulate warns, with its "
        "estimate, when the run's measured pace means more wall time than "
        "this (0: never)",
    ),
    # --- reading recordings (docs/recordings.md, "Bounds") ---
    "bag.max_chunk_bytes": Spec(
        "int",
        1024,
        2**40,
        unit="bytes",
        doc="largest decompressed size of one MCAP chunk the reader accepts (as its record states it, checked "
        "before decompressing; a frame that decompresses past its stated size is a damaged chunk), and of the "
        "messages waiting when chunks that overlap in time are merged in log-time order; past it the file is "
        "refused in one line",
    ),
    "bag.max_decompressed_bytes": Spec(
        "int",
        1024,
        2**50,
        unit="bytes",
        doc="largest decompressed size of all the chunks of one MCAP file (each pass the reader makes through "
        "them); past it the file is refused in one line",
    ),
}


# ---- numbers as ROS 2 reads them (docs/configuration.md "Number forms") ----
class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats, as ROS 2's parameter parser reads them.

    PyYAML follows YAML 1.1, where a float needs a dot and a signed exponent: ``4e5``, ``1.0e6`` and
    ``1e-6`` are text there. ROS 2 (rcl_yaml_param_parser) and YAML 1.2 read them as floats; so does
    this loader, with the same value as ``400000.0``. Quoted scalars stay text.
    """


_FLOAT_TAG = "tag:yaml.org,2002:float"
_YAML12_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)?
    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
# after the int resolver (resolvers are tried in order), so "150" stays an int
_Loader.add_implicit_resolver(_FLOAT_TAG, _YAML12_FLOAT, list("-+0123456789."))


def load_yaml(text: str) -> Any:
    """Parse YAML text as the package's files are read: safe, with YAML 1.2 (ROS 2) number forms."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


# Parameters every ROS 2 node has (rclpy declares them): allowed in a parameter file, not validated here.
ROS_BUILTIN = ("use_sim_time", "start_type_description_service")
_ROS_BUILTIN_PREFIXES = ("qos_overrides.",)


def _ros_builtin(key: str) -> bool:
    return key in ROS_BUILTIN or key.startswith(_ROS_BUILTIN_PREFIXES)


def closest_key(key: str) -> str | None:
    """Return the known parameter nearest to a misspelt ``key`` (difflib), or None if none is near."""
    names = list(SPECS)
    found = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    if not found and "." in key:  # the right leaf in another group, or a leaf near a known one
        leaf = key.rsplit(".", 1)[1]
        leaves = {n.rsplit(".", 1)[1]: n for n in names}
        near = difflib.get_close_matches(leaf, list(leaves), n=1, cutoff=0.75)
        found = [leaves[near[0]]] if near else []
    return found[0] if found else None


def _unknown(key: str, prefix: str) -> ConfigError:
    near = closest_key(key)
    hint = f" (did you mean '{near}'?)" if near else " (see docs/configuration.md for the known parameters)"
    return ConfigError(f"{prefix}unknown parameter {key!r}{hint}")


def defaults() -> dict[str, Any]:
    """Return the validated defaults of ``config/arm.yaml`` (the paper's arm and solver)."""
    return load_file(config_path("arm.yaml"))


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested parameter dicts into dotted ROS parameter names."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def load_parameters(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read a ROS 2 parameter YAML file into flat, unvalidated ``{name: value}``.

    Sections ``/**`` (all nodes) and, if given, ``node`` (or ``/node``) are merged in that order.
    """
    path = Path(path)
    return parse_parameters(read_text(path, "parameter file"), str(path), node)


def parse_parameters(text: str, path: str, node: str | None = None) -> dict[str, Any]:
    """Parse the text of a ROS 2 parameter file (one on disk, or one a recording holds) as :func:`load_parameters`.

    Parameters
    ----------
    text:
        The file's text.
    path:
        Where it comes from, for the errors.
    node:
        The node whose section is merged over ``/**`` (as ``node`` or ``/node``), if any.

    Returns
    -------
    Flat, unvalidated ``{name: value}``; a malformed text is a one-line :class:`ConfigError`.
    """
    try:
        doc = load_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({_one_line(exc)})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid YAML (nested too deeply)") from None
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{path}: expected a ROS parameter file ('/**: ros__parameters: ...')")
    out: dict[str, Any] = {}
    sections = ["/**"] + ([node, "/" + node] if node else [])
    found = False
    for section in sections:
        body = doc.get(section)
        if body is None:
            continue
        if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
            raise ConfigError(f"{path}: section '{section}' has no 'ros__parameters' mapping")
        out.update(flatten(body["ros__parameters"]))
        found = True
    if not found:
        raise ConfigError(f"{path}: no '/**' section with 'ros__parameters'")
    return out


def read_text(path: str | Path, what: str = "file") -> str:
    """Read a UTF-8 text file, or raise a one-line :class:`ConfigError` naming the file and the reason."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a {what}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if b"\x00" in raw:
        raise ConfigError(f"{path}: is a binary file, not a YAML {what}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); a {what} is UTF-8 YAML"
        ) from None
    return text.removeprefix("\ufeff")


def load_file(path: str | Path, node: str | None = None, known_only: bool = True) -> dict[str, Any]:
    """Load and validate a parameter file over the package defaults it does not set."""
    raw = load_parameters(path, node)
    return validate(raw, known_only=known_only, where=str(path))


def validate_value(key: str, value: Any, where: str = "") -> Any:
    """Check one value against its spec and return it normalised (float, int, list of floats...)."""
    prefix = f"{where}: " if where else ""
    spec = SPECS.get(key)
    if spec is None:
        raise _unknown(key, prefix)
    return check_value(spec, value, f"{prefix}{key}")


def check_value(spec: Spec, value: Any, label: str) -> Any:
    """Check ``value`` against ``spec`` and return it normalised; the error names ``label`` and the range."""
    bad = f"{label} = {value!r}: must be {spec.describe_range()}"
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(bad)
        return value
    if spec.kind == "str":
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise ConfigError(bad)
        return value
    if spec.kind == "vec":
        if not isinstance(value, (list, tuple)) or len(value) != spec.size:
            raise ConfigError(bad)
        return [_check_number(spec, v, bad) for v in value]
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(bad)
        _check_range(spec, float(value), bad)
        return int(value)
    return _check_number(spec, value, bad)


def _check_number(spec: Spec, value: Any, bad: str) -> float:
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            raise ConfigError(bad) from None
        raise ConfigError(f"{bad} (the value is quoted, so it is text: write the number without quotes)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(bad)
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(bad)
    _check_range(spec, value, bad)
    return value


def _check_range(spec: Spec, value: float, bad: str) -> None:
    if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
        raise ConfigError(bad)
    if spec.hi is not None and (value > spec.hi or (spec.hi_open and value == spec.hi)):
        raise ConfigError(bad)


def validate(
    values: Mapping[str, Any],
    base: Mapping[str, Any] | None = None,
    known_only: bool = True,
    where: str = "",
) -> dict[str, Any]:
    """Validate ``values`` and merge them over ``base`` (default: the package's arm.yaml defaults).

    Unknown keys are an error naming the closest known key when ``known_only``; otherwise they pass
    through unchecked. ROS 2's own node parameters (:data:`ROS_BUILTIN`, ``qos_overrides.*``) pass through.
    """
    merged: dict[str, Any] = dict(_builtin_defaults() if base is None else base)
    for key, value in values.items():
        key = str(key)
        if key in SPECS:
            merged[key] = validate_value(key, value, where)
        elif known_only and not _ros_builtin(key):
            raise _unknown(key, f"{where}: " if where else "")
        else:
            merged[key] = value
    return merged


_DEFAULTS_CACHE: dict[str, Any] | None = None


def _builtin_defaults() -> dict[str, Any]:
    global _DEFAULTS_CACHE
    if _DEFAULTS_CACHE is None:
        raw = load_parameters(config_path("arm.yaml"))
        checked = {k: validate_value(k, v, "config/arm.yaml") for k, v in raw.items()}
        _DEFAULTS_CACHE = checked
    return dict(_DEFAULTS_CACHE)


def parse_set(item: str) -> tuple[str, Any]:
    """Parse ``KEY=VALUE`` (VALUE read as YAML 1.2: ``150``, ``4e5``, ``[0, 0, 0]``) without validating it."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. arm.viscosity=150")
    try:
        value = load_yaml(text)
    except (yaml.YAMLError, RecursionError):
        raise ConfigError(f"--set {item!r}: value is not valid YAML") from None
    return key, value


def apply_sets(params: Mapping[str, Any], items: Iterable[str]) -> dict[str, Any]:
    """Apply ``--set KEY=VALUE`` items to validated parameters."""
    return validate(dict(parse_set(i) for i in items), base=params, where="--set")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


# ---- typed settings: one dataclass per parameter group, built at the edge from SPECS and config/*.yaml ----
# The files whose values are the package's defaults, later ones over earlier ones (as the nodes read them);
# controller_realtime.yaml is an alternative gain set, not a default.
DEFAULT_FILES = ("arm.yaml", "controller.yaml", "nodes.yaml", "bridge.yaml")

_S = TypeVar("_S")


@functools.cache
def _package_defaults() -> dict[str, Any]:
    values: dict[str, Any] = {}
    for name in DEFAULT_FILES:
        values = validate(load_parameters(config_path(name)), base=values, where=f"config/{name}")
    return values


def package_defaults() -> dict[str, Any]:
    """Return the validated defaults of every parameter, from the files of :data:`DEFAULT_FILES`."""
    return dict(_package_defaults())


def _is_settings(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(getattr(hint, "GROUP", None), str)


@functools.cache
def _fields(cls: type) -> tuple[tuple[str, str, Spec | None, Any], ...]:
    """Each field's name, parameter key, spec and conversion (an enum, or the nested settings class: spec None)."""
    hints = typing.get_type_hints(cls)
    group = cls.GROUP  # type: ignore[attr-defined]
    out: list[tuple[str, str, Spec | None, Any]] = []
    for f in dataclasses.fields(cls):
        key = f"{group}.{f.name}"
        hint: Any = hints.get(f.name)
        if _is_settings(hint):  # a sub-group (bridge.modbus.* inside bridge.*): its GROUP is this field's key
            if hint.GROUP != key:
                raise TypeError(f"{cls.__name__}.{f.name}: {hint.__name__}.GROUP must be {key!r}")
            out.append((f.name, key, None, hint))
            continue
        if key not in SPECS:
            raise TypeError(f"{cls.__name__}.{f.name}: no parameter {key!r} in config.SPECS")
        convert = hint if isinstance(hint, type) and issubclass(hint, enum.Enum) else None
        out.append((f.name, key, SPECS[key], convert))
    return tuple(out)


def settings_keys(cls: type) -> tuple[str, ...]:
    """Return the parameter keys the settings class ``cls`` holds (a sub-group's keys included), in field order."""
    keys: list[str] = []
    for _name, key, spec, sub in _fields(cls):
        keys.extend(settings_keys(sub) if spec is None else (key,))
    return tuple(keys)


def settings(cls: type[_S], params: Mapping[str, Any]) -> _S:
    """Build the typed settings ``cls`` (a dataclass with ``GROUP``) from flat validated parameters.

    Field ``f`` holds ``params["GROUP.f"]``, or the package default (:func:`package_defaults`) where ``params``
    lacks it, so a default is written once, in ``config/``; a float is a float, an int an int, a vector a
    float64 array and a field annotated with an enum that enum's member. A field annotated with another settings
    class whose ``GROUP`` is ``"GROUP.f"`` holds that sub-group, built the same way.

    Parameters
    ----------
    cls:
        A frozen dataclass with a class attribute ``GROUP`` and a field (without default) per parameter of its group.
    params:
        Flat validated parameters (``{"bridge.rate": 100.0, ...}``); keys of other groups are ignored.

    Returns
    -------
    The settings object.
    """
    base = _package_defaults()
    kwargs: dict[str, Any] = {}
    for name, key, spec, convert in _fields(cls):  # type: ignore[arg-type]
        if spec is None:
            kwargs[name] = settings(convert, params)
            continue
        value = params[key] if key in params else base[key]
        if spec.kind == "vec":
            value = np.array(value, dtype=float)
        elif spec.kind == "float":
            value = float(value)
        elif spec.kind == "int":
            value = int(value)
        if convert is not None:
            value = convert(value)
        kwargs[name] = value
    return cls(**kwargs)

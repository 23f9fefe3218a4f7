"""Scenario files: the shipped ones load; every malformed one is a one-line ScenarioError naming the problem."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from softarm_ros.control import build_controller
from softarm_ros.errors import ScenarioError
from softarm_ros.graph import node_parameters
from softarm_ros.sim import load_scenario, make_arm, parse_scenario, run_scenario
from softarm_ros.sim.scenario import DisturbanceSchedule

CLOSED = {"duration": 1.0, "controller": {}, "trajectory": {"type": "setpoints", "points": [{"z": 0.2, "hold": 1.0}]}}
OPEN = {"duration": 1.0, "pressure": [{"t": 0.0, "value": [0, 0, 0]}, {"t": 0.5, "value": [1e4, 1e4, 1e4]}]}


def _with(base, **changes):
    doc = {k: v for k, v in base.items()}
    for k, v in changes.items():
        if v is None:
            doc.pop(k, None)
        else:
            doc[k] = v
    return doc


@pytest.mark.parametrize("name", ["setpoint", "double_sine", "disturbance", "open_loop_step"])
def test_shipped_scenarios_load(repo, name):
    sc = load_scenario(repo / "config" / "scenarios" / f"{name}.yaml")
    assert sc.closed_loop == (name != "open_loop_step")
    assert sc.params["controller.c1"] == 5.0 and sc.params["controller.k2"] == 500.0


def test_disturbance_scenario_is_the_papers_pulse(repo):
    sc = load_scenario(repo / "config" / "scenarios" / "disturbance.yaml")
    (pulse,) = sc.disturbance.pulses
    assert (pulse.t, pulse.duration, pulse.frame) == (5.0, 0.5, "body")
    # 20 N along the tip axis at body offset (0.05, 0, 0): M = r x F
    np.testing.assert_allclose(pulse.moment, np.cross([0.05, 0.0, 0.0], pulse.force))
    np.testing.assert_allclose(pulse.force, [0, 0, 20])
    assert sc.params["controller.allocation"] == "orientation_hold"
    traj = sc.make_trajectory(np.array([0, 0, 0.172]))
    assert traj.sample(5.0).position[2] == 0.2


def test_precedence_overrides_controller_set():
    doc = _with(CLOSED, overrides={"controller.c1": 7.0, "arm.viscosity": 150.0}, controller={"c1": 8.0})
    assert parse_scenario(doc).params["controller.c1"] == 8.0
    sc = parse_scenario(doc, sets=["controller.c1=9", "solver.dt=0.002"])
    assert sc.params["controller.c1"] == 9.0 and sc.params["arm.viscosity"] == 150.0
    assert sc.n_steps == 500


def test_plant_section_changes_only_the_plant():
    sc = parse_scenario(_with(CLOSED, plant={"arm.youngs_modulus": 420e3, "arm.tip_mass": 0.25}))
    assert sc.plant_params["arm.youngs_modulus"] == 420e3 and sc.params["arm.youngs_modulus"] == 350e3
    assert sc.plant_params["arm.tip_mass"] == 0.25 and sc.params["arm.tip_mass"] == 0.2


AT_HOME = {  # the set-point is the plant's own home until t0: e1 = e2 = 0 and the law's acceleration is zero at t = 0
    "duration": 0.002,
    "controller": {},
    "trajectory": {"type": "setpoints", "start": "home", "t0": 0.2, "blend": 0.3, "points": [{"z": 0.18, "hold": 1}]},
}


def test_set_plant_changes_only_the_plant_and_the_controller_keeps_the_nominal_model(repo):
    """``--set plant.arm.tip_mass=0.3`` is a plant-only mismatch: the controller's model keeps the nominal 0.2 kg,
    in one process and in the parameters ``softarm bringup`` gives the controller node.

    With the plant.* items applied to the controller's parameters too (a matched run) it failed: the nominal tip mass
    0.3 and the two runs' first commands equal."""
    plant_only = parse_scenario(AT_HOME, sets=["plant.arm.tip_mass=0.3"])
    assert plant_only.plant_params["arm.tip_mass"] == 0.3
    assert plant_only.params["arm.tip_mass"] == 0.2  # the nominal model (config/arm.yaml)
    assert build_controller(plant_only.params).tip_mass == 0.2
    assert make_arm(plant_only.plant_params).params.tip_mass == 0.3
    # the runs: at t = 0 the tip is at its set-point at rest (sigma = 0), so eq. 26's F_p,z = n_L,z - m_t g (gravity
    # along +z, the arm hangs; the plant's n_L, the controller's m_t): a plant-only run commands (0.3 - 0.2) g more
    matched = parse_scenario(AT_HOME, sets=["arm.tip_mass=0.3"])
    assert matched.params["arm.tip_mass"] == matched.plant_params["arm.tip_mass"] == 0.3
    fz_plant_only = run_scenario(plant_only).column("fz_cmd")[0]
    fz_matched = run_scenario(matched).column("fz_cmd")[0]
    assert fz_plant_only - fz_matched == pytest.approx((0.3 - 0.2) * 9.81, rel=1e-9)
    nodes = node_parameters(repo / "config" / "scenarios" / "setpoint.yaml", sets=["plant.arm.tip_mass=0.3"])
    assert nodes["simulator"]["arm.tip_mass"] == 0.3 and nodes["controller"]["arm.tip_mass"] == 0.2


def test_set_plant_beats_the_scenarios_plant_section():
    """Precedence (the module docstring of sim/scenario.py): for the plant, ``plant:`` overrides the nominal values
    (``--set arm.*`` included) and ``--set plant.*`` overrides ``plant:``; the controller sees neither.

    With the file's plant section applied after the plant.* items it failed: the plant kept 0.25 kg."""
    doc = _with(CLOSED, plant={"arm.tip_mass": 0.25, "arm.youngs_modulus": 420e3})
    sc = parse_scenario(doc, sets=["plant.arm.tip_mass=0.3"])
    assert sc.plant_params["arm.tip_mass"] == 0.3  # --set plant.* over plant:
    assert sc.plant_params["arm.youngs_modulus"] == 420e3  # what --set did not name stays the file's
    assert sc.params["arm.tip_mass"] == 0.2 and sc.params["arm.youngs_modulus"] == 350e3
    nominal = parse_scenario(doc, sets=["arm.tip_mass=0.28"])
    assert nominal.params["arm.tip_mass"] == 0.28  # --set arm.* sets the nominal model ...
    assert nominal.plant_params["arm.tip_mass"] == 0.25  # ... and the plant: section still wins for the plant
    both = parse_scenario(doc, sets=["plant.arm.tip_mass=0.3", "arm.tip_mass=0.28"])
    assert (both.params["arm.tip_mass"], both.plant_params["arm.tip_mass"]) == (0.28, 0.3)


def test_schedules():
    sc = parse_scenario(
        _with(
            OPEN,
            disturbance=[
                {"t": 0.2, "duration": 0.1, "force": [0, 0, 5]},
                {"t": 0.25, "duration": 0.1, "force": [1, 0, 0], "moment": [0, 0, 1]},
            ],
        )
    )
    np.testing.assert_array_equal(sc.pressure.at(0.4999), [0, 0, 0])
    np.testing.assert_array_equal(sc.pressure.at(0.5), [1e4, 1e4, 1e4])
    d: DisturbanceSchedule = sc.disturbance
    assert d.at(0.199) is None and d.at(0.4) is None
    f, m, frame = d.at(0.27)
    np.testing.assert_array_equal(f, [1, 0, 5])
    np.testing.assert_array_equal(m, [0, 0, 1])
    assert frame == "base"


BAD = [
    (OPEN | {"controller": {}}, "mutually exclusive"),
    (_with(OPEN, pressure=None), "missing section"),
    (_with(CLOSED, duration=None), "missing 'duration'"),
    (_with(CLOSED, trajectory=None), "needs a 'trajectory' section"),
    (_with(CLOSED, controller=None), "needs a 'controller' section"),
    (_with(CLOSED, controller={"c2": 0.0}), r"controller\.c2 = 0\.0"),
    (_with(CLOSED, controller={"k1": -5}), r"controller\.k1"),
    (_with(CLOSED, controller={"gain": 1}), "unknown key 'gain'"),
    (_with(CLOSED, trajectory={"type": "spline"}), "unknown trajectory type"),
    (_with(CLOSED, trajectory="setpoints"), "trajectory: expected a mapping"),
    (_with(CLOSED, durations=3), "unknown key 'durations'"),
    (_with(CLOSED, overrides={"arm.stiffness": 1}), "unknown parameter 'arm.stiffness'"),
    (_with(CLOSED, overrides={"solver.alpha": 0.5}), r"solver\.alpha"),
    (_with(CLOSED, plant={"solver.dt": 0.002}), "not an arm"),
    (_with(CLOSED, duration=-1), "duration"),
    (_with(OPEN, pressure=[{"t": 0.0, "value": [0, 0]}]), "3 finite numbers"),
    (_with(OPEN, pressure=[{"t": 0.0, "value": [0, 0, 2e5]}]), r"must be in \[0, 100000\] Pa"),
    (_with(OPEN, pressure=[{"t": 0.5, "value": [0, 0, 0]}, {"t": 0.1, "value": [0, 0, 0]}]), "strictly increase"),
    (_with(OPEN, pressure=[{"time": 0.0, "value": [0, 0, 0]}]), "unknown key 'time'"),
    (_with(OPEN, disturbance=[{"t": 1.0, "force": [0, 0, 1]}]), "missing 'duration'"),
    (_with(OPEN, disturbance=[{"t": 1.0, "duration": 1, "frame": "tip"}]), "base or body"),
    (
        _with(OPEN, disturbance=[{"t": 1.0, "duration": 1, "frame": "body"}, {"t": 1.5, "duration": 1}]),
        "different frames",
    ),
    ([1, 2, 3], "expected a mapping"),
]


@pytest.mark.parametrize(("doc", "message"), BAD)
def test_bad_scenarios_are_one_line_errors(doc, message):
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(doc)
    assert "\n" not in str(info.value)


def test_bad_files(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.yaml")
    (tmp_path / "empty.yaml").write_text("", encoding="utf-8")
    with pytest.raises(ScenarioError, match="empty scenario"):
        load_scenario(tmp_path / "empty.yaml")
    (tmp_path / "broken.yaml").write_text("duration: [1,\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="not valid YAML") as info:
        load_scenario(tmp_path / "broken.yaml")
    assert "\n" not in str(info.value)
    (tmp_path / "ok.yaml").write_text(yaml.safe_dump(CLOSED), encoding="utf-8")
    with pytest.raises(ScenarioError, match="--set"):
        load_scenario(tmp_path / "ok.yaml", ["controller.phi=0"])

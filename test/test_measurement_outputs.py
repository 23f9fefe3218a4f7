"""A run's outputs with the regulator model and the emulated sensor: the truth stays, the measurement is added (CSV
columns, MCAP topics) only when a model is on, and what is added is what the models define (docs/model.md, "The
regulators and the sensor")."""

from __future__ import annotations

import math

import numpy as np

from softarm_ros import contract
from softarm_ros.bag import BagReader
from softarm_ros.sim.recording import CsvSink, McapSink
from softarm_ros.sim.runner import CSV_COLUMNS, MEASURED_COLUMNS, MOCAP_COLUMNS, OPEN_COLUMNS, csv_columns, run_scenario
from softarm_ros.sim.scenario import scenario_from_text

OPEN = "duration: 0.05\npressure: [{t: 0.0, value: [0, 0, 0]}, {t: 0.01, value: [20000, 10000, 5000]}]\n"
CLOSED = (
    "duration: 0.03\ncontroller: {}\n"
    "trajectory: {type: setpoints, start: home, t0: 0.0, blend: 0.01, points: [{z: 0.2, hold: 0.02}]}\n"
)
MODELS = (
    "overrides: {regulator.time_constant: 0.01, regulator.noise: 100.0, regulator.seed: 4, sensor.rate: 200.0,"
    " sensor.latency: 0.003, sensor.world_to_base: [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], sensor.frame_id: world}\n"
    "sensor: {dropouts: [[0.02, 0.03]]}\n"
)


def test_the_default_columns_are_today_s():
    for text, want in ((OPEN, OPEN_COLUMNS), (CLOSED, CSV_COLUMNS)):
        scenario = scenario_from_text(text)
        assert csv_columns(scenario) == want
        assert run_scenario(scenario).columns == want
    only_reg = scenario_from_text(OPEN + "overrides: {regulator.dead_time: 0.002}\n")
    assert csv_columns(only_reg) == OPEN_COLUMNS + MEASURED_COLUMNS
    only_sensor = scenario_from_text(OPEN + "overrides: {sensor.position_noise: 1.0e-4}\n")
    assert csv_columns(only_sensor) == OPEN_COLUMNS + MOCAP_COLUMNS
    only_dropout = scenario_from_text(OPEN + "sensor: {dropouts: [[0.01, 0.02]]}\n")
    assert csv_columns(only_dropout) == OPEN_COLUMNS + MOCAP_COLUMNS


def test_the_measurement_columns_hold_the_models(tmp_path):
    scenario = scenario_from_text(CLOSED + MODELS)
    columns = csv_columns(scenario)
    assert columns == CSV_COLUMNS + MEASURED_COLUMNS + MOCAP_COLUMNS
    csv = tmp_path / "run.csv"
    with CsvSink(csv, columns, True) as sink:
        result = run_scenario(scenario, sinks=[sink])
    assert result.columns == columns
    lines = csv.read_text().splitlines()
    assert lines[0] == ",".join(columns) and len(lines) == len(result.rows) + 1
    assert lines[1:] == [",".join(repr(x) for x in row) for row in result.rows]
    t = result.column("t")
    noise = np.array([result.column(f"p{i}_measured") - result.column(f"p{i}") for i in (1, 2, 3)])
    assert 20.0 < noise.std() < 400.0  # 100 Pa noise on the measured pressures only (its std: test_regulator.py)
    stamp = result.column("mocap_stamp")
    # 200 Hz (a sample every 5 steps), 3 ms late: the newest delivered at t_k was true at the last 5 ms mark
    # at or before t_k - 3 ms; none before t = 3 ms; the dropout [0.02, 0.03) takes the 0.02 and 0.025 samples
    for tk, sk in zip(t, stamp):
        if tk < 0.003 - 1e-9:
            assert math.isnan(sk)
            continue
        want = math.floor((tk - 0.003) / 0.005 + 1e-9) * 0.005
        if 0.02 - 1e-9 <= want < 0.03 - 1e-9:
            want = 0.015
        assert sk == want or abs(sk - want) < 1e-12, (tk, sk, want)
    # the capture frame is the base shifted 0.5 m along x; no noise on the pose: the truth at the stamp
    k = int(np.argmax(stamp > 0.0))
    j = int(round(stamp[k] / 0.001))
    assert result.column("mocap_x")[k] == result.column("tip_x")[j] + 0.5
    assert result.column("mocap_z")[k] == result.column("tip_z")[j]


def test_the_recording_adds_the_measurement_topics_only_with_the_models(tmp_path):
    names = {k: contract.topic(k).name for k in ("pressure_measured", "mocap_pose")}
    plain = scenario_from_text(OPEN)
    with McapSink(tmp_path / "plain.mcap", False, params=plain.plant_params) as sink:
        run_scenario(plain, sinks=[sink])
    with BagReader(tmp_path / "plain.mcap") as r:
        assert not set(names.values()) & set(r.topics)
    scenario = scenario_from_text(OPEN + MODELS)
    with McapSink(tmp_path / "models.mcap", False, params=scenario.plant_params) as sink:
        result = run_scenario(scenario, sinks=[sink])
    with BagReader(tmp_path / "models.mcap") as r:
        assert r.topics[names["mocap_pose"]].type == contract.topic("mocap_pose").type
        poses = list(r.decoded([names["mocap_pose"]]))
        measured = list(r.decoded([names["pressure_measured"]]))
    assert len(measured) == len(result.rows)
    np.testing.assert_array_equal(measured[-1][1]["data"], result.rows[-1][-11:-8])
    # 200 Hz over 0.05 s: samples at 0, 5, ..., 50 ms; the dropout takes 20 and 25 ms; 50 ms arrives after the
    # end; each is logged 3 ms after its stamp, in the capture frame
    stamps = [m["header"]["stamp"]["sec"] + 1e-9 * m["header"]["stamp"]["nanosec"] for _, m in poses]
    assert np.allclose(stamps, [0.0, 0.005, 0.01, 0.015, 0.03, 0.035, 0.04, 0.045], atol=1e-9)
    for (msg, m), s in zip(poses, stamps):
        assert m["header"]["frame_id"] == "world"
        assert abs(msg.log_time * 1e-9 - (s + 0.003)) < 1e-9


class _Outputs:
    """Records what the simulator core publishes: states' times and the measurements."""

    def __init__(self) -> None:
        self.core = None
        self.times: list[float] = []
        self.mocap: list = []  # (time published, sample)
        self.measured: list[np.ndarray] = []

    def take_inputs(self, disturbance: bool = True) -> None:
        pass

    def publish_state(self, res, republish: bool = False) -> None:
        self.times.append(self.core.t)

    def publish_clock(self) -> None:
        pass

    def publish_diagnostics(self, force: bool = False) -> None:
        pass

    def publish_measurement(self, samples, measured) -> None:
        self.mocap += [(self.core.t, s) for s in samples]
        if measured is not None:
            self.measured.append(np.array(measured))


def _core_params(path, **sets):
    from softarm_ros import config

    values = config.defaults()
    for name in ("controller.yaml", "nodes.yaml"):
        values = config.validate(config.load_parameters(config.config_path(name)), base=values)
    values.update({"simulator.mode": "fast", "simulator.scenario": str(path), "simulator.duration": 0.05})
    return config.validate(sets, base=values)


def test_the_simulator_core_measures_as_the_one_process_run(tmp_path):
    from softarm_ros.sim.simulator import Simulator

    path = tmp_path / "models.yaml"
    path.write_text(OPEN + MODELS, encoding="utf-8")
    scenario = scenario_from_text(OPEN + MODELS)
    ref = run_scenario(scenario)
    sets = {k: v for k, v in scenario.params.items() if k.startswith(("regulator.", "sensor."))}
    for source, publishes in (("pressure_cmd", True), ("pressure_measured", False)):
        out = _Outputs()
        core = Simulator(_core_params(path, **sets, **{"simulator.input": source}), out)
        out.core = core
        core.publish(core.first)
        while not core.done:
            core.fast_tick()
        assert out.times == list(ref.column("t"))
        # the same samples (stamps, poses) delivered at the same steps as in the run's CSV
        stamp = ref.column("mocap_stamp")
        for t, s in out.mocap:
            k = int(round(t / 0.001))
            assert s.stamp == stamp[k] and s.position[0] == ref.column("mocap_x")[k]
        assert [round(s.stamp, 6) for _, s in out.mocap] == [0.0, 0.005, 0.01, 0.015, 0.03, 0.035, 0.04, 0.045]
        if publishes:  # no bridge: the regulator model's measured pressures, as the run's
            got = np.array(out.measured)
            np.testing.assert_array_equal(got[:, 0], ref.column("p1_measured"))
        else:  # the bridge publishes them (the simulator steps on them)
            assert out.measured == []
    plain_path = tmp_path / "plain.yaml"
    plain_path.write_text(OPEN, encoding="utf-8")
    core = Simulator(_core_params(plain_path), _Outputs())  # the defaults: no models, nothing measured
    assert core.sensor is None and not core.measuring

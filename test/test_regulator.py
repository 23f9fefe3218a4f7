"""The regulator model (softarm_ros.sim.regulator) and the plant that steps through it (sim.plant).

Every figure is held against a closed form: the first-order step response 1 - exp(-(t - Td)/tau) at the grid's
times (to round-off: the discretisation is exact for a held command), the dead time as a whole-step shift of the
ideal path, the quantisation's grid and bound, the noise's std within its sampling error; the defaults are the
ideal regulators (no model at all), and bad values are rejected with the key named.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softarm_ros import config
from softarm_ros.arm.hardware import RegulatorSettings
from softarm_ros.errors import ConfigError, ScenarioError, SolverError
from softarm_ros.sim.plant import Plant
from softarm_ros.sim.regulator import Regulator, regulator_for
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import scenario_from_text

DT = 0.001


def _regulator(**values) -> Regulator:
    params = {f"regulator.{k}": v for k, v in values.items()}
    return Regulator(config.settings(RegulatorSettings, config.validate(params)), DT)


def _step_response(reg: Regulator, p: np.ndarray, n: int) -> np.ndarray:
    reg.reset(np.zeros(3))
    return np.array([reg.step(p).copy() for _ in range(n)])  # row k: the applied pressure at t_{k+1}


def test_the_defaults_are_the_ideal_regulators_and_no_model():
    s = config.settings(RegulatorSettings, config.package_defaults())
    assert s.ideal
    assert regulator_for(config.package_defaults(), DT) is None


@pytest.mark.parametrize(("tau", "td"), [(0.03, 0.005), (0.01, 0.0), (0.05, 0.012)])
def test_step_response_is_the_first_order_closed_form_delayed_by_the_dead_time(tau, td):
    p = np.array([30000.0, 20000.0, 10000.0])
    got = _step_response(_regulator(time_constant=tau, dead_time=td), p, 300)
    t = DT * np.arange(1, 301)  # the times of the rows
    want = np.where(t >= td - 1e-12, 1.0 - np.exp(-np.clip(t - td, 0.0, None) / tau), 0.0)[:, None] * p
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * p.max())
    # at t = Td + tau the response is 1 - 1/e of the way
    k = int(round((td + tau) / DT)) - 1
    np.testing.assert_allclose(got[k] / p, 1.0 - math.exp(-1.0), rtol=1e-12)


def test_the_dead_time_shifts_the_ideal_path_by_whole_steps():
    rng = np.random.default_rng(3)
    commands = rng.uniform(0.0, 40000.0, (60, 3))
    for td, n in ((0.0, 0), (0.0047, 5), (0.005, 5), (0.0123, 12)):
        reg = _regulator(dead_time=td)
        assert reg.delay_steps == n
        p0 = np.array([1000.0, 2000.0, 3000.0])
        reg.reset(p0)
        got = np.array([reg.step(c).copy() for c in commands])
        # the ideal applies the command held over [t_k, t_k+1] at t_k+1; the dead time n steps later
        want = np.vstack([np.tile(p0, (n, 1)), commands[: len(commands) - n]])
        np.testing.assert_array_equal(got, want)


def test_the_resolution_quantises_the_applied_pressure_not_the_lag():
    q = 250.0
    reg = _regulator(time_constant=0.02, resolution=q)
    p = np.array([30000.0, 12345.0, 777.0])
    got = _step_response(reg, p, 200)
    np.testing.assert_array_equal(np.round(got / q) * q, got)  # multiples of q
    ideal = _step_response(_regulator(time_constant=0.02), p, 200)
    assert np.abs(got - ideal).max() <= q / 2 + 1e-9
    assert np.abs(got - ideal).max() > q / 4  # it does quantise
    np.testing.assert_array_equal(reg.measured, reg.applied)  # no noise: measured = applied


def test_noise_is_on_the_measurement_only_with_its_std_and_reproducible():
    sigma, n = 150.0, 20000
    reg = _regulator(time_constant=0.02, noise=sigma, seed=7)
    quiet = _regulator(time_constant=0.02)
    reg.reset(np.zeros(3))
    quiet.reset(np.zeros(3))
    p = np.array([20000.0, 10000.0, 5000.0])
    err, meas = [], []  # measured - applied, measured
    for _ in range(n):
        applied = reg.step(p).copy()
        np.testing.assert_array_equal(applied, quiet.step(p))  # the rod feels no noise
        err.append(reg.measured - applied)
        meas.append(reg.measured.copy())
    err_a = np.array(err)
    # the std of a sample std of n normal values is sigma / sqrt(2 n): 4 of them
    np.testing.assert_allclose(err_a.std(axis=0), sigma, atol=4 * sigma / math.sqrt(2 * n))
    np.testing.assert_allclose(err_a.mean(axis=0), 0.0, atol=4 * sigma / math.sqrt(n))
    other = _regulator(time_constant=0.02, noise=sigma, seed=8)
    other.reset(np.zeros(3))
    other.step(p)
    assert not np.array_equal(other.measured, meas[0])


def test_the_same_seed_gives_the_same_measurements():
    a, b = (_regulator(noise=100.0, seed=11) for _ in range(2))
    for reg in (a, b):
        reg.reset(np.zeros(3))
    for _ in range(50):
        a.step([1.0, 2.0, 3.0])
        b.step([1.0, 2.0, 3.0])
        np.testing.assert_array_equal(a.measured, b.measured)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("regulator.time_constant", -0.01),
        ("regulator.dead_time", -1e-3),
        ("regulator.dead_time", 2.0),
        ("regulator.noise", -1.0),
        ("regulator.resolution", float("nan")),
        ("regulator.seed", -1),
        ("regulator.seed", 0.5),
    ],
)
def test_bad_values_are_rejected_with_the_key_named(key, value):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        config.validate({key: value})
    text = f"duration: 0.01\noverrides: {{{key}: {value}}}\npressure: [{{t: 0.0, value: [0, 0, 0]}}]\n"
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        scenario_from_text(text)


class _Arm:
    """An engine that records the pressures it is given (and fails a step on request)."""

    class solver:  # noqa: N801 - the engine's attribute
        dt = DT

    def __init__(self) -> None:
        self.given: list[list[float]] = []
        self.fail = False

    def reset(self, pressure, disturbance=None, t=0.0):
        self.given.append(list(pressure))
        return pressure

    def step(self, pressure, disturbance=None):
        if self.fail:
            raise SolverError("no")
        self.given.append(list(pressure))

        class _Res:
            state = None

        return _Res()


def test_the_plant_gives_the_rod_the_applied_pressure_and_a_failed_step_leaves_the_regulators():
    arm = _Arm()
    reg = _regulator(time_constant=0.03, dead_time=0.002, noise=50.0, seed=1)
    plant = Plant(arm, regulator=reg)
    plant.reset([0.0, 0.0, 0.0])
    p = [30000.0, 0.0, 10000.0]
    for _ in range(3):
        plant.step(p)
    np.testing.assert_array_equal(arm.given[-1], reg.applied)
    before = (reg.state.copy(), reg.measured.copy())
    arm.fail = True
    with pytest.raises(SolverError):
        plant.step(p)
    np.testing.assert_array_equal(reg.state, before[0])
    np.testing.assert_array_equal(plant.measured, before[1])
    arm.fail = False
    plant.step(p)
    again = _regulator(time_constant=0.03, dead_time=0.002, noise=50.0, seed=1)
    again.reset([0.0, 0.0, 0.0])
    for _ in range(4):
        again.step(p)
    np.testing.assert_array_equal(reg.measured, again.measured)  # the failed step drew no noise
    assert Plant(_Arm()).measured is None


def test_a_run_applies_the_lagged_pressure_to_the_rod():
    tau, td = 0.02, 0.003
    text = (
        "duration: 0.06\n"
        f"overrides: {{regulator.time_constant: {tau}, regulator.dead_time: {td}}}\n"
        "pressure: [{t: 0.0, value: [0, 0, 0]}, {t: 0.01, value: [20000, 10000, 5000]}]\n"
    )
    result = run_scenario(scenario_from_text(text))
    t = result.column("t")
    # the schedule's 0.01 s value is the command over [t_9, t_10] (the step to t_10, docs/architecture.md)
    start = 0.009 + td
    want = np.where(t >= start - 1e-12, 1.0 - np.exp(-np.clip(t - start, 0.0, None) / tau), 0.0)
    for col, p in (("p1", 20000.0), ("p2", 10000.0), ("p3", 5000.0)):
        np.testing.assert_allclose(result.column(col), p * want, rtol=0, atol=1e-9 * p)

"""The simulator's core without ROS (softarm_ros.sim.simulator, sim.plant): the rules the simulator node runs.

The node only translates messages; here the core is driven directly, with outputs that record what it publishes:
one check of a command (the bridge's reasons on top of it), the one-process runner's plant rule (an open-loop
scenario with a pulse, bit for bit), hold-then-vent in sim time, the estop, the disturbance limits and a solver gap.
"""

from __future__ import annotations

import numpy as np

from softarm_ros import config
from softarm_ros.hil.safety import REJECT_REASONS as BRIDGE_REASONS
from softarm_ros.hil.safety import check_command as bridge_check
from softarm_ros.model import Wrench
from softarm_ros.sim.commands import REJECT_REASONS, check_command
from softarm_ros.sim.runner import run_scenario
from softarm_ros.sim.scenario import load_scenario
from softarm_ros.sim.simulator import Simulator

OPEN_LOOP = """
duration: 0.08
pressure:
  - {t: 0.0, value: [0.0, 0.0, 0.0]}
  - {t: 0.01, value: [30000.0, 20000.0, 10000.0]}
disturbance:
  - {t: 0.03, duration: 0.02, force: [0.0, 0.5, 0.0], moment: [0.0, 0.0, 0.0], frame: body}
"""


class Outputs:
    """Records what the core publishes (tip position and time of each state, diagnostics)."""

    def __init__(self) -> None:
        self.core: Simulator | None = None
        self.states: list[tuple[float, np.ndarray]] = []
        self.diagnostics: list[dict] = []

    def take_inputs(self, disturbance: bool = True) -> None:
        pass

    def publish_state(self, res, republish: bool = False) -> None:
        state = res.state if hasattr(res, "state") else res
        self.states.append((self.core.t, np.array(state.tip_position)))

    def publish_clock(self) -> None:
        pass

    def publish_diagnostics(self, force: bool = False) -> None:
        self.diagnostics.append(self.core.diagnostic_status(force))


def _params(**sets) -> dict:
    values = config.defaults()
    for name in ("controller.yaml", "nodes.yaml"):
        values = config.validate(config.load_parameters(config.config_path(name)), base=values)
    values.update({f"simulator.{k}": v for k, v in sets.items()})
    return values


def _core(**sets) -> tuple[Simulator, Outputs]:
    out = Outputs()
    core = Simulator(_params(**sets), out)
    out.core = core
    core.publish(core.first)
    return core, out


def test_one_check_of_a_command_with_one_set_of_reasons_in_the_simulator_and_the_bridge():
    assert REJECT_REASONS == ("wrong_length", "non_finite", "negative", "over_limit")
    cases = {"wrong_length": [1.0, 2.0], "negative": [1.0, -1.0, 1.0], "over_limit": [1.0, 100000.5, 1.0]}
    for reason, values in cases.items():
        assert check_command(values, 1e5) == reason and bridge_check(values, 1e5) == reason
    assert check_command([np.nan, 1.0, 1.0], 1e5) == check_command([1.0, np.inf, 1.0], 1e5) == "non_finite"
    assert bridge_check is check_command and BRIDGE_REASONS == REJECT_REASONS
    assert check_command((0.0, 5e4, 1e5), 1e5) == "" and check_command("123", 1e5) == "wrong_length"


def test_open_loop_core_equals_the_one_process_runner(tmp_path):
    path = tmp_path / "open.yaml"
    path.write_text(OPEN_LOOP, encoding="utf-8")
    ref = run_scenario(load_scenario(path))
    core, out = _core(mode="fast", scenario=str(path), duration=0.08)
    assert core.started  # an open-loop scenario drives the pressures itself
    while not core.done:
        core.fast_tick()
    ref_xyz = np.column_stack([ref.column("tip_x"), ref.column("tip_y"), ref.column("tip_z")])
    ours = np.array([r for _, r in out.states])
    assert [t for t, _ in out.states] == list(ref.column("t"))
    assert np.array_equal(ours, ref_xyz)  # bit for bit: one plant rule
    assert core.final_status()["finished"] and out.diagnostics[-1]["values"]["loop_over"] == "run"


def test_hold_then_vent_estop_limits_and_rejections():
    core, _ = _core(mode="fast", command_timeout=0.01)
    assert not core.started and core.command_state == "initial"
    core.take_command((1e4, 2e4, 3e4), 0.0)
    core.take_command((1e4, float("nan"), 3e4), 0.0)
    core.take_command((1e4, 2e4), 0.0)
    core.commanded()
    assert core.started and core.accepted == 1
    assert core.rejected["non_finite"] == 1 and core.rejected["wrong_length"] == 1
    core.advance(2)
    assert core.command_state == "ok" and list(core.applied_command()) == [1e4, 2e4, 3e4]
    core.advance(3)
    assert core.command_state == "holding"
    core.advance(10)  # past command_timeout of sim time: vented
    assert core.command_state == "vented" and not core.applied_command().any()
    assert core.diagnostic_status()["level"] == "warn"
    core.take_command((1e4, 1e4, 1e4), 0.0)
    core.commanded()
    core.set_estop(True)
    assert core.estops == 1 and not core.applied_command().any()
    core.set_estop(False)
    assert list(core.applied_command()) == [1e4, 1e4, 1e4]
    core.take_disturbance(Wrench((1e6, 0.0, 0.0), (0.0, 0.0, 0.0), "base"))
    core.take_disturbance(None)
    assert core.rejected["disturbance_over_limit"] == 1 and core.rejected["non_finite"] == 2
    assert core.plant.external is None


def test_an_unsolvable_step_holds_the_state_and_recovers():
    core, out = _core(mode="fast")
    core.plant.fail_force = 50.0  # the test hook (SOFTARM_TEST_FAIL_FORCE)
    core.take_command((1e4, 1e4, 1e4), 0.0)
    core.commanded()
    core.advance(3)
    core.take_disturbance(Wrench((60.0, 0.0, 0.0), (0.0, 0.0, 0.0), "base"))
    core.advance(4)
    assert core.failing_since is not None and core.diagnostic_status()["level"] == "error"
    held = out.states[-1][1]  # S_3, republished at t_4 ... t_7
    assert np.array_equal(held, out.states[-5][1]) and out.states[-1][0] == core.t  # held, the clock goes on
    core.take_disturbance(Wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "base"))
    core.advance(1)
    assert core.failing_since is None and core.gaps == 1 and core.solver_failures == 4
    assert (
        abs(core.gap_time - 5 * core.dt) < 1e-12
        and "recovered from 1 solver gaps" in core.status_level(core.loop.report()).message
    )


def test_on_measured_pressures_the_clock_starts_only_once_the_bridge_applies_the_commands():
    """``simulator.input: pressure_measured``: a bridge publishes measured pressures every device cycle, the vented
    device's zeros too, before any command reaches it. They are not the controller's answer: the clock waits (S_0
    republished, the reason logged) until the bridge's diagnostics say it applies the commands (link state
    ``active``, or ``watchdog`` after it), then starts. On the commands (``pressure_cmd``) the first one starts it, as
    before.

    Without the wait (the core before it) the first measured pressures started the clock: a HIL run whose bridge had
    not matched the controller's publisher yet ran its whole duration on a vented device (0 SETs).
    """
    from softarm_ros.messages import builders as M
    from softarm_ros.messages.packers import decode_topic, encode_topic

    class Log:
        def __init__(self) -> None:
            self.lines: list[str] = []

        def info(self, msg: str, **_) -> None:
            self.lines.append(msg)

        warning = error = info

    def bridge_status(state: LinkState) -> dict:
        """A bridge's diagnostic status as the simulator node decodes it off /diagnostics."""
        status = {"name": f"regulator_bridge{LINK_STATUS}", "message": f"active, {state.value}", "level": "ok"}
        status["values"] = {"lifecycle": "active", "state": state.value, "accepted": 0}
        msg = M.diagnostic_array(0, [status, {"name": "softarm/simulator", "values": {"state": "active"}}])
        return decode_topic("diagnostics", encode_topic("diagnostics", msg))["status"]

    out, log = Outputs(), Log()
    core = Simulator(_params(mode="realtime", input="pressure_measured"), out, log)
    out.core = core
    core.publish(core.first)
    for _ in range(20):  # the vented device's measured pressures, every bridge cycle
        core.take_command((0.0, 0.0, 0.0), 0.0)
        core.commanded()
        core._await_since -= 0.3  # (the watchdog's 0.25 s between republications of S_0, without sleeping)
        core.watchdog()
        core.realtime_tick()
    assert not core.started, "the clock started on measured pressures no command had reached"
    assert core.k == 0 and len(out.states) > 10  # S_0 republished while it waits
    from softarm_ros.hil import LINK_STATUS, LinkState, applies_commands

    waiting = [line for line in log.lines if "waiting for the regulator bridge" in line]
    assert waiting and "no regulator bridge diagnostics yet" in waiting[0], log.lines
    statuses = bridge_status(LinkState.VENTED)
    assert [applies_commands(s) for s in statuses] == [False, None]  # a bridge's, not applying; not a bridge's
    # commands reach it: following one (active), or it followed one and they paused (watchdog); else not
    applying = {state: applies_commands(bridge_status(state)[0]) for state in LinkState}
    assert {state for state, yes in applying.items() if yes} == {LinkState.ACTIVE, LinkState.WATCHDOG}, applying
    core.take_bridge_status(False, statuses[0]["message"])
    core._await_since -= 0.3
    core.watchdog()
    assert not core.started and "active, vented" in log.lines[-1], log.lines[-1]
    statuses = bridge_status(LinkState.WATCHDOG)  # (a bridge whose active diagnostics this simulator missed)
    core.take_bridge_status(True, statuses[0]["message"])
    assert core.started and "clock started" in log.lines[-1], log.lines
    # on the commands: the first command starts the clock (no bridge is waited for)
    cmd, _ = _core(mode="realtime")
    assert cmd.bridge_applying and not cmd.started
    cmd.take_command((1e4, 1e4, 1e4), 0.0)
    cmd.commanded()
    assert cmd.started

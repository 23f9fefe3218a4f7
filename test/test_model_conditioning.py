"""Conditioning of each step's boundary value problem, per wave family, and the method it selects.

docs/model.md, "Conditioning": lambda*L of the shear, extension, rotary, torsion and (dispersive) bending
families; single shooting up to rod.CONDITIONING_LIMIT, multiple shooting beyond rod.MULTIPLE_SHOOTING_FROM
when single shooting fails, and after any integration that overflows, whatever the estimate. Also the
stretch guard (a solution with v3 <= 0 is an error, never "converged").
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softarm_ros.config import load_parameters, validate
from softarm_ros.errors import ConditioningError, ValidityError
from softarm_ros.model import CosseratArm, Wrench, kernel
from softarm_ros.model import params as model_params
from softarm_ros.paths import config_path


def make(over: dict) -> CosseratArm:
    return CosseratArm.from_config(validate(over))


def cantilever(over: dict) -> tuple[CosseratArm, Wrench]:
    raw = load_parameters(config_path("bench/cantilever.yaml"))
    params = validate({**{k: v for k, v in raw.items() if not k.startswith("bench.")}, **over})
    weight = float(raw["bench.tip_weight"]) * np.asarray(params["arm.gravity"], dtype=float)
    return CosseratArm.from_config(params), Wrench(force=tuple(weight))


def c0_of(dt: float, alpha: float) -> float:
    return (1.5 + alpha) / (dt * (1 + alpha))  # eq. 28


def test_the_soft_arm_at_low_viscosity_is_shear_dominated_and_solved_by_multiple_shooting():
    # eta = 150, dt = 0.5 ms: shear lambda L = c0 sqrt(rho / (G + c0 eta)) L = 23.5 > CONDITIONING_LIMIT
    arm = make({"arm.viscosity": 150.0, "solver.dt": 5e-4, "arm.gravity": [0.0, 0.0, 0.0]})
    c0 = c0_of(5e-4, -0.2)
    expected = c0 * np.sqrt(1100.0 / (350e3 / 2.96 + c0 * 150.0)) * 0.17
    arm.reset([0.0] * 3)
    diags = [arm.step([20e3] * 3).diagnostics for _ in range(12)]
    d = diags[-1]  # after the start-up
    assert d.lambda_L == pytest.approx(expected, rel=1e-9) and 23 < d.lambda_L < 24
    assert d.lambda_family == "shear" and d.method == "multiple" and "multiple shooting" in d.message
    assert all(x.converged and x.residual <= arm.solver.tolerance for x in diags)
    assert np.all(np.isfinite(arm.state.r)) and arm.state.tip_position[2] > 0.17


@pytest.mark.parametrize("dt, lam_L", [(1e-3, 12.7), (5e-4, 18.0)])
def test_the_undamped_steel_cantilever_is_bending_dominated(dt, lam_L):
    """The bending family, lambda_b = (c0^2 rho A / EI)^(1/4) at eta = 0 (docs/model.md "Conditioning":
    12.7 at 1 ms, 18 at 0.5 ms): reported, the start-up taken by multiple shooting (its sub-steps have
    lambda L > 20), the plain steps by single shooting where it converges, and a short run completes."""
    arm, weight = cantilever({"solver.dt": dt})
    c0 = c0_of(dt, -0.2)
    rhoA, EI, L = 8000.0 * np.pi * 1e-6, 200e9 * np.pi * 1e-12 / 4, 0.5
    arm.reset([0.0] * 3, weight)
    diags = [arm.step([0.0] * 3).diagnostics for _ in range(30)]
    d = diags[-1]
    assert d.lambda_family == "bending" and d.lambda_L == pytest.approx((c0 * c0 * rhoA / EI) ** 0.25 * L, rel=1e-9)
    assert d.lambda_L == pytest.approx(lam_L, abs=0.1)
    assert diags[0].substeps > 1 and diags[0].method == "multiple" and "start-up" in diags[0].message
    assert {x.method for x in diags[4:]} <= {"single", "multiple"} and all(x.converged for x in diags)
    if dt == 1e-3:  # single shooting converges on most plain steps at 1 ms (at 0.5 ms, lambda L = 18, rarely)
        assert any(x.method == "single" for x in diags[4:])
    tip = arm.state.tip_position
    assert np.all(np.isfinite(tip)) and -0.07 < tip[0] < 0.0  # released from -63 mm: swinging back


def test_the_cantilever_release_at_every_tolerance_takes_its_start_up_by_multiple_shooting():
    """The release at dt = 2 ms: the start-up sub-steps (dt/4, lambda L = 18) are taken by multiple shooting
    first. Before, single shooting went first there; at solver.tolerance 1e-8 it wandered for 68 iterations
    to a spurious root and the step at t = 6 ms failed with 'shooting residual inf' (1e-10 and 1e-6 passed by
    luck). Every tolerance now completes, and the tip paths agree to within what the tolerances allow."""
    tips = {}
    for tol in (1e-10, 1e-8, 1e-6):
        arm, weight = cantilever({"solver.tolerance": tol})
        arm.reset([0.0] * 3, weight)
        out = [arm.step([0.0] * 3) for _ in range(50)]
        assert all(r.diagnostics.converged for r in out)
        assert all(r.diagnostics.method == "multiple" and "start-up" in r.diagnostics.message for r in out[:4])
        tips[tol] = np.array([r.state.tip_position for r in out])
        assert np.all(np.isfinite(tips[tol]))
    assert np.abs(tips[1e-8] - tips[1e-10]).max() < 1e-6
    assert np.abs(tips[1e-6] - tips[1e-10]).max() < 1e-4


@functools.cache
def _tips(dt: float, shooting: str, n: int) -> tuple[np.ndarray, tuple[str, ...]]:
    arm, weight = cantilever({"solver.dt": dt, "solver.shooting": shooting})
    arm.reset([0.0] * 3, weight)
    out = [arm.step([0.0] * 3) for _ in range(n)]
    return np.array([r.state.tip_position for r in out]), tuple(r.diagnostics.method for r in out)


def test_cantilever_at_1ms_agrees_with_forced_multiple_shooting():
    """Where single shooting converges it solves the same discrete equations as multiple shooting: the tip
    paths agree within 1e-9 m (both within the solver tolerance of 1e-10 N on n(0), m(0))."""
    auto, methods = _tips(1e-3, "auto", 60)
    forced, forced_methods = _tips(1e-3, "multiple", 60)
    assert "single" in methods and set(forced_methods) == {"multiple"}
    assert np.abs(auto - forced).max() < 1e-9, np.abs(auto - forced).max()


def test_an_integration_that_overflows_is_retried_with_multiple_shooting(monkeypatch):
    """Force an overflow: the conditioning estimate of the old engine (no bending family: lambda L = 0.3 on
    the cantilever at dt = 1 ms) picks single shooting, whose integration overflows within the first steps
    (the old engine stopped there with 'shooting residual inf'); the overflow itself brings in multiple
    shooting, whatever the estimate, and the run goes on. (With the adaptive warm start's higher orders single
    shooting no longer overflows on this run in 300 steps, so the test keeps the linear one.)"""
    real = model_params.conditioning
    monkeypatch.setattr(
        model_params, "conditioning", lambda arm, c0: {k: v for k, v in real(arm, c0).items() if k != "bending"}
    )
    arm, weight = cantilever({"solver.dt": 1e-3})
    arm.reset([0.0] * 3, weight)
    diags = []
    for _ in range(15):
        # the linear warm start: from the higher orders' closer starts single shooting no longer overflows here
        arm._work.struct.order = 1
        diags.append(arm.step([0.0] * 3).diagnostics)
    assert diags[-1].lambda_L < 1.0  # the (wrong) estimate
    retried = [d for d in diags if "after an integration overflowed" in d.message]
    assert retried and all(d.method == "multiple" for d in retried), [d.message for d in diags]
    assert all(d.converged for d in diags) and np.all(np.isfinite(arm.state.r))


def test_conditioning_error_names_family_and_remedies_for_a_stiff_undamped_rod():
    """Where even multiple shooting cannot be used (lambda*ds > MAX_LAMBDA_DS at N = 5), the error names the
    bending family and says that a smaller dt makes it worse, never 'reduce solver.dt'."""
    arm, weight = cantilever(
        {"solver.dt": 2.5e-4, "solver.n_nodes": 5, "solver.max_iterations": 5, "solver.startup_steps": 0}
    )
    arm.reset([0.0] * 3, weight)
    with pytest.raises(ConditioningError) as err:
        for _ in range(20):
            arm.step([0.0] * 3)
    msg = str(err.value)
    assert "bending family" in msg and "makes it worse" in msg and "reduce solver.dt" not in msg
    assert "n_nodes" in msg and "arm.viscosity" in msg and "\n" not in msg
    assert np.all(np.isfinite(arm.state.r))


def test_negative_stretch_is_an_error_in_statics():
    """docs/model.md "number 1": the stretch v3 = 1 + F/(EA); a compressive tip load beyond EA = 210 N
    makes it negative (the rod would pass through itself). -100 kN 'converged' to z = -80 m before."""
    arm = make({})
    with pytest.raises(ValidityError, match=r"stretch v3 = -4\d\d(\.\d+)? <= 0 at s = \d"):
        arm.statics([0.0] * 3, Wrench(force=(0.0, 0.0, -100e3)))
    ok = arm.statics([0.0] * 3, Wrench(force=(0.0, 0.0, -100.0)))  # within EA: fine
    assert ok.diagnostics.converged and ok.state.v[:, 2].min() > 0


def test_negative_stretch_is_a_failed_step_in_dynamics():
    arm = make({"solver.startup_steps": 0})
    arm.reset([0.0] * 3)
    before = arm.state.r.copy()
    with pytest.raises(ValidityError, match="stretch v3"):
        for _ in range(20):
            arm.step([0.0] * 3, Wrench(force=(0.0, 0.0, -2000.0)))
    assert np.all(np.isfinite(arm.state.r)) and np.all(arm.state.v[:, 2] > 0) or np.allclose(arm.state.r, before)


def test_statics_cli_refuses_negative_stretch_in_one_line():
    softarm = str(Path(sys.executable).with_name("softarm"))
    args = ["statics", "--pressure", "0", "0", "0", "--tip-force", "0", "0", "-100000.0"]
    p = subprocess.run([softarm, *args], capture_output=True, text=True, timeout=120)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "stretch v3" in lines[0] and "s = " in lines[0] and "converged" not in p.stdout


def test_the_warm_start_takes_the_order_that_predicted_best_and_a_margin_after_an_input_change():
    """sa_step's warm start: the extrapolation of n(0), m(0) of the order (1 .. NG - 1) with the smallest score: the
    residual it would have left (through J) at the last step plus the solutions' errors it passes on (sum c^2 r^2,
    r their final residuals; numpy's computation below). The swinging cantilever rises to the highest orders and then
    needs fewer integrations than with the orders capped at 2, and those fewer than with the linear one (the
    same steps otherwise: tip paths within 1e-9 m). After an input change a higher order must predict
    VARIED_MARGIN times better; the caller's flag is consumed by the step.
    Fails if the selection keeps the linear order, if it picks by another rule, or if the flag is not read."""

    def run(cap: int) -> tuple[np.ndarray, np.ndarray, float]:
        arm, weight = cantilever({})
        arm.reset([0.0] * 3, weight)
        orders = np.zeros(kernel.NG)
        evals = 0
        tips = []
        for _ in range(400):
            arm._work.struct.order = min(arm._work.struct.order, cap)
            orders[arm._work.struct.order] += 1
            r = arm.step([0.0] * 3)
            evals += r.diagnostics.evaluations
            tips.append(r.state.tip_position)
        return np.array(tips), orders / 400, evals / 400

    tips, orders, evals = run(kernel.NG - 1)
    tips_lin, _, evals_lin = run(1)
    _, _, evals_quad = run(2)
    assert orders[kernel.NG - 3 :].sum() > 0.7, orders  # the three highest orders
    assert evals < 0.97 * evals_quad and evals_quad < 0.95 * evals_lin, (evals, evals_quad, evals_lin)
    assert np.abs(tips - tips_lin).max() < 1e-9
    # the selection itself, on a step whose solution and history are known: compare with numpy's
    arm, weight = cantilever({})
    arm.reset([0.0] * 3, weight)
    for _ in range(200):
        arm.step([0.0] * 3)
    w = arm._work
    history = w.gh.copy()
    arm.step([0.0] * 3)
    solution = w.g.copy()
    scores = []
    for p in range(1, kernel.NG):
        coefficients = np.array([(-1) ** i * math.comb(p + 1, i + 1) for i in range(p + 1)], dtype=float)
        predicted = coefficients @ history[: p + 1]
        noise = float(np.sum(coefficients**2 * w.rh[: p + 1] ** 2))  # the solutions' errors passed on
        scores.append(float(np.sum((w.J @ (solution - predicted)) ** 2)) + noise)
    assert w.struct.order == 1 + int(np.argmin(scores)) > 1, scores
    # an input change: the flag set by the arm, consumed by the step, and the margin applied
    seen = []
    compiled = w.step
    w.step = lambda rod, pressures: seen.append(w.struct.varied) or compiled(rod, pressures)
    arm.step([0.0] * 3)
    arm.step([100.0, 0.0, 0.0])  # below solver.startup_jump: no start-up
    assert seen == [0, 1] and w.struct.varied == 0

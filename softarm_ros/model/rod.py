"""The dynamic Cosserat rod of the pneumatic arm: statics and BDF-alpha dynamics solved by shooting.

The spatial ODE, its integration, the Newton solve and the common step (eq. 28's history, the warm
start, the solve with the reused Jacobian, the history shift) run in the C kernel (``_kernel.c``, one
call per step: ``kernel.StepWork``); this module owns the setup, the rare paths (start-up sub-steps,
retries, multiple shooting), the choice of method and the diagnostics (docs/engine.md).
"""

from __future__ import annotations

import ctypes
import math
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..arm import ArmParameters
from ..config import settings
from ..errors import ConditioningError, ConvergenceError, ValidityError
from ..modes import Frame, Method, Shooting
from . import kernel
from .kernel import NH, NODE_FIELDS, NS, NY, STAGE_FIELDS, BdfStruct, RodStruct, SolveInfo
from .multishoot import MAX_LAMBDA_DS, MultipleShooting, segments_for
from .params import BDFAlpha, SolverSettings, lambda_L, worst_family
from .state import Diagnostics, RodState, StepResult, Wrench

__all__ = ["CONDITIONING_LIMIT", "MULTIPLE_SHOOTING_FROM", "START_MAX_LAMBDA_DS", "START_SUBSTEPS", "CosseratArm"]

# Beyond this lambda*L, single shooting amplifies round-off by exp(lambda L) > 1e9 and Newton stalls
# above typical tolerances (docs/model.md, "Conditioning"; lambda*L of every wave family: params.py).
CONDITIONING_LIMIT = 20.0
# From this lambda*L on, a step that single shooting fails is retried by multiple shooting (multishoot.py);
# beyond CONDITIONING_LIMIT multiple shooting is the only method tried.
MULTIPLE_SHOOTING_FROM = 8.0
# Start-up of the multistep scheme (eq. 28) after an input jump (see _is_jump) or restart(): the next
# solver.startup_steps steps are taken in k sub-steps of dt/k, the first implicit Euler (no rate history), k the
# first of START_SUBSTEPS whose sub-step the grid resolves (lambda*ds <= START_MAX_LAMBDA_DS) and a shooting method
# solves; why, and what it buys: docs/model.md, "The start-up after an input jump".
START_SUBSTEPS = (4, 2, 1)
START_MAX_LAMBDA_DS = 0.75


_UNWRITTEN = object()  # CosseratArm._written before any loads are written (no disturbance key equals it)

# Status codes of the kernel's solves (sa_solve, MultipleShooting.solve).
_STALLED, _OVERFLOW, _INVALID = 2, 3, 4


def _more_segments(status: int, segments: int, n_nodes: int) -> bool:
    """Whether a failed multiple-shooting solve is retried with twice the segments: when it overflowed or
    stalled (no descent even with a fresh Jacobian), both signs that a segment still amplifies too much
    for its guess (the release of the steel cantilever at solver.tolerance 1e-8 stalled at 4 segments)."""
    return status in (_STALLED, _OVERFLOW) and segments < n_nodes


def _doubled(segments: int, n_nodes: int) -> int:
    """The segments of the retry that _more_segments() calls for: twice as many, at most one per node step."""
    return min(n_nodes, 2 * segments)


_PACK3 = struct.Struct("=3d").pack  # three float64 in native order, numpy's float64


def _counted(info: SolveInfo, iterations: int, evaluations: int, jacobians: int) -> tuple[int, int, int]:
    """The running counts of a sequence of solves, with ``info``'s added."""
    return iterations + info.iterations, evaluations + info.evaluations, jacobians + info.jacobians


def _bdf(coef: BDFAlpha) -> BdfStruct:
    return BdfStruct(coef.c0, coef.c1, coef.c2, coef.d1)


class _Attempt(NamedTuple):
    """One solve of a step's BVP: the status, the node states Y and values Z, the history used and n(0), m(0)."""

    status: int
    Y: np.ndarray
    Z: np.ndarray
    hist: np.ndarray
    g: np.ndarray


class _Solved(NamedTuple):
    """A solved sequence of sub-steps: the last sub-step's Y, Z and n(0), m(0), and the history after it."""

    Y: np.ndarray
    Z: np.ndarray
    g: np.ndarray
    history: tuple[np.ndarray, np.ndarray, np.ndarray]  # y(i-1), y(i-2), y_t(i-1)


class _SubSolve(NamedTuple):
    """What a sequence of sub-steps gave (``solved`` None on a failure) and what it cost."""

    solved: _Solved | None
    iterations: int
    evaluations: int
    jacobians: int
    residual: float
    used: set[Method]  # the shooting methods that solved sub-steps
    segments: int = 0  # the most segments a multiple-shooting sub-step was solved with


class _Outcome:
    """What the attempts of one step measured, for its diagnostics and, on a failure, its error message."""

    def __init__(self) -> None:
        self.iterations = self.evaluations = self.jacobians = 0
        self.residual = math.inf
        self.overflow = False  # an integration returned inf/NaN
        self.invalid: tuple[float, int] | None = None  # (smallest stretch v3, its evaluation row)
        self.status = 0  # of the last attempt

    def add(self, status: int, info: SolveInfo) -> None:
        self.iterations += info.iterations
        self.evaluations += info.evaluations
        self.jacobians += info.jacobians
        self.residual = float(info.residual)
        self.overflow |= status == _OVERFLOW or info.overflows > 0
        self.status = status
        if status == _INVALID and self.invalid is None:  # the first: the full load / the first attempt
            self.invalid = (float(info.min_stretch), int(info.stretch_row))


class CosseratArm:
    """The arm (or any rod): ``statics()``, ``reset()`` to a static initial condition, then ``step()``."""

    def __init__(self, params: ArmParameters, solver: SolverSettings | None = None) -> None:
        self.params = params
        self.solver = solver or settings(SolverSettings, {})  # the package defaults
        N = self.solver.n_nodes
        self._rod = self._make_struct()
        self._rod_address = ctypes.addressof(self._rod)  # for the compiled step (kernel.StepWork.step)
        self._s = np.linspace(0.0, params.length, N + 1)
        self._zero_hist = np.zeros((2 * N + 1, NH))  # one history row per ODE evaluation point
        self._bdf = BDFAlpha.of(self.solver.dt, self.solver.alpha)
        self._bdf_dt, self._n1 = float(self.solver.dt), N + 1
        # The compiled step's buffers: eq. 28 history of the node values y = (v, u, q, w): y(i-1), y(i-2),
        # y_t(i-1); the offset of Heun's predicted points from their nodes at the last solve (see _history);
        # n(0), m(0) of the last NG converged steps and their residuals; the Jacobian shared with the Python paths.
        self._work = kernel.StepWork(N)
        w = self._work
        self._y1, self._y2, self._yd1, self._offset, self._g, self._g_prev = w.y1, w.y2, w.yd1, w.offset, w.g, w.g_prev
        c = self._bdf
        w.set_coefficients(c.c0, c.c1, c.c2, c.d1, self.solver.tolerance, self.solver.max_iterations)
        self._newton = w.solver
        self._static_newton = kernel.Solver()
        self._lamL, self._family = worst_family(params, c.c0)
        # single shooting first (the compiled step) where it can resolve the step (see step())
        self._single = self._lamL <= CONDITIONING_LIMIT and self.solver.shooting == Shooting.AUTO
        self.t = 0.0
        self.state: RodState | None = None
        self._ready = False  # reset() was called
        self._multi = MultipleShooting(self.solver.n_nodes, self.params.length)
        self._start_left = 0  # start-up steps still to take in sub-steps (see START_SUBSTEPS)
        self._inputs: tuple = ((), ())  # the inputs of the last two steps (see _input_key)
        self._start: tuple | None = None  # (k, y(i-1), y(i-2), y_t(i-1), first) at the sub-step spacing
        self._A_i = params.chamber_area
        self._G = tuple(map(float, params.gravity))
        # the disturbance key whose loads (and gravity, and the plain step's c0) rod_t holds, or _UNWRITTEN
        self._written: object = _UNWRITTEN
        self._work.struct.area = self._A_i  # the compiled step writes F_i = P_i A_i itself
        self._S_nodes = self._work.S[: N + 1]  # the compiled step's stage rows of the nodes (a view)
        self._loads: tuple[Any, float] = ((), 0.0)  # (disturbance object, scale) whose loads rod_t holds
        self._p_values: tuple = ()  # the pressures of the last result's read-only array (see _pressure_array)
        self._p_array = np.zeros(3)

    @classmethod
    def from_config(cls, p: Mapping[str, Any]) -> CosseratArm:
        """Build from validated flat parameters (``softarm_ros.config``)."""
        return cls(settings(ArmParameters, p), settings(SolverSettings, p))

    # ------------------------------------------------------------------ setup
    def _make_struct(self) -> RodStruct:
        p = self.params
        rod = RodStruct()
        rod.N = self.solver.n_nodes
        rod.L = p.length
        rod.rhoA = p.mass_per_length
        Kl, Kt = p.stiffness
        Vl, Vt = p.damping
        rhoJ = p.inertia_per_length
        for i in range(3):
            rod.rhoJ[i] = rhoJ[i]
            rod.Kl[i], rod.Kt[i], rod.Vl[i], rod.Vt[i] = Kl[i], Kt[i], Vl[i], Vt[i]
            rod.G[i] = p.gravity[i]
            rod.Jt[i] = p.tip_inertia[i]
        for k, val in enumerate(p.chamber_positions.ravel()):
            rod.p[k] = val
        rod.mt = p.tip_mass
        return rod

    def _set_inputs(self, pressure: Sequence[float], wrench: Wrench | None, c0: float, scale: float = 1.0) -> None:
        """Write the inputs (F_i = P_i A_i, eq. 5; the disturbance; gravity; c0) into the kernel's rod_t."""
        try:
            p0, p1, p2 = map(float, pressure)
        except (TypeError, ValueError):
            raise ValueError(f"pressure must be 3 finite values (Pa), got {pressure!r}") from None
        if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
            raise ValueError(f"pressure must be 3 finite values (Pa), got {pressure!r}")
        rod = self._rod
        self._written = _UNWRITTEN  # see step()
        A = scale * self._A_i
        F = rod.F
        F[0], F[1], F[2] = p0 * A, p1 * A, p2 * A
        rod.c0 = c0
        last_wrench, last_scale = self._loads
        if wrench is last_wrench and scale == last_scale:  # rod_t holds these loads already (a controller's step)
            return
        Fd: tuple[float, ...]
        Md: tuple[float, ...]
        if wrench is None:
            Fd = Md = (0.0, 0.0, 0.0)
            rod.dis_body = 0
        else:
            try:
                Fd = tuple(float(x) for x in wrench.force)
                Md = tuple(float(x) for x in wrench.moment)
            except (TypeError, ValueError):
                Fd = Md = ()
            if len(Fd) != 3 or len(Md) != 3 or not all(math.isfinite(x) for x in Fd + Md):
                raise ValueError(f"disturbance must be a finite 3-vector force and moment, got {wrench!r}")
            rod.dis_body = 1 if wrench.frame == Frame.BODY else 0
        rod.Fdis[0], rod.Fdis[1], rod.Fdis[2] = (scale * x for x in Fd)
        rod.Mdis[0], rod.Mdis[1], rod.Mdis[2] = (scale * x for x in Md)
        rod.G[0], rod.G[1], rod.G[2] = (scale * x for x in self._G)
        self._loads = (wrench, scale)

    def _result(
        self, Y: np.ndarray, S: np.ndarray, t: float, diag: Diagnostics, pressure: Sequence[float]
    ) -> StepResult:
        state = RodState(t, self._s, Y.copy(), S[: self._n1].copy())  # S: the nodes' rows
        return StepResult(state, diag, np.array(pressure, dtype=float))

    def _static_guess(self, wrench: Wrench | None) -> np.ndarray:
        """n(0), m(0) of the straight rod carrying the loads (a starting point for Newton)."""
        p, rod = self.params, self._rod
        w = wrench or Wrench()
        Fsum = rod.F[0] + rod.F[1] + rod.F[2]
        G = np.array(rod.G[:])
        nL = np.array([0.0, 0.0, Fsum]) + p.tip_mass * G + np.array(w.force)
        Mp = np.zeros(3)
        for i, pi in enumerate(p.chamber_positions):
            Mp += rod.F[i] * np.cross(pi, [0.0, 0.0, 1.0])
        mL = Mp + np.array(w.moment)
        weight = p.mass_per_length * p.length * G
        n0 = nL + weight
        m0 = mL + np.cross([0.0, 0.0, p.length], nL + 0.5 * weight)
        return np.concatenate([n0, m0])

    def _where(self, row: int) -> float:
        """The arc length s of an evaluation row (a node, or Heun's predicted point of node k + 1)."""
        N = self.solver.n_nodes
        return (row if row <= N else row - N) * self.params.length / N

    def _invalid_message(self, invalid: tuple[float, int], what: str) -> str:
        v3, row = invalid
        EA = self.params.axial_stiffness
        return (
            f"{what}: the solution's stretch v3 = {v3:.4g} <= 0 at s = {self._where(row):.4g} m, i.e. the "
            f"rod would pass through itself there (the axial load exceeds what EA = {EA:.4g} N can carry "
            "with a positive length); the model is not valid for these inputs, so no state is reported"
        )

    # ------------------------------------------------------------------ statics
    def _solve_static(
        self, pressure: Sequence[float], wrench: Wrench | None, g0: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Diagnostics]:
        """Static BVP (c0 = 0, no history); load continuation when a direct Newton solve fails."""
        t0 = time.perf_counter()
        N = self.solver.n_nodes
        Y = np.zeros((N + 1, NY))
        Z = np.zeros((2 * N + 1, NS))
        tol, maxit = self.solver.tolerance, self.solver.max_iterations
        out = _Outcome()
        for increments in (1, 4, 16, 64):
            g = None
            ok = True
            for k in range(1, increments + 1):
                scale = k / increments
                self._set_inputs(pressure, wrench, 0.0, scale)
                if g is None:
                    g = g0.copy() if (g0 is not None and increments == 1) else self._static_guess(wrench)
                self._static_newton.invalidate()
                status = self._static_newton.solve(self._rod, self._zero_hist, g, tol, maxit * 2, Y, Z)
                out.add(status, self._static_newton.info)
                if status != 0:
                    ok = False
                    break
            if ok and g is not None:  # g: set by the first increment
                diag = Diagnostics(
                    converged=True,
                    iterations=out.iterations,
                    residual=out.residual,
                    wall_time=time.perf_counter() - t0,
                    lambda_L=0.0,
                    evaluations=out.evaluations,
                    jacobians=out.jacobians,
                    message="" if increments == 1 else f"load continuation in {increments} increments",
                )
                self._set_inputs(pressure, wrench, 0.0)
                return g, Y, Z, diag
        self._set_inputs(pressure, wrench, 0.0)
        if out.invalid is not None:
            raise ValidityError(self._invalid_message(out.invalid, "the static solve failed"))
        raise ConvergenceError(
            f"static solve did not converge (residual {out.residual:.3g} > tolerance {tol:g} after load "
            "continuation in 64 increments); the loads may exceed what the rod can carry, or raise "
            "solver.max_iterations"
        )

    def statics(self, pressure: Sequence[float], tip_wrench: Wrench | None = None) -> StepResult:
        """Solve the static shape for chamber pressures and a tip wrench; the dynamic state is untouched.

        Parameters
        ----------
        pressure : the three chamber pressures, Pa gauge.
        tip_wrench : an external tip wrench, or None.

        Returns
        -------
        The static state (velocities zero) and its diagnostics. Raises ConvergenceError, ValidityError.
        """
        _, Y, Z, diag = self._solve_static(pressure, tip_wrench)
        res = self._result(Y, Z, self.t, diag, pressure)
        res.state.q[:] = 0.0
        res.state.w[:] = 0.0
        return res

    # ------------------------------------------------------------------ dynamics
    def reset(self, pressure: Sequence[float], disturbance: Wrench | None = None, t: float = 0.0) -> StepResult:
        """Set the initial condition: the static solution for the initial inputs, at rest (eq. 15-16).

        Parameters
        ----------
        pressure : the three chamber pressures, Pa gauge, held since before ``t``.
        disturbance : an external tip wrench, or None.
        t : the initial time, s.

        Returns
        -------
        The initial state and its diagnostics.
        """
        g, Y, Z, diag = self._solve_static(pressure, disturbance)
        for rows, fields in ((Y, NODE_FIELDS), (Z, STAGE_FIELDS)):  # at rest: q = w = 0
            rows[:, fields["q"]] = 0.0
            rows[:, fields["w"]] = 0.0
        # the rest history: y(i-1) = y(i-2) = y, y_t = 0 (c0 = 0 and no history), and the predicted offsets
        kernel.accept(0.0, Z, self._zero_hist, self._y1, self._y2, self._yd1, self._offset)
        self._y2[:] = self._y1
        for _ in range(kernel.NG):  # g(i-k) = g(i): at rest
            self._work.push_guess(g, self.solver.tolerance)
        self._newton.invalidate()
        self._ready = True
        self.t = float(t)
        self._start_left, self._start = 0, None
        self._inputs = (self._input_key(pressure, disturbance),) * 2  # held since before t: the rest history
        res = self._result(Y, Z, self.t, diag, pressure)
        self.state = res.state
        return res

    def restart(self) -> None:
        """Take the next ``solver.startup_steps`` steps as a start-up (see START_SUBSTEPS).

        step() does this itself when its inputs jump (see _input_key); a caller may force it.
        """
        self._start_left = self.solver.startup_steps
        self._start = None

    @staticmethod
    def _input_key(pressure: Sequence[float], disturbance: Wrench | None) -> tuple:
        """The step's inputs, compared exactly: a change after a hold is a jump (step() restarts on it).

        A jump is inputs that differ from the last step's while those equalled the step's before (a held
        value left: pressure steps of a schedule, the edges of a disturbance pulse, held commands). Inputs
        that change every step (a controller at the plant's rate) are not jumps after the first change. The
        rule reads only the input sequence, so every path that feeds the same inputs (one-process runner,
        simulator node, ``softarm compare``) restarts at the same steps.
        """
        w = disturbance
        wkey = None if w is None else (tuple(map(float, w.force)), tuple(map(float, w.moment)), w.frame)
        return tuple(map(float, pressure)), wkey

    def _is_jump(self, key: tuple, last: tuple, before: tuple) -> bool:
        """Whether inputs ``key`` after ``last`` (and ``before`` it) are a jump, on which step() restarts.

        A jump is a held input that changes: the disturbance by any amount (its edges are rare events), a
        pressure by more than ``solver.startup_jump`` in some chamber. The plain step's error is first order
        in dt and proportional to the jump (docs/model.md, "The start-up after an input jump"), so a
        controller's command held for a period and then changed a little needs no restart: in a realtime
        loop that is nearly every period, and restarting there would cost sub-steps every step.
        """
        if key == last or last != before:
            return False
        if key[1] != last[1] or len(key[0]) != len(last[0]):
            return True
        return max(abs(a - b) for a, b in zip(key[0], last[0])) > self.solver.startup_jump

    def _history(self, coef: BDFAlpha, y1: np.ndarray, y2: np.ndarray, yd1: np.ndarray) -> np.ndarray:
        """The y_h of eq. 28 (y_t = c0 y + y_h) for all 2N + 1 evaluation points (``kernel.history``).

        Nodes: BDF-alpha on the node values. A predicted point of node k + 1 takes the node's rate
        plus the implicit-Euler rate of its offset from the node, y_t~ = y_t(k+1) + (delta - delta_prev)/dt
        ... with c0 in place of 1/dt so that it is linear in the point's own value:
        y_h~ = y_h(k+1) - c0 delta_prev. At rest delta = delta_prev, every rate is zero, and the static
        solution is an exact fixed point of the dynamic scheme (docs/model.md number 7).
        """
        return kernel.history(_bdf(coef), y1, y2, yd1, self._offset)

    def _attempt(
        self, coef: BDFAlpha, y1: np.ndarray, y2: np.ndarray, yd1: np.ndarray, g: np.ndarray, maxit: int, fresh: bool
    ) -> _Attempt:
        N = self.solver.n_nodes
        hist = self._history(coef, y1, y2, yd1)
        self._rod.c0 = coef.c0
        Y = np.empty((N + 1, NY))
        Z = np.empty((2 * N + 1, NS))
        if fresh:
            self._newton.invalidate()
        status = self._newton.solve(self._rod, hist, g, self.solver.tolerance, maxit, Y, Z)
        return _Attempt(status, Y, Z, hist, g)

    def step(self, pressure: Sequence[float], disturbance: Wrench | None = None) -> StepResult:
        """Advance one ``solver.dt`` with the inputs at the new time (implicit BDF-alpha, eq. 28).

        Parameters
        ----------
        pressure : the three chamber pressures at the new time, Pa gauge.
        disturbance : an external tip wrench at the new time, or None.

        Returns
        -------
        The state at t + dt, the diagnostics of its solve and the pressures applied. Raises RuntimeError before
        ``reset()``; ConvergenceError, ConditioningError or ValidityError when no method solves the step (the
        last state is kept).
        """
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        t0 = time.perf_counter()
        key = self._input_key(pressure, disturbance)
        last, before = self._inputs
        if key != last:
            if self._is_jump(key, last, before):
                self.restart()
            # the warm start's order rises more cautiously after an input change (sa_step, VARIED_MARGIN): the
            # solutions' smoothness in time is then the inputs' (docs/engine.md, "Speed")
            self._work.struct.varied = 1
        self._inputs = (key, last)
        if self._start_left > 0:
            started = self._start_step(pressure, disturbance, t0)
            if started is not None:
                return started
            self._start_left, self._start = 0, None  # the plain scheme takes over
        if self._written != key[1]:  # rod_t holds the loads of the last step until another path writes them
            self._set_inputs(key[0], disturbance, self._bdf.c0)  # the pressures as parsed for the key
            self._written = key[1]
        out = None
        if self._single:
            # The common step, compiled: the pressures' forces, history, warm start (sa_step), Newton with the
            # reused Jacobian, history shift (kernel.StepWork); the rest of this method is the rare paths.
            work = self._work
            status = work.step(self._rod_address, key[0])
            if status == 0:
                info = work.info
                self.t += self._bdf_dt
                # positional, as declared: keywords cost a tenth of the step (docs/engine.md)
                diag = Diagnostics(
                    True,
                    info.iterations,
                    info.residual,
                    time.perf_counter() - t0,
                    self._lamL,
                    info.evaluations,
                    1,
                    info.jacobians,
                    "",
                    self._family,
                )
                state = RodState(self.t, self._s, work.Y.copy(), self._S_nodes.copy())
                res = StepResult(state, diag, self._pressure_array(key[0]))
                self.state = state
                return res
            out = _Outcome()  # what the attempts measured (the rare paths)
            out.add(status, work.info)
        return self._rare_step(pressure, disturbance, self._bdf, out or _Outcome(), t0)

    def _pressure_array(self, values: tuple[float, ...]) -> np.ndarray:
        """The step's pressures as a read-only array, shared by consecutive results with the same pressures."""
        if values != self._p_values:
            # read-only because its buffer is immutable bytes: half the cost of np.array + setflags (docs/engine.md)
            self._p_values, self._p_array = values, np.frombuffer(_PACK3(*values))
        return self._p_array

    def _rare_step(
        self, pressure: Sequence[float], disturbance: Wrench | None, coef: BDFAlpha, out: _Outcome, t0: float
    ) -> StepResult:
        """The step's retries after the compiled step failed (or where single shooting cannot work).

        In order: single shooting from the last solution with a fresh Jacobian; multiple shooting where
        single shooting may fail (lambda*L > MULTIPLE_SHOOTING_FROM), cannot work (> CONDITIONING_LIMIT,
        or solver.shooting = multiple), or where an integration overflowed (whatever the estimate), with
        more segments while it overflows; sub-steps (single shooting). Multiple shooting needs the grid to
        resolve the step's boundary layer (lambda*ds <= MAX_LAMBDA_DS).
        """
        dt = self.solver.dt
        lamL, family = self._lamL, self._family
        maxit = self.solver.max_iterations
        single = self._single
        N = self.solver.n_nodes
        lam_ds = lamL / N
        segments = segments_for(lamL, N)
        y1, y2, yd1 = self._y1, self._y2, self._yd1
        tried_multiple = 0  # segments of the last multiple-shooting attempt
        # after an overflow, multiple shooting directly (whatever the estimate): the step's BVP is worse
        # conditioned than lambda*L says, and a fresh single-shooting Jacobian would amplify the same way
        attempts: list[tuple[Method, int]] = [(Method.SINGLE, 0)] if single and not out.overflow else []
        while attempts or self._multiple_wanted(out, tried_multiple, lam_ds, single):
            if attempts:
                method, m = attempts.pop(0)
            else:
                method, m = Method.MULTIPLE, segments if not tried_multiple else _doubled(tried_multiple, N)
            if method == Method.SINGLE:
                g_start = self._g.copy()
                status, Y, Z, hist, g = self._attempt(coef, y1, y2, yd1, g_start, 3 * maxit, True)
                info = self._newton.info
            else:
                tried_multiple = m
                g_guess = 2.0 * self._g - self._g_prev  # linear extrapolation of n(0), m(0)
                status, Y, Z, hist, g = self._attempt_multiple(coef, g_guess, m, 3 * maxit)
                info = self._multi.info
            out.add(status, info)
            if status == 0:
                self._accept(coef, Z, hist, g)
                if method == Method.MULTIPLE:
                    self._newton.invalidate()
                message = "" if method == Method.SINGLE else f"multiple shooting over {m} segments"
                if out.overflow:
                    message += ("; " if message else "") + "after an integration overflowed"
                diag = Diagnostics(
                    converged=True,
                    iterations=out.iterations,
                    residual=out.residual,
                    wall_time=time.perf_counter() - t0,
                    lambda_L=lamL,
                    evaluations=out.evaluations,
                    jacobians=out.jacobians,
                    message=message,
                    lambda_family=family,
                    method=method,
                )
                return self._commit(Y, Z, dt, diag, pressure)
        # Retry with sub-steps: the history at t - delta is interpolated between y(i-1) and y(i-2).
        # (Sub-steps raise lambda*L, so they are no remedy for conditioning.)
        for k in (2, 4, 8) if single else ():
            sub = self._substeps(k, pressure, disturbance)
            out.iterations += sub.iterations
            out.evaluations += sub.evaluations
            out.jacobians += sub.jacobians
            if sub.solved is not None:
                Y, Z = sub.solved.Y, sub.solved.Z
                diag = Diagnostics(
                    converged=True,
                    iterations=out.iterations,
                    residual=float(self._newton.info.residual),
                    wall_time=time.perf_counter() - t0,
                    lambda_L=lamL,
                    evaluations=out.evaluations,
                    substeps=k,
                    jacobians=out.jacobians,
                    message=f"converged with {k} sub-steps",
                    lambda_family=family,
                )
                self._set_inputs(pressure, disturbance, coef.c0)
                return self._commit(Y, Z, dt, diag, pressure)
            out.residual = sub.residual
        self._set_inputs(pressure, disturbance, coef.c0)
        self._newton.invalidate()
        self._multi.invalidate()
        raise self._step_error(out, single, tried_multiple)

    def _multiple_wanted(self, out: _Outcome, tried: int, lam_ds: float, single: bool) -> bool:
        """Whether (another) multiple-shooting attempt is due (see _rare_step)."""
        N = self.solver.n_nodes
        if lam_ds > MAX_LAMBDA_DS:
            return False
        if not tried:
            return self._lamL > MULTIPLE_SHOOTING_FROM or not single or out.overflow
        return _more_segments(out.status, tried, N)  # the last multiple-shooting attempt overflowed or stalled

    def _step_error(self, out: _Outcome, single: bool, segments: int) -> Exception:
        """The typed error of a step that no method solved, naming what was measured and what would help."""
        N, dt = self.solver.n_nodes, self.solver.dt
        lamL, family = self._lamL, self._family
        lam_ds = lamL / N
        when = f"step at t = {self.t + dt:.6g} s"
        if out.invalid is not None:
            return ValidityError(self._invalid_message(out.invalid, f"{when} failed"))
        tried = []
        if single:
            tried.append(f"single shooting ({out.iterations} Newton iterations in all) and sub-steps of dt/8")
        if segments:
            tried.append(f"multiple shooting over up to {segments} segments")
        msg = (
            f"{when} did not converge: shooting residual {out.residual:.3g} > tolerance "
            f"{self.solver.tolerance:g} after {' and '.join(tried) or 'no applicable method'}"
        )
        cond = f"lambda*L = {lamL:.1f} ({family} family)"
        # What lowers lambda*L (params.conditioning): a larger dt always; viscosity where it is small.
        if family == "bending":
            grow = "lambda*L grows as dt^-1/2 for this family, so a smaller solver.dt makes it worse"
        else:
            grow = "lambda*L grows as 1/dt, so a smaller solver.dt makes it worse"
        need_nodes = math.ceil(lamL / MAX_LAMBDA_DS)
        robust = (
            f"more solver.n_nodes (at least {need_nodes}, so that lambda*L/n_nodes <= {MAX_LAMBDA_DS:g} and "
            "multiple shooting resolves the step)"
            if lam_ds > MAX_LAMBDA_DS
            else "solver.shooting: multiple"
            if single
            else "a looser solver.tolerance"
        )
        if lamL > CONDITIONING_LIMIT or lam_ds > MAX_LAMBDA_DS or (out.overflow and lamL > MULTIPLE_SHOOTING_FROM):
            why = [f"{cond}: solutions grow like exp({lamL:.0f}) along the rod"]
            if lamL > CONDITIONING_LIMIT:
                why.append(f"beyond single shooting (lambda*L > {CONDITIONING_LIMIT:g})")
            if lam_ds > MAX_LAMBDA_DS:
                why.append(
                    f"and lambda*ds = {lam_ds:.2f} > {MAX_LAMBDA_DS:g}: the grid of {N} nodes does not "
                    "resolve the step's boundary layer, so the robust (multiple-shooting) solver cannot "
                    "be used either"
                )
            if out.overflow:
                why.append("an integration overflowed (inf)")
            return ConditioningError(
                f"{msg}. Cause: the step's boundary value problem is ill-conditioned ({', '.join(why)}). "
                f"Remedy: a larger solver.dt ({grow}), more arm.viscosity, {robust}"
            )
        if out.overflow:
            return ConvergenceError(
                f"{msg}. Cause: an integration overflowed (inf) although {cond} is moderate: the guess was far "
                "from the solution (a large or abrupt change of the inputs). Remedy: smaller or smoother input "
                "changes (a ramp), a smaller solver.dt, or solver.shooting: multiple"
            )
        return ConvergenceError(
            f"{msg} ({cond}, well conditioned). Cause: Newton did not reach the tolerance: the inputs may change "
            "too abruptly or the loads exceed what the rod carries. Remedy: smaller or smoother input changes, "
            "a smaller solver.dt, or a larger solver.max_iterations"
        )

    def _start_step(self, pressure: Sequence[float], disturbance: Wrench | None, t0: float) -> StepResult | None:
        """One start-up step in k sub-steps (see START_SUBSTEPS); None when it cannot be taken."""
        dt, alpha, N = self.solver.dt, self.solver.alpha, self.solver.n_nodes
        if self._start is None:
            lam = {k: lambda_L(self.params, BDFAlpha.of(dt / k, alpha).c0) for k in START_SUBSTEPS}
            k = next(
                (k for k in START_SUBSTEPS if lam[k] / N <= START_MAX_LAMBDA_DS and self._sub_methods(lam[k])), None
            )
            if k is None:
                return None
            self._start = (k, self._y1.copy(), self._y1.copy(), self._yd1.copy(), True)
        k, y1, y2, yd1, first = self._start
        delta = dt / k
        euler = BDFAlpha(c0=1.0 / delta, c1=-1.0 / delta, c2=0.0, d1=0.0)  # y_t = (y - y(i-1)) / delta
        bdf = BDFAlpha.of(delta, alpha)
        coefs = [euler] + [bdf] * (k - 1) if first else [bdf] * k
        sub = self._sub_solve(coefs, (y1, y2, yd1), pressure, disturbance, self._sub_methods)
        if sub.solved is None:
            return None
        Y, Z, g, (y1, y2, yd1) = sub.solved
        used = sub.used
        # hand over the full-step history: y(t - dt) is the last full step's, y_t the last sub-step's
        self._shift(y1, yd1, g)
        self._newton.invalidate()
        self._multi.invalidate()
        self._start_left = self._start_left - 1 if k > 1 else 0  # k = 1: one implicit-Euler step is the start-up
        self._start = (k, y1, y2, yd1, False) if self._start_left > 0 else None
        self._set_inputs(pressure, disturbance, self._bdf.c0)
        lamL, family = worst_family(self.params, bdf.c0)
        how = "" if used == {Method.SINGLE} else f", multiple shooting over {sub.segments} segments"
        what = (
            "start-up: one implicit-Euler step"
            if k == 1
            else f"start-up in {k} sub-steps" + (" (implicit Euler, then BDF-alpha)" if first else "")
        )
        diag = Diagnostics(
            converged=True,
            iterations=sub.iterations,
            residual=sub.residual,
            wall_time=time.perf_counter() - t0,
            lambda_L=lamL,
            evaluations=sub.evaluations,
            substeps=k,
            jacobians=sub.jacobians,
            message=what + how,
            lambda_family=family,
            method=Method.SINGLE if used == {Method.SINGLE} else Method.MULTIPLE,
        )
        return self._commit(Y, Z, dt, diag, pressure)

    def _shift(self, y1: np.ndarray, yd1: np.ndarray, g: np.ndarray) -> None:
        """Hand a solved sub-step sequence's history to the full-step history (in place): y(i-2) <- y(i-1)."""
        self._y2[:] = self._y1
        self._y1[:] = y1
        self._yd1[:] = yd1
        self._work.push_guess(g, self.solver.tolerance)  # (solved to within the tolerance)

    def _sub_solve(
        self,
        coefs: Sequence[BDFAlpha],
        history: tuple[np.ndarray, np.ndarray, np.ndarray],
        pressure: Sequence[float],
        disturbance: Wrench | None,
        methods: Callable[[float], list[Method]],
    ) -> _SubSolve:
        """Solve consecutive sub-steps, one per coefficient set, from the history (y(i-1), y(i-2), y_t(i-1)).

        Each sub-step takes the first of ``methods(lambda*L)`` that converges. On a failure ``solved`` is None
        and the predicted-point offsets are restored.
        """
        N1 = self.solver.n_nodes + 1
        y1, y2, yd1 = (a.copy() for a in history)
        offset0, g = self._offset.copy(), self._g.copy()
        guess = None  # multiple shooting starts from the last step's node states, then from the last sub-step's
        iterations = evaluations = jacobians = 0
        residual, used, most = float("inf"), set(), 0
        maxit = 3 * self.solver.max_iterations
        for coef in coefs:
            self._set_inputs(pressure, disturbance, coef.c0)
            lamL = lambda_L(self.params, coef.c0)
            status = -1
            for method in methods(lamL):
                if method == Method.SINGLE:  # a fresh Jacobian per sub-step: fast transients defeat Broyden updates
                    status, Y, Z, hist, g_new = self._attempt(coef, y1, y2, yd1, g.copy(), maxit, True)
                    info = self._newton.info
                    iterations, evaluations, jacobians = _counted(info, iterations, evaluations, jacobians)
                else:
                    m = segments_for(lamL, N1 - 1)
                    while True:
                        status, Y, Z, hist, g_new = self._attempt_multiple(
                            coef, g.copy(), m, maxit, (y1, y2, yd1), guess
                        )
                        info = self._multi.info
                        iterations, evaluations, jacobians = _counted(info, iterations, evaluations, jacobians)
                        if status == 0 or not _more_segments(status, m, N1 - 1):
                            break
                        m = _doubled(m, N1 - 1)
                residual = float(info.residual)
                if status == 0:
                    used.add(method)
                    most = max(most, m) if method == Method.MULTIPLE else most
                    break
            if status != 0:
                self._offset[:] = offset0
                self._newton.invalidate()
                self._multi.invalidate()
                return _SubSolve(None, iterations, evaluations, jacobians, residual, used, most)
            g = g_new
            kernel.accept(coef.c0, Z, hist, y1, y2, yd1, self._offset)
            guess = Y
        return _SubSolve(_Solved(Y, Z, g, (y1, y2, yd1)), iterations, evaluations, jacobians, residual, used, most)

    def _sub_methods(self, lamL: float) -> list[Method]:
        """Shooting methods, in order, for a start-up sub-step of conditioning lamL (empty: none resolves it).

        As in step(): single shooting up to CONDITIONING_LIMIT (auto), multiple shooting where single
        shooting may fail (lambda*L > MULTIPLE_SHOOTING_FROM) or cannot work, within MAX_LAMBDA_DS; unlike
        step(), multiple shooting is tried first where both apply.
        """
        out = []
        if lamL <= CONDITIONING_LIMIT and self.solver.shooting == Shooting.AUTO:
            out.append(Method.SINGLE)
        if (lamL > MULTIPLE_SHOOTING_FROM or not out) and lamL / self.solver.n_nodes <= MAX_LAMBDA_DS:
            # multiple shooting first: a start-up's fast transient from a guess one sub-step old can send
            # single shooting at this conditioning on a long line search to a spurious root (the steel
            # cantilever's release at solver.tolerance 1e-8: 68 iterations, then no step could follow)
            out.insert(0, Method.MULTIPLE)
        return out

    def _accept(self, coef: BDFAlpha, Z: np.ndarray, hist: np.ndarray, g: np.ndarray) -> None:
        """Shift the eq. 28 history after a converged solve (``kernel.accept``, as the compiled step does)."""
        kernel.accept(coef.c0, Z, hist, self._y1, self._y2, self._yd1, self._offset)
        self._work.push_guess(g, self.solver.tolerance)  # (solved to within the tolerance)

    def _attempt_multiple(
        self,
        coef: BDFAlpha,
        g: np.ndarray,
        segments: int,
        maxit: int,
        history: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        guess: np.ndarray | None = None,
    ) -> _Attempt:
        """Solve the step by multiple shooting, by default from the step history and the last step's node states."""
        N = self.solver.n_nodes
        y1, y2, yd1 = history if history is not None else (self._y1, self._y2, self._yd1)
        hist = self._history(coef, y1, y2, yd1)
        self._rod.c0 = coef.c0
        if guess is None:
            assert self.state is not None  # reset() set it
            guess = self.state.Y
        Y = np.empty((N + 1, NY))
        Z = np.empty((2 * N + 1, NS))
        status = self._multi.solve(self._rod, hist, g, guess, segments, self.solver.tolerance, maxit, Y, Z)
        return _Attempt(status, Y, Z, hist, g)

    def _substeps(self, k: int, pressure: Sequence[float], disturbance: Wrench | None) -> _SubSolve:
        """Retry the step in k sub-steps (single shooting); on success the full-step history is handed over."""
        dt = self.solver.dt
        delta = dt / k
        coef = BDFAlpha.of(delta, self.solver.alpha)
        y2 = self._y1 + (delta / dt) * (self._y2 - self._y1)
        sub = self._sub_solve(
            [coef] * k, (self._y1, y2, self._yd1), pressure, disturbance, lambda lamL: [Method.SINGLE]
        )
        if sub.solved is not None:
            _, _, g, (y1, _, yd1) = sub.solved
            # The next full step needs y at t - dt, which is exactly the state before the sub-steps.
            self._shift(y1, yd1, g)
            self._newton.invalidate()
        return sub

    def _commit(
        self, Y: np.ndarray, Z: np.ndarray, dt: float, diag: Diagnostics, pressure: Sequence[float]
    ) -> StepResult:
        self.t += dt
        res = self._result(Y, Z, self.t, diag, pressure)
        self.state = res.state
        return res

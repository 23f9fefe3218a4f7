"""The fit: nonlinear least squares through the model (scipy.optimize.least_squares), a few starts,
95 % confidence intervals from the Jacobian at the optimum, and identifiability warnings.

The residual is model minus measurement of every measured tip coordinate (m). The fit variables are the
parameters divided by their initial values (:mod:`.keys`). The Jacobian is a forward difference whose
columns are evaluated together through :func:`.evaluate.evaluate_many` (all cores). The covariance is
s^2 (J^T J)^-1 with s^2 the residual variance (sum of squares / (m - k)); the intervals use Student's t.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from ..arm import ArmParameters
from ..config import settings
from ..errors import CalibrationError
from .evaluate import evaluate_many, make_executor, predict
from .keys import FitKey, apply_values

__all__ = ["CORRELATION_WARNING", "FitResult", "ParameterFit", "check_counts", "expected_evaluations", "fit"]

CORRELATION_WARNING = 0.95  # |correlation| above which two parameters are reported as not told apart
NO_EFFECT_M = 1e-12  # a parameter whose 100 % change moves no measured coordinate by this much is not identified
FD_STEP = 1e-4  # forward-difference step of the (dimensionless) fit variables
START_FACTORS = (1.0, 0.6, 1.6, 0.8, 1.3)  # the starts: the initial values times these factors
RANK_TOLERANCE = 1e-7  # singular value (of the column-normalised Jacobian) below which a combination is unseen
FAILED_RESIDUAL_M = 1.0  # residual of every coordinate where the model cannot be solved (the fit steps back)
TYPICAL_ITERATIONS = 10  # Jacobians per start a fit of this package's data typically takes (its estimate)

# Pairs a plain warning explains (the physics that couples them).
_PAIR_HINTS = {
    frozenset(
        {"arm.youngs_modulus", "arm.second_moment"}
    ): "E and I enter the bending only as the product E*I; only the extension (E*A) and the torsion tell them "
    "apart: fit one of them, or add data that separate them",
    frozenset({"arm.youngs_modulus", "arm.area"}): "E and A enter the extension only as E*A: fit one of them",
    frozenset(
        {"arm.chamber_offset", "arm.youngs_modulus"}
    ): "the chamber offset d and E enter the bending as d/(E*I): fit one of them",
    frozenset(
        {"arm.chamber_offset", "arm.second_moment"}
    ): "the chamber offset d and I enter the bending as d/(E*I): fit one of them",
    frozenset({"arm.chamber_radius", "arm.youngs_modulus"}): "the chamber area and E enter as A_i/E: fit one of them",
}


@dataclass
class ParameterFit:
    """One fitted key: initial and fitted value, 95 % interval (None when not identified)."""

    key: FitKey
    initial: float | list[float]
    value: float | list[float]
    x: float  # the fit variable (value / scale; a factor for a whole vector)
    ci95: tuple[float, float] | None  # of the fit variable times the scale (for a vector: of the factor)
    identified: bool = True

    def ci95_values(self) -> list[Any] | None:
        """The interval in parameter units (a whole vector: the lower and upper vectors)."""
        if self.ci95 is None:
            return None
        lo, hi = self.ci95
        if isinstance(self.initial, list):
            return [[lo * v for v in self.initial], [hi * v for v in self.initial]]
        return [lo, hi]


@dataclass
class FitResult:
    """Everything ``softarm calibrate`` reports."""

    parameters: list[ParameterFit]
    correlations: dict[str, dict[str, float | None]]  # None: with a parameter that is not identified
    warnings: list[str]
    n_points: int
    n_residuals: int
    length: float  # m, the arm's L0 (for % of length)
    before: np.ndarray  # (n,) error norm per point, initial parameters, m
    after: np.ndarray  # (n,) after the fit, m
    predicted_before: np.ndarray  # (n, 3)
    predicted_after: np.ndarray  # (n, 3)
    measured: np.ndarray  # (n, 3)
    fitted_params: dict[str, Any]
    starts: list[dict[str, Any]] = field(default_factory=list)
    evaluations: int = 0
    notes: list[str] = field(default_factory=list)

    @staticmethod
    def _rms(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(e**2))) if len(e) else 0.0

    def summary(self) -> dict[str, Any]:
        """The JSON report."""
        L = self.length
        out: dict[str, Any] = {"parameters": {}}
        for p in self.parameters:
            entry: dict[str, Any] = {"initial": p.initial, "value": p.value, "ci95": p.ci95_values()}
            if isinstance(p.initial, list):
                entry["factor"] = p.x
                entry["factor_ci95"] = list(p.ci95) if p.ci95 is not None else None
            if not p.identified:
                entry["identified"] = False
            out["parameters"][p.key.text] = entry
        rb, ra = self._rms(self.before), self._rms(self.after)
        out.update(
            {
                "residual_rms_before_m": rb,
                "residual_rms_after_m": ra,
                "residual_max_before_m": float(np.max(self.before)) if len(self.before) else 0.0,
                "residual_max_after_m": float(np.max(self.after)) if len(self.after) else 0.0,
                "residual_rms_before_percent_of_length": 100.0 * rb / L,
                "residual_rms_after_percent_of_length": 100.0 * ra / L,
                "residual_max_after_percent_of_length": 100.0
                * (float(np.max(self.after)) if len(self.after) else 0.0)
                / L,
                "n_points": self.n_points,
                "n_residuals": self.n_residuals,
                "correlations": self.correlations,
                "warnings": list(self.warnings),
                "notes": list(self.notes),
                "starts": self.starts,
                "evaluations": self.evaluations,
            }
        )
        return out

    def format(self) -> str:
        """The report as text."""
        s = self.summary()
        lines = [
            f"{s['n_points']} points ({s['n_residuals']} coordinates), {s['evaluations']} model evaluations",
            f"  {'parameter':<26}{'initial':>14}{'fitted':>14}   95 % interval",
        ]
        for p in self.parameters:
            if isinstance(p.initial, list):
                ci = "not identified" if p.ci95 is None else f"[{p.ci95[0]:.6g}, {p.ci95[1]:.6g}]"
                lines.append(f"  {p.key.text + ' (factor)':<26}{1.0:14.6g}{p.x:14.6g}   {ci}")
                values = cast("list[float]", p.value)  # a whole vector's value is a list, as its initial one
                lines.append(f"  {'':<26}{'':>14}  = [{', '.join(f'{v:.6g}' for v in values)}]")
            else:
                ci = "not identified" if p.ci95 is None else f"[{p.ci95[0]:.6g}, {p.ci95[1]:.6g}]"
                lines.append(f"  {p.key.text:<26}{p.initial:14.6g}{p.value:14.6g}   {ci}")
        names = list(self.correlations)
        if len(names) > 1:
            pairs = [(a, b, self.correlations[a][b]) for i, a in enumerate(names) for b in names[i + 1 :]]
            lines.append(
                "  correlations: "
                + ", ".join(f"{a} ~ {b}: " + ("n/a" if c is None else f"{c:+.3f}") for a, b, c in pairs)
            )
        lines.append(
            f"  residual RMS {s['residual_rms_before_m']:.3e} m -> {s['residual_rms_after_m']:.3e} m "
            f"({s['residual_rms_before_percent_of_length']:.3g} % -> "
            f"{s['residual_rms_after_percent_of_length']:.3g} % of L), max "
            f"{s['residual_max_before_m']:.3e} m -> {s['residual_max_after_m']:.3e} m"
        )
        lines += [f"  warning: {w}" for w in self.warnings]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


class _Model:
    """Residuals and forward-difference Jacobians with a cache, evaluations through evaluate_many."""

    def __init__(
        self,
        datasets: Sequence[Any],
        keys: Sequence[FitKey],
        params: Mapping[str, Any],
        executor: Any,
        workers: int | None,
    ) -> None:
        self.datasets = list(datasets)
        self.keys = list(keys)
        self.params = dict(params)
        self.executor = executor
        self.workers = workers
        self.measured = np.concatenate([d.position for d in self.datasets])
        mask = np.zeros((len(self.measured), 3), dtype=bool)
        row = 0
        for d in self.datasets:
            mask[row : row + d.n_points, list(d.axes)] = True
            row += d.n_points
        self.mask = mask
        self.fn = functools.partial(predict, self.datasets)
        self.cache: dict[tuple[float, ...], Any] = {}
        self.evaluations = 0
        self.bar: Any = None  # a progress bar of the evaluations (fit(progress=True))

    def params_at(self, x: Iterable[float]) -> dict[str, Any]:
        return apply_values(self.params, self.keys, x)

    def evaluate(self, xs: Sequence[np.ndarray]) -> list[Any]:
        todo = [x for x in xs if tuple(x) not in self.cache]
        unique = list({tuple(x): x for x in todo}.values())
        if unique:
            results = evaluate_many(
                self.fn, [self.params_at(x) for x in unique], workers=self.workers, executor=self.executor
            )
            self.evaluations += len(unique)
            if self.bar is not None:
                self.bar.update(len(unique))
            for x, r in zip(unique, results):
                self.cache[tuple(x)] = r
        return [self.cache[tuple(x)] for x in xs]

    def residual_of(self, ev: Any) -> np.ndarray | None:
        if ev.positions is None:
            return None
        return (ev.positions - self.measured)[self.mask]

    def residual(self, x: np.ndarray) -> np.ndarray:
        r = self.residual_of(self.evaluate([np.asarray(x, float)])[0])
        return np.full(int(self.mask.sum()), FAILED_RESIDUAL_M) if r is None else r

    def jacobian(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        steps = []
        for j in range(len(x)):
            h = FD_STEP * max(1.0, abs(x[j]))
            steps.append(h if x[j] + h <= hi[j] else -h)
        points = [x] + [x + np.eye(len(x))[j] * steps[j] for j in range(len(x))]
        evs = self.evaluate(points)
        r0 = self.residual_of(evs[0])
        if r0 is None:
            return np.zeros((int(self.mask.sum()), len(x)))
        J = np.empty((len(r0), len(x)))
        for j in range(len(x)):
            rj = self.residual_of(evs[j + 1])
            if rj is None:  # try the other side
                xb = x - np.eye(len(x))[j] * steps[j]
                rj = self.residual_of(self.evaluate([xb])[0])
                if rj is None:
                    raise CalibrationError(
                        f"the model cannot be solved next to {self.keys[j].text} = "
                        f"{self.keys[j].value(x[j], self.params)}: {evs[j + 1].error}"
                    )
                J[:, j] = (r0 - rj) / steps[j]
            else:
                J[:, j] = (rj - r0) / steps[j]
        return J


def _point_norms(pred: np.ndarray, meas: np.ndarray, mask: np.ndarray) -> np.ndarray:
    e = np.where(mask, pred - meas, 0.0)
    return np.linalg.norm(e, axis=1)


def check_counts(datasets: Sequence[Any], keys: Sequence[FitKey]) -> int:
    """Refuse (one line) data with no more measured coordinates than fitted keys; return the number of points."""
    n_points = sum(d.n_points for d in datasets)
    n_coords = sum(d.n_points * len(d.axes) for d in datasets)
    if n_coords <= len(keys):
        raise CalibrationError(
            f"too few points: {n_points} measured tip position(s) give {n_coords} coordinate(s) "
            f"for {len(keys)} fitted parameter(s); need more coordinates than parameters (one "
            "left over at least, to estimate the noise)"
        )
    return n_points


def expected_evaluations(n_keys: int, starts: int) -> int:
    """The model evaluations a fit of ``n_keys`` parameters from ``starts`` starting points typically takes (the
    wall-time estimate's count and the progress bar's total): :data:`TYPICAL_ITERATIONS` Jacobians (``n_keys``
    evaluations each, and the point itself) per start, and the final Jacobian."""
    return starts * TYPICAL_ITERATIONS * (n_keys + 1) + n_keys + 1


def fit(
    datasets: Sequence[Any],
    keys: Sequence[FitKey],
    params: Mapping[str, Any],
    starts: int = 3,
    workers: int | None = None,
    executor: Any = None,
    max_nfev: int = 60,
    progress: bool = False,
) -> FitResult:
    """Fit ``keys`` to the datasets from ``params`` (the initial values); see the module docstring.

    ``starts``: how many starting points (the initial values, then scaled by START_FACTORS); the best wins.
    ``executor``/``workers``: where the model runs (:func:`.evaluate.evaluate_many`).
    ``progress``: a progress bar of the model evaluations (tqdm, on stderr, on a terminal only).
    """
    from scipy.optimize import least_squares
    from scipy.stats import t as student_t

    n_points = check_counts(datasets, keys)
    own = executor is None and (workers is None or workers > 1)
    pool = make_executor(workers) if own else None
    bar: Any = None
    try:
        model = _Model(
            datasets,
            keys,
            params,
            executor if executor is not None else pool,
            1 if (pool is None and executor is None) else workers,
        )
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            bar = model.bar = tqdm(
                total=expected_evaluations(len(keys), starts), unit="eval", desc="calibrate", file=sys.stderr
            )
        x0 = np.array([k.x0(params) for k in keys])
        bounds = [k.bounds(params) for k in keys]
        lo = np.array([b[0] for b in bounds])
        hi = np.array([b[1] for b in bounds])
        ev0 = model.evaluate([x0])[0]
        if ev0.positions is None:
            raise CalibrationError(f"the model cannot be solved at the initial parameters: {ev0.error}")
        best = None
        tried: list[dict[str, Any]] = []

        def jac(x: np.ndarray) -> np.ndarray:
            return model.jacobian(x, lo, hi)

        for factor in START_FACTORS[: max(1, starts)]:
            xs = np.clip(x0 * factor if np.all(x0 != 0) else x0 + (factor - 1.0), lo, hi)
            res = least_squares(
                model.residual,
                xs,
                jac=jac,
                bounds=(lo, hi),
                method="trf",
                xtol=1e-10,
                ftol=1e-12,
                gtol=1e-12,
                max_nfev=max_nfev,
            )
            tried.append(
                {"factor": factor, "cost": float(res.cost), "status": int(res.status), "x": [float(v) for v in res.x]}
            )
            if best is None or res.cost < best.cost:
                best = res
        assert best is not None
        x = np.asarray(best.x, float)
        J = model.jacobian(x, lo, hi)
        r = model.residual(x)
        ev1 = model.evaluate([x])[0]
        if ev1.positions is None:  # every start ended where the model fails: data the model cannot describe
            raise CalibrationError(
                "the fit ended where the model cannot be solved ("
                + ", ".join(f"{key.text} = {key.value(v, params)}" for key, v in zip(keys, x))
                + f": {ev1.error}); the data are not tip positions of this arm in m under pressures in Pa?"
            )
        m, k = len(r), len(keys)
        dof = max(1, m - k)
        s2 = float(r @ r) / dof
        tq = float(student_t.ppf(0.975, dof))
        col = np.linalg.norm(J, axis=0)
        ident = col > NO_EFFECT_M
        warnings: list[str] = []
        notes: list[str] = []
        cov = np.full((k, k), np.nan)
        idx = np.nonzero(ident)[0]
        unbounded = np.zeros(k, dtype=bool)  # in a direction the data do not see at all: no interval
        if len(idx):
            # covariance s^2 (J^T J)^-1 through the SVD of the column-normalised J, so that a combination
            # the data cannot see (a singular value at round-off) gives no interval instead of pinv's
            # minimum-norm (and falsely tight) one
            Jn = J[:, idx] / col[idx]
            _, S, Vt = np.linalg.svd(Jn, full_matrices=False)
            null = S <= RANK_TOLERANCE * S[0]
            if np.any(null):
                involved = np.any(np.abs(Vt[null]) > 1e-3, axis=0)
                unbounded[idx[involved]] = True
            keep = ~null
            cov_n = (Vt[keep].T / S[keep] ** 2) @ Vt[keep]
            cov[np.ix_(idx, idx)] = s2 * cov_n / np.outer(col[idx], col[idx])
            if np.any(null):
                cov[np.ix_(idx, idx)] = np.where(
                    np.outer(unbounded[idx], unbounded[idx]), np.nan, cov[np.ix_(idx, idx)]
                )
        fits: list[ParameterFit] = []
        for j, key in enumerate(keys):
            scale = key.scale(params)
            if not ident[j]:
                ci = None
                warnings.append(
                    f"{key.text} has no effect on these data (a 100 % change moves the tip by "
                    f"{col[j]:.1e} m): it is not identified and keeps no meaningful interval"
                    + (
                        " (the viscosity acts only while the arm moves: fit it to a time series)"
                        if key.name == "arm.viscosity" and all(d.kind == "static" for d in datasets)
                        else ""
                    )
                )
            elif unbounded[j]:
                ci = None
                others = [keys[i].text for i in range(k) if unbounded[i] and i != j]
                warnings.append(
                    f"{key.text} is not identified by these data: only a combination with "
                    f"{', '.join(others) or 'the other parameters'} is seen (no meaningful interval)"
                )
            else:
                half = tq * math.sqrt(max(cov[j, j], 0.0))
                ci = (float((x[j] - half) * scale), float((x[j] + half) * scale))
                if abs(x[j]) > 0 and half > 0.5 * abs(x[j]):
                    warnings.append(
                        f"{key.text} is poorly determined by these data (95 % interval +-"
                        f"{100 * half / abs(x[j]):.0f} %)"
                    )
            if np.isclose(x[j], lo[j], rtol=1e-6, atol=0) or np.isclose(x[j], hi[j], rtol=1e-6, atol=0):
                warnings.append(
                    f"{key.text} ended on its bound ({key.value(x[j], params)}): the data want a value "
                    "outside the allowed range, or the model does not describe them"
                )
            fits.append(
                ParameterFit(key, key.initial(params), key.value(x[j], params), float(x[j]), ci, bool(ident[j]))
            )
        corr: dict[str, dict[str, float]] = {}
        for a in range(k):
            corr[keys[a].text] = {}
            for b in range(k):
                if ident[a] and ident[b]:
                    c = cov[a, b] / math.sqrt(cov[a, a] * cov[b, b]) if cov[a, a] > 0 and cov[b, b] > 0 else 0.0
                    corr[keys[a].text][keys[b].text] = float(np.clip(c, -1.0, 1.0))
                else:
                    corr[keys[a].text][keys[b].text] = float("nan") if a != b else 1.0
        for a in range(k):
            for b in range(a + 1, k):
                c = corr[keys[a].text][keys[b].text]
                if unbounded[a] and unbounded[b]:
                    c = 1.0 if np.sum(J[:, a] * J[:, b]) < 0 else -1.0  # exactly degenerate (aligned columns: -1)
                    corr[keys[a].text][keys[b].text] = corr[keys[b].text][keys[a].text] = c
                if math.isfinite(c) and abs(c) > CORRELATION_WARNING:
                    hint = _PAIR_HINTS.get(
                        frozenset({keys[a].name, keys[b].name}), "fit one of them, or add data that separate them"
                    )
                    warnings.append(
                        f"{keys[a].text} and {keys[b].text} cannot be told apart by these data "
                        f"(correlation {c:+.3f}; their intervals are wide for that reason): {hint}"
                    )
                elif math.isfinite(c) and {keys[a].name, keys[b].name} == {"arm.youngs_modulus", "arm.second_moment"}:
                    notes.append(
                        f"{keys[a].text} and {keys[b].text} are told apart here (correlation {c:+.3f}) only "
                        "by the extension, through E*A: that one modulus sets both the extension and the "
                        "bending is the model's assumption (a fibre-reinforced arm need not follow it)"
                    )
        # JSON has no NaN: a correlation with an unidentified parameter is null
        corr_json = {a: {b: (v if math.isfinite(v) else None) for b, v in row.items()} for a, row in corr.items()}
        fitted = model.params_at(x)
        return FitResult(
            parameters=fits,
            correlations=corr_json,
            warnings=warnings,
            n_points=n_points,
            n_residuals=m,
            length=settings(ArmParameters, fitted).length,
            before=_point_norms(ev0.positions, model.measured, model.mask),
            after=_point_norms(ev1.positions, model.measured, model.mask),
            predicted_before=ev0.positions,
            predicted_after=ev1.positions,
            measured=model.measured,
            fitted_params=fitted,
            starts=tried,
            evaluations=model.evaluations,
            notes=notes,
        )
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown()

"""The calibration's intervals and identifiability warnings against an independent reference (issue 27, item 8 and
acceptance 4).

``softarm calibrate``'s fit (:func:`softarm_ros.calibrate.fit`) runs here on a model that is *linear* in the fit
variables, so that its optimum, covariance and 95 % intervals have the closed forms of ordinary least squares:
x = (G^T G)^-1 G^T y, s^2 = |r|^2 / (m - k), cov = s^2 (G^T G)^-1, half-width t_{0.975, m-k} sqrt(cov_jj)
(docs/calibration.md, "Intervals"). The reference is computed here with numpy's ``lstsq`` on the measured
coordinates only; the fit goes through its own forward-difference Jacobian, mask, SVD and t quantile. Each check
below fails for one of the one-line bugs the audit made (unmeasured axes fitted too, ``ppf(0.95)``, ``/ m`` for
``/ dof``, the 0.95 correlation warning and the "poorly determined" threshold moved); each was made once and seen
to fail. The last test does the same through the real model: the intervals of a fit of E and the tip mass against
the same formula on a Jacobian computed here by central differences of :func:`softarm_ros.calibrate.predict`.
"""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from scipy.stats import t as t_dist

from softarm_ros.calibrate import fit, parse_keys, predict
from softarm_ros.calibrate.data import StaticData
from softarm_ros.calibrate.evaluate import Evaluation
from softarm_ros.config import defaults
from softarm_ros.model import CosseratArm

KEYS = ["arm.youngs_modulus", "arm.density"]
fit_module = importlib.import_module("softarm_ros.calibrate.fit")  # the module (the package exports its function)


class Linear:
    """Tip positions linear in the fit variables x = value / initial value: positions = base + G x (all three axes
    of every point, in the rows' order)."""

    def __init__(self, G: np.ndarray, base: np.ndarray, params: dict) -> None:
        self.G, self.base, self.params = G, base, params
        self.scales = [float(params[k]) for k in KEYS]

    def __call__(self, datasets, params) -> Evaluation:
        x = np.array([float(params[k]) / s for k, s in zip(KEYS, self.scales)])
        return Evaluation((self.base + self.G @ x).reshape(-1, 3))


def _datasets(measured: np.ndarray, n_full: int) -> list[StaticData]:
    """The first ``n_full`` points measured on x, y, z; the rest on z alone (as a recording of z only)."""
    zeros = np.zeros((len(measured), 3))
    return [
        StaticData("full.csv", zeros[:n_full], zeros[:n_full], measured[:n_full]),
        StaticData("z-only.csv", zeros[n_full:], zeros[n_full:], measured[n_full:], axes=(2,)),
    ]


def _mask(n: int, n_full: int) -> np.ndarray:
    mask = np.zeros((n, 3), dtype=bool)
    mask[:n_full] = True
    mask[n_full:, 2] = True
    return mask.ravel()


def _reference(G: np.ndarray, y: np.ndarray) -> dict:
    """Ordinary least squares on the measured rows: estimate, 95 % half-widths (Student's t, m - k dof) and the
    correlation of the two estimates."""
    m, k = G.shape
    x, *_ = np.linalg.lstsq(G, y, rcond=None)
    r = G @ x - y
    cov = (r @ r) / (m - k) * np.linalg.inv(G.T @ G)
    half = t_dist.ppf(0.975, m - k) * np.sqrt(np.diag(cov))
    return {"x": x, "half": half, "corr": cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])}


def _problem(monkeypatch, cosine: float = 0.3, noise: float = 1e-3):
    """A linear problem of 10 points (6 with x, y, z measured, 4 with z alone): returns the fit's result and the
    reference. The unmeasured coordinates hold 0 while the model puts them at 0.1 m and more: a fit that used
    them (the mask lost) would be pulled far off."""
    rng = np.random.default_rng(7)
    n, n_full = 10, 6
    mask = _mask(n, n_full)
    m = int(mask.sum())
    # two columns on the measured rows with the given cosine, the unmeasured rows large
    a = rng.normal(size=m)
    a /= np.linalg.norm(a)
    b = rng.normal(size=m)
    b -= (b @ a) * a
    b /= np.linalg.norm(b)
    cols = np.stack([a, cosine * a + np.sqrt(1 - cosine**2) * b], axis=1) * 0.01  # m per unit of x
    G = np.zeros((3 * n, 2))
    G[mask] = cols
    G[~mask] = rng.uniform(0.1, 0.2, size=(int((~mask).sum()), 2))
    base = np.tile([0.0, 0.0, 0.17], n).astype(float)
    x_true = np.array([1.15, 0.9])
    e = rng.normal(size=m)
    e -= cols @ np.linalg.lstsq(cols, e, rcond=None)[0]  # orthogonal to the columns: the estimate is x_true
    measured = np.zeros(3 * n)
    measured[mask] = base[mask] + cols @ x_true + noise * e / np.linalg.norm(e) * np.sqrt(m)
    params = defaults()
    monkeypatch.setattr(fit_module, "predict", Linear(G, base, params))
    result = fit(_datasets(measured.reshape(n, 3), n_full), parse_keys(KEYS, params), params, starts=1, workers=1)
    ref = _reference(cols, measured[mask] - base[mask])
    return result, ref, params


def test_intervals_equal_ordinary_least_squares_on_the_measured_coordinates(monkeypatch):
    """Estimate and 95 % interval of each parameter equal the closed form (1e-6): the unmeasured axes are not
    fitted, the quantile is t_{0.975}, the variance divides by m - k."""
    result, ref, params = _problem(monkeypatch)
    assert result.n_residuals == 6 * 3 + 4
    for j, p in enumerate(result.parameters):
        scale = float(params[KEYS[j]])
        assert p.x == pytest.approx(ref["x"][j], rel=1e-8)
        lo, hi = p.ci95_values()
        assert 0.5 * (hi - lo) / scale == pytest.approx(ref["half"][j], rel=1e-6), (p.key.text, lo, hi)
    corr = result.correlations[KEYS[0]][KEYS[1]]
    assert corr == pytest.approx(ref["corr"], abs=1e-8)


@pytest.mark.parametrize("cosine, warned", [(0.96, True), (0.94, False)])
def test_the_correlation_warning_is_at_0_95(monkeypatch, cosine, warned):
    """Two columns at cosine c: the estimates correlate at -c (the closed form); the warning is given above 0.95
    and not below it (a threshold moved either way fails one of the two)."""
    result, ref, _ = _problem(monkeypatch, cosine=cosine)
    assert ref["corr"] == pytest.approx(-cosine, abs=1e-9)
    assert result.correlations[KEYS[0]][KEYS[1]] == pytest.approx(-cosine, abs=1e-8)
    said = [w for w in result.warnings if "cannot be told apart" in w]
    assert bool(said) == warned, result.warnings


@pytest.mark.parametrize("relative, warned", [(0.55, True), (0.45, False)])
def test_poorly_determined_is_an_interval_wider_than_half_the_value(monkeypatch, relative, warned):
    """The noise scaled so that E's 95 % half-width is 45 % or 55 % of its value (from the closed form): "poorly
    determined" is said at 55 % (with that figure) and not at 45 %."""
    _, ref, _ = _problem(monkeypatch, noise=1e-3)
    noise = 1e-3 * relative * ref["x"][0] / ref["half"][0]
    result, ref, _ = _problem(monkeypatch, noise=noise)
    assert ref["half"][0] / ref["x"][0] == pytest.approx(relative, rel=1e-9)
    said = [w for w in result.warnings if w.startswith(f"{KEYS[0]} is poorly determined")]
    assert bool(said) == warned, result.warnings
    if warned:
        assert f"+-{100 * relative:.0f} %" in said[0]


def test_the_real_models_intervals_equal_the_formula_on_an_independent_jacobian():
    """E and the tip mass from 8 static equilibria (0.05 mm noise): the fit's 95 % intervals against s^2 (J^T J)^-1
    with J by central differences of the model computed here (step 1e-3 of each variable), the residual from
    ``predict`` at the fitted values, t_{0.975, m-k}: within 2 % (the fit's forward differences against central
    ones; the audit's bugs move the widths by 29-54 %)."""
    from test_calibrate import STATIC_PRESSURES

    params = defaults()
    truth = {**params, "arm.youngs_modulus": 402.5e3, "arm.tip_mass": 0.25}
    arm = CosseratArm.from_config(truth)
    rng = np.random.default_rng(3)
    meas = np.array([arm.statics(p).state.tip_position + rng.normal(0.0, 5e-5, 3) for p in STATIC_PRESSURES])
    zeros = np.zeros((len(meas), 3))
    data = [StaticData("static.csv", np.array(STATIC_PRESSURES, float), zeros, meas)]
    keys = parse_keys(["arm.youngs_modulus", "arm.tip_mass"], params)
    result = fit(data, keys, params, starts=1, workers=1)
    x = np.array([p.x for p in result.parameters])
    scales = np.array([k.scale(params) for k in keys])

    def residual(xv: np.ndarray) -> np.ndarray:
        p = {**params, **{k.name: float(v * s) for k, v, s in zip(keys, xv, scales)}}
        return (predict(data, p).positions - meas).ravel()

    h = 1e-3
    J = np.stack([(residual(x + h * np.eye(2)[j]) - residual(x - h * np.eye(2)[j])) / (2 * h) for j in range(2)], 1)
    r = residual(x)
    m, k = J.shape
    cov = (r @ r) / (m - k) * np.linalg.inv(J.T @ J)
    half = t_dist.ppf(0.975, m - k) * np.sqrt(np.diag(cov)) * scales
    for j, p in enumerate(result.parameters):
        lo, hi = p.ci95_values()
        assert 0.5 * (hi - lo) == pytest.approx(half[j], rel=0.02), (p.key.text, 0.5 * (hi - lo), half[j])

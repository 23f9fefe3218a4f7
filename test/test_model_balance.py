"""Guards on every term of the dynamic kernel: a 3-D release and the global momentum balances.

The planar swings of test_model_dynamics keep u parallel to omega (u x omega = 0), and the other dynamics
tests compare the engine with itself; these checks compare the engine's states with laws derived from
the continuum equations (docs/model.md, "The equations") and fail when any inertial or compatibility
term is wrong. Each docstring names the deliberate one-line kernel change the test was seen to catch.
"""

from __future__ import annotations

import functools

import numpy as np

# number 5's arm (docs/model.md, "number 5"): a large swing, no gravity; eq. 28 applied to a recorded history
from test_model_dynamics import SWING, _bdf_alpha_rate

from softarm_ros.config import validate
from softarm_ros.model import CosseratArm

RESET_P, STEP_P = [0.0, 100e3, 100e3], [0.0, 0.0, 100e3]  # the 3-D release: bent in x, then also in y


def _trapz(f: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Trapezoid over the node axis (axis 1) of f (time, node, ...)."""
    ds = np.diff(s)
    return np.einsum("tn...,n->t...", 0.5 * (f[:, 1:] + f[:, :-1]), ds)


@functools.cache
def release_3d(N: int, over: tuple = (), dt: float = 1e-3, T: float = 0.2, alpha: float = -0.2, ramp: float = 0.0):
    """The 3-D release (abrupt, or over ``ramp`` s as a raised cosine) with the plain eq. 28 start (so that
    eq. 28 is the rate of every step): the arm and its results."""
    arm = CosseratArm.from_config(
        validate(
            {
                **SWING,
                **dict(over),
                "solver.dt": dt,
                "solver.alpha": alpha,
                "solver.n_nodes": N,
                "solver.startup_steps": 0,
            }
        )
    )
    out = [arm.reset(RESET_P)]
    for k in range(int(round(T / dt))):
        t = (k + 1) * dt
        f = 0.0 if (ramp == 0.0 or t >= ramp) else 0.5 * (1 + np.cos(np.pi * t / ramp))
        out.append(arm.step([a + f * (b - a) for a, b in zip(STEP_P, RESET_P)]))
    return arm, out


def _stack(results, name):
    return np.array([getattr(res.state, name) for res in results])


def test_kinematic_consistency_of_a_3d_release():
    """R q and omega equal eq. 28's rate of the produced r(t), R(t) on a swing out of the plane.

    The release from [0, 100, 100] kPa to [0, 0, 100] kPa turns the bending plane, so u x omega != 0 and
    the u x omega and u x q terms of the compatibility equations (docs/model.md, "The equations") are
    exercised, which the planar swings are not. Measured at N = 20: 0.087 % (velocity) / 0.099 % (angular
    velocity) of the peaks; with the printed sign of eq. 3a (omega' = u_t + u x omega in _kernel_ode.h's rhs)
    7.4 % / 43 %.
    """
    arm, states = release_3d(20)
    dt, alpha = arm.solver.dt, arm.solver.alpha
    r, R, q, w = (_stack(states, k) for k in ("r", "R", "q", "w"))
    assert np.ptp(r[:, -1, 1]) > 0.02  # the tip really leaves the x-z plane (m)
    vel = np.einsum("tnij,tnj->tni", R, q)
    e_v = np.linalg.norm(_bdf_alpha_rate(r, dt, alpha) - vel, axis=2).max() / np.linalg.norm(vel, axis=2).max()
    Om = np.einsum("tnji,tnjk->tnik", R, _bdf_alpha_rate(R, dt, alpha))
    wv = 0.5 * np.stack(
        [Om[..., 2, 1] - Om[..., 1, 2], Om[..., 0, 2] - Om[..., 2, 0], Om[..., 1, 0] - Om[..., 0, 1]], axis=-1
    )
    e_w = np.linalg.norm(wv - w, axis=2).max() / np.linalg.norm(w, axis=2).max()
    assert e_v < 0.004 and e_w < 0.004, (e_v, e_w)


def momentum_balance(arm: CosseratArm, states) -> tuple[float, float]:
    """Relative errors of the global linear and angular momentum balances over a run.

    Linear: d/dt (int rho A R q ds + m_t R_L q_L) = -n(0) + (rho A L + m_t) G + sum F_i e3 + F_dis.
    Angular (about the base): d/dt (int (r x rho A R q + R rho J w) ds + r_L x m_t R_L q_L + R_L J_t w_L)
    = -m(0) + int r x rho A G ds + r_L x m_t G + sum p_i x F_i e3 + M_dis + r_L x F_dis.
    Both follow from integrating n' and m' + r' x n (docs/model.md, "The equations") along the rod and
    adding the tip mass's balance: the pressure loads f_p = -(sum F_i R e3)' and l_p + r x f_p =
    -sum F_i ((r + R p_i) x R e3)' integrate to the force and couple of the base caps. The rates are
    eq. 28's own; the errors are relative to the peak rate. No disturbance here (F_dis = M_dis = 0).
    """
    p, dt, alpha = arm.params, arm.solver.dt, arm.solver.alpha
    s = states[0].state.s
    r, R, n, m, q, w = (_stack(states, k) for k in ("r", "R", "n", "m", "q", "w"))
    rhoA, rhoJ, mt, Jt, G = p.density * p.area, p.density * p.second_moment, p.tip_mass, p.tip_inertia, p.gravity
    Rq = np.einsum("tnij,tnj->tni", R, q)
    P = rhoA * _trapz(Rq, s) + mt * Rq[:, -1]
    h_line = rhoA * np.cross(r, Rq) + np.einsum("tnij,tnj->tni", R, rhoJ * w)
    H = _trapz(h_line, s) + mt * np.cross(r[:, -1], Rq[:, -1]) + np.einsum("tij,tj->ti", R[:, -1], Jt * w[:, -1])
    F = np.array([res.pressure for res in states]) * p.chamber_area  # F_i = P_i A_i (eq. 5), per step
    Fp = np.stack([0 * F[:, 0], 0 * F[:, 0], F.sum(axis=1)], axis=1)
    Mp = F @ np.cross(p.chamber_positions, [0.0, 0.0, 1.0])
    load_f = -n[:, 0] + (rhoA * p.length + mt) * G + Fp
    load_m = -m[:, 0] + _trapz(rhoA * np.cross(r, G), s) + mt * np.cross(r[:, -1], G) + Mp
    dP, dH = _bdf_alpha_rate(P, dt, alpha), _bdf_alpha_rate(H, dt, alpha)
    k = slice(1, None)  # from the first step on (the reset state has the initial inputs' loads)
    e_f = np.linalg.norm(dP[k] - load_f[k], axis=1).max() / np.linalg.norm(dP[k], axis=1).max()
    e_m = np.linalg.norm(dH[k] - load_m[k], axis=1).max() / np.linalg.norm(dH[k], axis=1).max()
    return float(e_f), float(e_m)


def test_global_linear_momentum_balance():
    """d/dt of the total linear momentum equals the loads on the rod (momentum_balance), at N = 40.

    Catches the rho A (omega x q) term of n' (the rate of R q is R (omega x q + q_t)): measured on the abrupt
    3-D release 0.19 % with it, 1.05 % with it removed from _kernel_ode.h's rhs. The rest is the spatial error of
    the trapezoid integrals (0.53 % at N = 20, 0.12 % at N = 80).
    """
    arm, states = release_3d(40)
    e_f, _ = momentum_balance(arm, states)
    assert e_f < 0.005, e_f


def test_global_angular_momentum_balance():
    """d/dt of the total angular momentum about the base equals the moments of the loads (momentum_balance).

    The 3-D release over 50 ms (raised cosine; the abrupt one puts the product rule's time error of its
    first steps, 1.6 %, above the term's effect) at N = 40. Catches the gyroscopic term omega x rho J omega
    of m' (nonzero with torsion, J33 != J22): measured 0.089 % with it, 0.223 % with it removed from
    _kernel_ode.h's rhs; without rho A (omega x q) in n' 11 %, with the printed omega' sign 9.5 %.
    """
    arm, states = release_3d(40, ramp=0.05)
    _, e_m = momentum_balance(arm, states)
    assert e_m < 0.0015, e_m

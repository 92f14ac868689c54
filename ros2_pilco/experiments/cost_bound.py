"""Lowest total cost any controller can reach on a linear plant: a reference for Chapter 4.

For a linear plant ``x_dot = A x + B u`` (such as the second-order system, Eq. (4-3)) the
zero-order-hold step is exact, ``x_{t+1} = Ad x_t + Bd u_t``, so the open-loop problem

    min over u_1..u_H in [-u_max, u_max]  of  sum_{t=1..H} c(x_t),  x_0 = mu_0,

(deterministic, the scenario's saturating cost, Eq. (3-70)) can be solved directly. No
policy learned from x_0 ~ N(mu_0, Sigma_0) does much better on average, so a reported
total cost well below this value was measured with a different cost. Non-linear plants
return ``None``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.optimize import minimize

from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.learning.session import cost_spec
from ros2_pilco.core.sim.plants import Plant, plant_from_settings


def linear_dynamics(plant: Plant, d: int, f: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """(A [D, D], B [D, F]) if the plant's derivatives are linear in (x, u) with no constant term, else None."""
    zero = np.asarray(plant.derivatives(0.0, np.zeros(d), np.zeros(f)), dtype=float)
    if not np.allclose(zero, 0.0):
        return None
    A = np.column_stack([plant.derivatives(0.0, e, np.zeros(f)) for e in np.eye(d)])
    B = np.column_stack([plant.derivatives(0.0, np.zeros(d), e) for e in np.eye(f)])
    for _ in range(5):  # linearity check at random points
        x, u = rng.normal(0, 3, d), rng.normal(0, 3, f)
        if not np.allclose(plant.derivatives(0.0, x, u), A @ x + B @ u, rtol=1e-9, atol=1e-9):
            return None
    return A, B


def open_loop_optimum(scn: Scenario, *, restarts: int = 20, seed: int = 0) -> tuple[float, np.ndarray] | None:
    """(lowest total cost (t = 1..H) from x_0 = mu_0, its inputs [H, F]) over bounded
    open-loop inputs, best of ``restarts`` L-BFGS-B runs; None for a non-linear plant."""
    rng = np.random.default_rng(seed)
    d, f = scn.state_dim, scn.control_dim
    if scn.plant.external:
        return None
    p = scn.plant
    ab = linear_dynamics(plant_from_settings(p.model, dict(p.params), p.state_names, f, p.name), d, f, rng)
    if ab is None:
        return None
    A, B = ab
    m = expm(np.block([[A, B], [np.zeros((f, d + f))]]) * scn.dt)  # exact zero-order hold
    ad, bd = m[:d, :d], m[:d, d:]
    spec, h, u_max = cost_spec(scn), scn.horizon, float(scn.controller.u_max)
    if spec.angle_idx:
        return None
    w, target = spec.inv_t, spec.target
    x0 = np.asarray(scn.initial_state.mu0, dtype=float)

    def total_and_grad(u: np.ndarray) -> tuple[float, np.ndarray]:
        us, xs, x = u.reshape(h, f), [], x0
        for ut in us:
            x = ad @ x + bd @ ut
            xs.append(x)
        dev = np.array(xs) - target
        e = np.exp(-0.5 * np.einsum("ti,ij,tj->t", dev, w, dev))
        g = e[:, None] * dev @ w  # dc_t / dx_t, Eq. (3-70)
        lam, grad = np.zeros(d), np.zeros((h, f))
        for t in range(h - 1, -1, -1):  # adjoint: lam_t = g_t + Ad^T lam_{t+1}; dJ/du_t = Bd^T lam_t
            lam = g[t] + ad.T @ lam
            grad[t] = bd.T @ lam
        return float(np.sum(1.0 - e)), grad.ravel()

    best: tuple[float, np.ndarray] = (np.inf, np.zeros((h, f)))
    for _ in range(restarts):
        u0 = np.clip(rng.normal(0.0, u_max / 2, h * f), -u_max, u_max)
        res = minimize(total_and_grad, u0, jac=True, method="L-BFGS-B", bounds=[(-u_max, u_max)] * (h * f))
        if float(res.fun) < best[0]:
            best = (float(res.fun), np.asarray(res.x).reshape(h, f))
    return best

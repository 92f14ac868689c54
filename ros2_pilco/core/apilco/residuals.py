"""One-step GP residuals on MEASURED data for the A-PILCO tracker (Eqs. (7-1)-(7-3)).

The GP model predicts the state increment, so the one-step prediction of the next
measurement is ``y_hat_{t+1} = y_t + mu_Delta(y_t, u_t)`` (Eqs. (7-1), (7-2)) and the
residual is ``r_{t+1} = y_{t+1} - y_hat_{t+1}`` (Eq. (7-3)).

Modelling detail. The thesis code (appendix B-2, line 71) predicts from the simulator's
TRUE state, so there ``r = eps_{t+1}`` exactly when the model is right. A real robot only
has measurements ``y_t = x_t + eps_t``; predicting from ``y_t`` and linearising the GP mean
around it gives

    r_{t+1} ~= eps_{t+1} - (I + J) eps_t,   J = d mu_Delta / d x  at (y_t, u_t)  [D, D],

so for iid noise of std sigma on every state, var(r_d) = sigma^2 * g_d with the *gain*

    g_d = 1 + sum_k (I + J)_{dk}^2.

Feeding ``r / sqrt(g)`` to the variance tracker makes its windowed variance estimate
sigma^2 again, as Eqs. (7-4)/(7-5) assume. Two caveats: successive normalised residuals are
correlated (both contain eps_{t+1}), which leaves the mean of the window variance unbiased
to O(1/N) but widens its spread beyond chi^2_{N-1}; and g assumes the same sigma on all
states. ``J`` is the analytic Jacobian of the SE-kernel GP mean through the sin/cos input
features (NumPy only: this runs in the monitor node, which must not import JAX).
"""

from __future__ import annotations

import numpy as np

from ros2_pilco.core.gp.model import GPPosterior, check_posterior, se_kernel
from ros2_pilco.core.prediction.features import StateLayout


def mean_and_input_jacobian(post: GPPosterior, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GP posterior mean and its gradient w.r.t. the test input (Eq. (2-32)).

    z: [N, Din] -> (mean [N, E], dmean/dz [N, E, Din]). For the SE kernel
    d k_a(X_i, z)/dz = k_a(X_i, z) Lambda_a^-1 (X_i - z).
    """
    _, _, d_in = check_posterior(post, need_iK=False)
    z = np.asarray(z, dtype=float)
    if z.ndim != 2 or z.shape[1] != d_in:
        raise ValueError(f"test inputs must be [N, {d_in}], got shape {z.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("test inputs contain NaN or inf")
    X, beta = np.asarray(post.X, float), np.asarray(post.beta, float)
    k = se_kernel(X, z, np.asarray(post.log_ell, float), np.asarray(post.log_sf, float))  # [E, n, N]
    w = beta[:, :, None] * k  # [E, n, N]
    mean = np.einsum("enm->me", w)
    s1 = np.einsum("enm,nj->mej", w, X)  # sum_i w_i X_i
    inv_l2 = np.exp(-2.0 * np.asarray(post.log_ell, float))  # [E, Din]
    grad = (s1 - mean[:, :, None] * z[:, None, :]) * inv_l2[None]
    return mean, grad


def feature_jacobian(layout: StateLayout, x: np.ndarray) -> np.ndarray:
    """d features(x) / dx for x [N, D] -> [N, D + K, D] (sin' = cos, cos' = -sin; Eq. (4-11))."""
    x = np.asarray(x, dtype=float)
    n, d = x.shape
    keep = [i for i in range(d) if i not in layout.angle_idx]
    jac = np.zeros((n, layout.feature_dim, d))
    for r, i in enumerate(keep):
        jac[:, r, i] = 1.0
    for j, a in enumerate(layout.angle_idx):
        jac[:, len(keep) + 2 * j, a] = np.cos(x[:, a])
        jac[:, len(keep) + 2 * j + 1, a] = -np.sin(x[:, a])
    return jac


def increment_jacobian(post: GPPosterior, layout: StateLayout, y: np.ndarray,
                       u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mu_Delta [N, E], J = d mu_Delta / d y [N, E, D]) at measured states y [N, D], actions u [N, F]."""
    z = layout.gp_inputs(y, u)
    mean, grad = mean_and_input_jacobian(post, z)
    jac = np.einsum("nef,nfd->ned", grad[:, :, : layout.feature_dim], feature_jacobian(layout, y))
    return mean, jac


def one_step(post: GPPosterior, layout: StateLayout, y_prev: np.ndarray, u: np.ndarray,
             y_next: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-step prediction, residual and noise gain of measured transitions.

    y_prev [D], u [F], y_next [D] (or batches [N, D], [N, F], [N, D]) ->
    (prediction y_prev + mu_Delta (Eqs. (7-1), (7-2)), residual y_next - prediction
    (Eq. (7-3)), gain g [D] with var(residual_d) ~= sigma^2 g_d under iid noise).
    """
    single = np.ndim(y_prev) == 1
    yp = np.atleast_2d(np.asarray(y_prev, dtype=float))
    yn = np.atleast_2d(np.asarray(y_next, dtype=float))
    uu = np.atleast_2d(np.asarray(u, dtype=float))
    d = layout.state_dim
    if yp.shape != yn.shape or yp.ndim != 2 or yp.shape[1] != d or uu.shape[0] != yp.shape[0]:
        raise ValueError(f"y_prev, y_next must be [N, {d}] and u [N, F]; got {np.shape(y_prev)}, "
                         f"{np.shape(y_next)}, {np.shape(u)}")
    if not (np.all(np.isfinite(yp)) and np.all(np.isfinite(yn))):
        raise ValueError("measurements contain NaN or inf")
    e = np.shape(post.beta)[0]
    if e != d:
        raise ValueError(f"model predicts {e} increments for a {d}-dimensional state")
    mu, jac = increment_jacobian(post, layout, yp, uu)
    prediction = yp + mu  # Eqs. (7-1), (7-2)
    residual = yn - prediction  # Eq. (7-3)
    a = np.eye(d)[None] + jac
    gain = 1.0 + np.sum(a * a, axis=-1)
    if single:
        return prediction[0], residual[0], gain[0]
    return prediction, residual, gain


def normalised(residual: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """residual / sqrt(gain): has variance sigma^2 per state under iid noise of std sigma."""
    return np.asarray(residual, dtype=float) / np.sqrt(np.asarray(gain, dtype=float))

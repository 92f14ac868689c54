"""GP hyper-parameter training by evidence maximisation (thesis 2-2-3, Algorithm 3.1, 5-1).

Imported only by the learner (it imports JAX for the differentiable
:func:`nlml`; the training itself is NumPy/SciPy).  The objective per output ``a`` is
the negative log marginal likelihood, Eq. (2-25),

    nlml_a = 1/2 y_a^T K_a^-1 y_a + 1/2 log|K_a| + n/2 log(2 pi),

plus a *hyper-parameter penalty* (the idea of the MATLAB toolbox's
``hypCurb``) that is ~0 inside a sane box and grows like a 30th power
outside it::

    sum_d ((log ell_d - log std(x_d)) / log(LS_RATIO))^30
      + ((log sf - log sn) / log(SNR_MAX))^30

i.e. length-scales are kept within a factor ``LS_RATIO = 100`` of the input
spread and the signal-to-noise ratio below ``SNR_MAX = 500`` (which keeps
``K + sn^2 I`` well conditioned).  ``TRAIN_JITTER`` (1e-10 sf^2) is
negligible next to the smallest noise variance the penalty allows (sf^2/500^2).

The training objective and its gradient are computed by hand (NumPy/LAPACK,
:func:`_value_grad`, Eq. 2-27): one Cholesky and one explicit K^-1 per output,
about 2-2.5x cheaper than reverse-mode autodiff through the JAX Cholesky and
triangular solve (n = 300-1000).  The outputs are independent problems:
``batched=True`` runs one L-BFGS per output in lock step
(:mod:`ros2_pilco.core.gp.lbfgs_batched`, one evaluation call for all outputs per
round), ``batched=False`` runs SciPy's L-BFGS-B output by output (the
benchmark baseline).  From the same starts both normally reach the same
optimum (their line searches differ, so now and then a different local one).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg import blas, lapack
from scipy.optimize import minimize

from ros2_pilco.core.gp.lbfgs_batched import minimise_batched
from ros2_pilco.core.gp.model import GPHyper, check_hyper, se_kernel, validate_data

log = logging.getLogger(__name__)

LS_RATIO = 100.0  # length-scale within [std/100, std*100] of the inputs
SNR_MAX = 500.0  # maximal sf / sn
PENALTY_POWER = 30
LOG_BOUND = 25.0  # absolute bound on every log hyper-parameter (overflow guard)
TRAIN_JITTER = 1e-10  # relative diagonal jitter in the training objective (see _nlml_single)
_BAD_VALUE = 1e20  # objective returned where the Cholesky fails (NaN)


def _nlml_single(theta: jax.Array, X: jax.Array, y: jax.Array, jitter: float = 0.0) -> jax.Array:
    """Eq. (2-25) for one output; theta = [log_ell (D), log_sf, log_sn].

    ``jitter`` (relative to sf^2) is added to the diagonal; the training
    objective uses ``TRAIN_JITTER`` so that the Cholesky never fails during a
    line search, the public :func:`nlml` uses none.
    """
    d, n = X.shape[1], X.shape[0]
    log_ell, log_sf, log_sn = theta[:d], theta[d], theta[d + 1]
    noise = jnp.exp(2.0 * log_sn) + jitter * jnp.exp(2.0 * log_sf)
    K = se_kernel(X, X, log_ell, log_sf) + noise * jnp.eye(n)  # Eq. (2-18)
    L = jnp.linalg.cholesky(K)
    alpha = jax.scipy.linalg.solve_triangular(L, y, lower=True)
    return 0.5 * alpha @ alpha + jnp.sum(jnp.log(jnp.diag(L))) + 0.5 * n * jnp.log(2.0 * jnp.pi)


def _penalty_single(theta: Any, log_std_x: Any) -> Any:
    """hypCurb-style penalty on length-scales and signal-to-noise ratio (module docstring).

    theta: [..., D+2] (NumPy or JAX), log_std_x: [D] -> [...].
    """
    d = np.shape(log_std_x)[0]
    p = PENALTY_POWER
    ls = (((theta[..., :d] - log_std_x) / np.log(LS_RATIO)) ** p).sum(axis=-1)
    snr = ((theta[..., d] - theta[..., d + 1]) / np.log(SNR_MAX)) ** p
    return ls + snr


def _penalty_grad(theta: np.ndarray, log_std_x: np.ndarray) -> np.ndarray:
    """Gradient of :func:`_penalty_single`; theta: [k, D+2] -> [k, D+2]."""
    d = np.shape(log_std_x)[0]
    p = PENALTY_POWER
    c_ls, c_snr = np.log(LS_RATIO), np.log(SNR_MAX)
    g_ls = p / c_ls * ((theta[:, :d] - log_std_x) / c_ls) ** (p - 1)
    g_snr = p / c_snr * ((theta[:, d] - theta[:, d + 1]) / c_snr) ** (p - 1)
    return np.concatenate([g_ls, g_snr[:, None], -g_snr[:, None]], axis=1)


def _nlml_value_grad(theta: np.ndarray, X: np.ndarray, y: np.ndarray, jitter: float,
                     with_grad: bool = True) -> tuple[float, np.ndarray | None]:
    """Eq. (2-25) and its gradient, Eq. (2-27), for one output (NumPy/LAPACK).

    theta: [D+2], X: [n, D], y: [n] -> (nlml, grad [D+2] or None); NaN if the Cholesky fails.
    With W = K^-1 - alpha alpha^T, alpha = K^-1 y: dnlml/dtheta_j = 1/2 tr(W dK/dtheta_j), and
    for the SE kernel (Eq. 2-18) dK/dlog ell_d = Kf * (x_d - x_d')^2 / ell_d^2,
    dK/dlog sf = 2 Kf + 2 jitter sf^2 I, dK/dlog sn = 2 sn^2 I.
    """
    n, d = X.shape
    log_ell, log_sf, log_sn = theta[:d], theta[d], theta[d + 1]
    sf2, sn2 = np.exp(2.0 * log_sf), np.exp(2.0 * log_sn)
    Kf = se_kernel(X, X, log_ell, log_sf)  # [n, n], Eq. (2-18)
    K = Kf.copy()
    K.flat[:: n + 1] += sn2 + jitter * sf2  # + noise on the diagonal (Eq. 2-24)
    L, info = lapack.dpotrf(K.T, lower=1, clean=1, overwrite_a=1)  # K.T: Fortran order, no copy
    if info != 0:
        return np.nan, np.full(d + 2, np.nan)
    alpha, _ = lapack.dpotrs(L, y, lower=1)
    value = 0.5 * y @ alpha + np.sum(np.log(np.diag(L))) + 0.5 * n * np.log(2.0 * np.pi)  # Eq. (2-25)
    if not with_grad:
        return float(value), None
    # lower triangle of K^-1 = L^-T L^-1 (upper is 0) from two Level-3 BLAS calls.  Not dpotri:
    # OpenBLAS's threaded dpotri is 10-100x slower and erratic when the cores are oversubscribed.
    Linv, info = lapack.dtrtrs(L, np.eye(n, order="F"), lower=1)
    if info != 0:
        return np.nan, np.full(d + 2, np.nan)
    C = np.tril(blas.dsyrk(1.0, Linv, trans=1, lower=1))
    a = (X - X.mean(axis=0)) * np.exp(-log_ell)  # [n, D]
    # M = W * Kf (elementwise) is never formed: with B = tril(K^-1) * Kf, K^-1 * Kf = B + B^T - diag(B),
    # and (alpha alpha^T * Kf) v = alpha * (Kf (alpha * v)).  Row sums r and products M a:
    B = C * Kf
    b_diag = np.diag(B)
    kf_alpha = Kf @ np.column_stack([alpha, alpha[:, None] * a])  # [n, 1+D]
    r = B.sum(axis=1) + B.sum(axis=0) - b_diag - alpha * kf_alpha[:, 0]
    Ma = B @ a + B.T @ a - b_diag[:, None] * a - alpha[:, None] * kf_alpha[:, 1:]
    # 1/2 sum_ij M_ij (a_id - a_jd)^2 = sum_i r_i a_id^2 - a_d^T M a_d   (M symmetric)
    g_ell = r @ (a * a) - np.sum(a * Ma, axis=0)
    tr_w = np.sum(np.diag(C)) - alpha @ alpha
    return float(value), np.concatenate([g_ell, [r.sum() + jitter * sf2 * tr_w, sn2 * tr_w]])


def _value_grad(theta: np.ndarray, X: np.ndarray, Y: np.ndarray, log_std_x: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Penalised training objective of k outputs and its gradient (NumPy).

    theta: [k, D+2], X: [n, D], Y: [n, k], log_std_x: [D] -> (values [k], grads [k, D+2]),
    NaN for an output whose Cholesky fails.  The training objective adds ``TRAIN_JITTER``.
    """
    vals, grads = np.empty(theta.shape[0]), np.empty(theta.shape)
    for j in range(theta.shape[0]):
        vals[j], grads[j] = _nlml_value_grad(theta[j], X, Y[:, j], TRAIN_JITTER)
    return vals + _penalty_single(theta, log_std_x), grads + _penalty_grad(theta, log_std_x)


def _objective_single(theta: jax.Array, X: jax.Array, y: jax.Array, log_std_x: jax.Array) -> jax.Array:
    return _nlml_single(theta, X, y, TRAIN_JITTER) + _penalty_single(theta, log_std_x)


# JAX autodiff of the same objective for all outputs (vmap over theta_a, y_a): the reference
# the analytic gradient is tested against; training uses :func:`_value_grad`.
_vg_batched = jax.jit(jax.vmap(jax.value_and_grad(_objective_single), in_axes=(0, None, 1, None)))


@jax.jit
def _nlml_all(theta: jax.Array, X: jax.Array, Y: jax.Array) -> jax.Array:
    return jax.vmap(_nlml_single, in_axes=(0, None, 1))(theta, X, Y)


def _to_theta(hyp: GPHyper) -> np.ndarray:
    """GPHyper -> [E, D+2] rows ``[log_ell, log_sf, log_sn]``."""
    return np.column_stack([np.asarray(hyp.log_ell), np.asarray(hyp.log_sf), np.asarray(hyp.log_sn)])


def _from_theta(theta: np.ndarray) -> GPHyper:
    d = theta.shape[1] - 2
    return GPHyper(theta[:, :d].copy(), theta[:, d].copy(), theta[:, d + 1].copy())


def nlml(hyp: GPHyper, X: Any, Y: Any) -> jax.Array:
    """Negative log marginal likelihood, Eq. (2-25), of every output -> [E] (no penalty).

    Differentiable with JAX w.r.t. the hyper-parameters (and the data).
    """
    theta = jnp.concatenate([jnp.asarray(hyp.log_ell), jnp.asarray(hyp.log_sf)[:, None],
                             jnp.asarray(hyp.log_sn)[:, None]], axis=1)
    return _nlml_all(theta, jnp.asarray(X), jnp.asarray(Y))


def penalty(hyp: GPHyper, X: Any) -> np.ndarray:
    """The length-scale / SNR penalty of every output -> [E] (NumPy)."""
    return _penalty_single(_to_theta(hyp), _log_std(np.asarray(X, dtype=float)))


def _log_std(a: np.ndarray) -> np.ndarray:
    sd = np.std(a, axis=0)
    return np.log(np.where(sd > 0, sd, 1.0))


def init_hyper(X: Any, Y: Any) -> GPHyper:
    """Data-based start (Algorithm 3.1): ell = std(X_d), sf = std(y_a), sn = sf / 10."""
    X, Y = validate_data(X, Y)
    e = Y.shape[1]
    log_sf = _log_std(Y)
    return GPHyper(np.tile(_log_std(X), (e, 1)), log_sf, log_sf - np.log(10.0))


def _minimise(fun_vg, x0: np.ndarray, max_iter: int) -> tuple[np.ndarray, int, bool]:
    """SciPy L-BFGS-B for one output; a failed Cholesky (NaN) becomes a huge value."""

    def f(x: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = fun_vg(x)
        v, g = float(v), np.asarray(g, dtype=float)
        if not np.isfinite(v) or not np.all(np.isfinite(g)):
            return _BAD_VALUE, np.zeros_like(x)
        return v, g

    bounds = [(-LOG_BOUND, LOG_BOUND)] * x0.size
    res = minimize(f, np.clip(x0, -LOG_BOUND, LOG_BOUND), jac=True, method="L-BFGS-B",
                   bounds=bounds, options={"maxiter": max_iter, "ftol": 1e-12, "gtol": 1e-7})
    return res.x, int(res.nit), bool(res.success)


def _run(th0: np.ndarray, X: np.ndarray, Y: np.ndarray, lsx: np.ndarray, max_iter: int,
         batched: bool) -> tuple[np.ndarray, list[int], list[bool]]:
    """One training run from ``th0`` [E, P]: (theta [E, P], iterations, converged) per output."""
    if batched:  # one L-BFGS per output, in lock step
        res = minimise_batched(lambda th, idx: _value_grad(th, X, Y[:, idx], lsx), th0,
                               bounds=(-LOG_BOUND, LOG_BOUND), max_iter=max_iter, gtol=1e-7, ftol=1e-12)
        return res.x, list(res.iterations), list(res.converged)
    rows, its, oks = [], [], []
    for a in range(Y.shape[1]):

        def vg_a(x: np.ndarray, a: int = a) -> tuple[Any, Any]:
            vals, grads = _value_grad(x[None], X, Y[:, a : a + 1], lsx)
            return vals[0], grads[0]

        xa, nit, ok = _minimise(vg_a, th0[a], max_iter)
        rows.append(xa)
        its.append(nit)
        oks.append(ok)
    return np.stack(rows), its, oks


def train_gp(
    X: Any,
    Y: Any,
    *,
    rng: np.random.Generator,
    restarts: int = 2,
    max_iter: int = 300,
    batched: bool = True,
    init: GPHyper | None = None,
    restart_scale: float = 1.0,
) -> tuple[GPHyper, dict[str, Any]]:
    """Train E independent SE-ARD GPs by penalised evidence maximisation.

    X: [n, Din], Y: [n, E].  Run 0 starts from ``init`` (warm start) or the
    data-based :func:`init_hyper`; with a warm start, run 1 starts from the data
    init; further runs (``restarts`` extra runs in total) perturb the data init
    by ``N(0, restart_scale^2)`` in log space.  For every output the run with
    the lowest penalised NLML is kept.  ``batched=True`` runs one L-BFGS per
    output in lock step (:func:`~ros2_pilco.core.gp.lbfgs_batched.minimise_batched`),
    ``batched=False`` SciPy's L-BFGS-B output by output (the benchmark baseline);
    both use the same objective and stopping tolerances.

    Returns ``(hyp, info)``; info has ``objective`` [E] (penalised NLML of the
    kept result), ``nlml`` [E], ``runs`` [R, E] (every run's objective),
    ``iterations`` [E], ``converged`` [E] (of the kept run) and ``seconds``.
    """
    X, Y = validate_data(X, Y)
    n, d = X.shape
    e = Y.shape[1]
    if restarts < 0 or max_iter < 1:
        raise ValueError(f"need restarts >= 0 and max_iter >= 1, got {restarts}, {max_iter}")
    t0 = time.perf_counter()
    data_theta = _to_theta(init_hyper(X, Y))
    starts = []
    if init is not None:
        check_hyper(init, d)
        if np.shape(init.log_sf) != (e,):
            raise ValueError(f"warm-start hyper-parameters have {np.shape(init.log_sf)[0]} outputs, data {e}")
        starts.append(_to_theta(init))
    starts.append(data_theta)
    while len(starts) < restarts + 1:
        starts.append(data_theta + restart_scale * rng.standard_normal(data_theta.shape))
    starts = starts[: restarts + 1]

    lsx = _log_std(X)
    results, objectives, iters, conv = [], [], [], []
    for th0 in starts:
        th, its, oks = _run(th0, X, Y, lsx, max_iter, batched)
        vals, _ = _value_grad(th, X, Y, lsx)
        vals = np.where(np.isfinite(vals), vals, np.inf)
        results.append(th)
        objectives.append(vals)
        iters.append(its)
        conv.append(oks)

    runs = np.stack(objectives)  # [R, E]
    best = np.argmin(runs, axis=0)  # keep the best run per output
    theta = np.stack([results[r][a] for a, r in enumerate(best)])
    if not np.all(np.isfinite(runs[best, np.arange(e)])):
        raise ValueError("GP training failed for every start (non-finite objective)")
    hyp = _from_theta(theta)
    info = {
        "objective": runs[best, np.arange(e)],
        "nlml": np.array([_nlml_value_grad(theta[a], X, Y[:, a], 0.0, with_grad=False)[0] for a in range(e)]),
        "runs": runs,
        "best_run": best,
        "iterations": np.array([iters[r][a] for a, r in enumerate(best)]),
        "converged": np.array([conv[r][a] for a, r in enumerate(best)]),
        "seconds": time.perf_counter() - t0,
    }
    log.info("trained %d GPs on n=%d points in %.2f s (nlml %s)", e, n, info["seconds"], info["nlml"])
    return hyp, info

"""GP hyper-parameter training by evidence maximisation (thesis 2-2-3, Algorithm 3.1, 5-1).

JAX module, imported only by the learner.  The objective per output ``a`` is
the negative log marginal likelihood, Eq. (2-25),

    nlml_a = 1/2 y_a^T K_a^-1 y_a + 1/2 log|K_a| + n/2 log(2 pi),

plus a *hyper-parameter penalty* (the idea of the MATLAB toolbox's
``hypCurb``) that is ~0 inside a sane box and grows like a 30th power
outside it::

    sum_d ((log ell_d - log std(x_d)) / log(LS_RATIO))^30
      + ((log sf - log sn) / log(SNR_MAX))^30

i.e. length-scales are kept within a factor ``LS_RATIO = 100`` of the input
spread and the signal-to-noise ratio below ``SNR_MAX = 500`` (which keeps
``K + sn^2 I`` well conditioned).  All E outputs are evaluated in one jitted,
vmapped function (``batched=True``); the objective is a sum of independent
per-output terms, so it has the same optima as training the outputs one at a
time (``batched=False``, kept for benchmarking), and from the same starts both
modes normally reach the same one.  ``TRAIN_JITTER`` (1e-10 sf^2) is
negligible next to the smallest noise variance the penalty allows (sf^2/500^2).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from ros2_pilco.core.gp import GPHyper, check_hyper, se_kernel, validate_data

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


def _objective_single(theta: jax.Array, X: jax.Array, y: jax.Array, log_std_x: jax.Array) -> jax.Array:
    return _nlml_single(theta, X, y, TRAIN_JITTER) + _penalty_single(theta, log_std_x)


_vg_single = jax.jit(jax.value_and_grad(_objective_single))
# All outputs in one call: vmap over (theta_a, y_a); per-output values are kept.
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
    """L-BFGS-B with JAX gradients; a failed Cholesky (NaN) becomes a huge value."""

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
    the lowest penalised NLML is kept.  ``batched=False`` optimises each output
    separately (same optimum, used for benchmarking).

    Returns ``(hyp, info)``; info has ``objective`` [E] (penalised NLML of the
    kept result), ``nlml`` [E], ``runs`` [R, E] (every run's objective),
    ``iterations``, ``converged`` and ``seconds``.
    """
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError("GP training needs float64: call backend.enable_jax_x64() first")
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

    Xj, Yj = jnp.asarray(X), jnp.asarray(Y)
    lsx = jnp.asarray(_log_std(X))
    results, objectives, iters, conv = [], [], [], []
    for th0 in starts:
        if batched:

            def vg(x: np.ndarray) -> tuple[Any, Any]:
                vals, grads = _vg_batched(jnp.asarray(x.reshape(e, d + 2)), Xj, Yj, lsx)
                return np.sum(np.asarray(vals)), np.asarray(grads).ravel()

            x, nit, ok = _minimise(vg, th0.ravel(), max_iter)
            th = x.reshape(e, d + 2)
            its, oks = [nit] * e, [ok] * e
        else:
            rows, its, oks = [], [], []
            for a in range(e):
                ya = Yj[:, a]

                def vg_a(x: np.ndarray, ya: Any = ya) -> tuple[Any, Any]:
                    return _vg_single(jnp.asarray(x), Xj, ya, lsx)

                xa, nit, ok = _minimise(vg_a, th0[a], max_iter)
                rows.append(xa)
                its.append(nit)
                oks.append(ok)
            th = np.stack(rows)
        vals, _ = _vg_batched(jnp.asarray(th), Xj, Yj, lsx)
        vals = np.asarray(vals)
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
        "nlml": np.asarray(nlml(hyp, X, Y)),
        "runs": runs,
        "best_run": best,
        "iterations": np.array([iters[r][a] for a, r in enumerate(best)]),
        "converged": np.array([conv[r][a] for a, r in enumerate(best)]),
        "seconds": time.perf_counter() - t0,
    }
    log.info("trained %d GPs on n=%d points in %.2f s (nlml %s)", e, n, info["seconds"], info["nlml"])
    return hyp, info

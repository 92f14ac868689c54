"""FITC sparse GP (thesis section 3-5-3; Snelson & Ghahramani 2006).

With more than ``max_points`` (default 300, section 5-1) training pairs the
rollout uses M pseudo-inputs ``Z``: [M, Din] and the hyper-parameters of the
full GP.  The FITC prior is ``y ~ N(0, Q_nn + Lam)`` with
``Q_nn = K_nm K_mm^-1 K_mn`` and ``Lam = diag(K_nn - Q_nn) + sn^2 I``.  Its
predictive distribution at a test point ``x`` with ``k = k(Z, x)`` is

    mean = k^T beta,              beta = B^-1 K_mn Lam^-1 y,
    var  = sf^2 - k^T iK k,       iK   = K_mm^-1 - B^-1,
    B    = K_mm + K_mn Lam^-1 K_nm,

which has exactly the form of the full GP, so the returned
:class:`GPPosterior` (``X = Z``) plugs into the same prediction and moment
matching code at cost O(M^2) instead of O(n^2).

Instead of the thesis' greedy swap of data points, the pseudo-inputs are
(optionally) optimised by maximising the FITC marginal likelihood with
L-BFGS-B and JAX gradients (JAX is imported only inside those functions).
"""

from __future__ import annotations

import functools
import logging
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

from ros2_pilco.core.gp.model import (
    GPHyper,
    GPPosterior,
    check_finite,
    check_hyper,
    jitter_cholesky,
    posterior,
    se_kernel,
    validate_data,
)

log = logging.getLogger(__name__)

DEFAULT_MAX_POINTS = 300
#: Relative jitter added to K_mm (the MATLAB toolbox uses a ridge of 1e-6).
DEFAULT_JITTER = 1e-6


def _check_pseudo(Z: Any, d: int) -> np.ndarray:
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 2 or Z.shape[1] != d or Z.shape[0] == 0:
        raise ValueError(f"pseudo-inputs must be a non-empty [M, {d}] array, got {Z.shape}")
    check_finite("pseudo-inputs Z", Z)
    return Z


def fitc_posterior(X: Any, Y: Any, hyp: GPHyper, Z: Any, *, jitter: float = DEFAULT_JITTER) -> GPPosterior:
    """FITC posterior on pseudo-inputs Z: [M, Din] for data X: [n, Din], Y: [n, E] (NumPy)."""
    X, Y = validate_data(X, Y)
    e, d = check_hyper(hyp, X.shape[1])
    Z = _check_pseudo(Z, d)
    if Y.shape[1] != e:
        raise ValueError(f"Y has {Y.shape[1]} outputs but the hyper-parameters have {e}")
    log_ell, log_sf, log_sn = (np.asarray(h, dtype=float) for h in hyp)
    Kmm = se_kernel(Z, Z, log_ell, log_sf)  # [E, M, M]
    Kmn = se_kernel(Z, X, log_ell, log_sf)  # [E, M, n]
    M = Z.shape[0]
    betas, iKs = [], []
    for a in range(e):
        L, _ = jitter_cholesky(Kmm[a], jitter_start=jitter, name=f"K_mm[{a}]")
        V = solve_triangular(L, Kmn[a], lower=True)  # [M, n], Q_nn = V^T V
        lam = np.exp(2 * log_sf[a]) - np.sum(V * V, axis=0)
        lam = np.maximum(lam, 0.0) + np.exp(2 * log_sn[a])  # diag(K_nn - Q_nn) + sn^2
        A = np.eye(M) + (V / lam) @ V.T  # B = L A L^T
        LA, _ = jitter_cholesky(A, name=f"FITC A[{a}]")
        Li = solve_triangular(L, np.eye(M), lower=True)  # L^-1
        W = solve_triangular(LA, Li, lower=True)  # LA^-1 L^-1, so B^-1 = W^T W
        c = solve_triangular(LA, V @ (Y[:, a] / lam), lower=True)
        betas.append(solve_triangular(L.T, solve_triangular(LA.T, c, lower=False), lower=False))
        iKs.append(Li.T @ Li - W.T @ W)  # K_mm^-1 - B^-1
    return GPPosterior(Z, np.stack(betas), np.stack(iKs), log_ell, log_sf, log_sn)


def _fitc_nlml_single(Z, X, y, log_ell, log_sf, log_sn, jitter):  # JAX, traced
    import jax
    import jax.numpy as jnp

    M, n = Z.shape[0], X.shape[0]
    sf2 = jnp.exp(2 * log_sf)
    Kmm = se_kernel(Z, Z, log_ell, log_sf) + jitter * sf2 * jnp.eye(M)
    Kmn = se_kernel(Z, X, log_ell, log_sf)
    L = jnp.linalg.cholesky(Kmm)
    V = jax.scipy.linalg.solve_triangular(L, Kmn, lower=True)
    lam = jnp.maximum(sf2 - jnp.sum(V * V, axis=0), 0.0) + jnp.exp(2 * log_sn)
    LA = jnp.linalg.cholesky(jnp.eye(M) + (V / lam) @ V.T)
    c = jax.scipy.linalg.solve_triangular(LA, V @ (y / lam), lower=True)
    quad = jnp.sum(y * y / lam) - c @ c  # y^T (Q_nn + Lam)^-1 y by Woodbury
    logdet = jnp.sum(jnp.log(lam)) + 2 * jnp.sum(jnp.log(jnp.diag(LA)))
    return 0.5 * quad + 0.5 * logdet + 0.5 * n * jnp.log(2 * jnp.pi)


@functools.lru_cache(maxsize=None)
def _jitted() -> tuple[Any, Any]:
    """Jitted FITC NLML [E] and value-and-gradient of its sum w.r.t. Z (built once)."""
    import jax
    import jax.numpy as jnp

    per_output = jax.vmap(_fitc_nlml_single, in_axes=(None, None, 1, 0, 0, 0, None))

    def total(Z, X, Y, log_ell, log_sf, log_sn, jitter):
        return jnp.sum(per_output(Z, X, Y, log_ell, log_sf, log_sn, jitter))

    return jax.jit(per_output), jax.jit(jax.value_and_grad(total))


def fitc_nlml(X: Any, Y: Any, hyp: GPHyper, Z: Any, *, jitter: float = DEFAULT_JITTER) -> Any:
    """FITC negative log marginal likelihood of every output -> [E] (JAX, differentiable)."""
    import jax.numpy as jnp

    per_output, _ = _jitted()
    return per_output(jnp.asarray(Z), jnp.asarray(X), jnp.asarray(Y), *(jnp.asarray(h) for h in hyp), jitter)


def optimise_pseudo_inputs(
    X: Any, Y: Any, hyp: GPHyper, Z0: Any, *, max_iter: int = 50, jitter: float = DEFAULT_JITTER
) -> tuple[np.ndarray, dict[str, Any]]:
    """Move the pseudo-inputs to minimise the summed FITC NLML (hypers fixed).

    Returns ``(Z [M, Din], info)`` with ``nlml_start`` and ``nlml_end`` (sums over outputs).
    """
    import jax
    import jax.numpy as jnp
    from scipy.optimize import minimize

    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError("pseudo-input optimisation needs float64: call backend.enable_jax_x64() first")
    X, Y = validate_data(X, Y)
    _, d = check_hyper(hyp, X.shape[1])
    Z0 = _check_pseudo(Z0, d)
    args = (jnp.asarray(X), jnp.asarray(Y), *(jnp.asarray(h) for h in hyp), jitter)
    _, vg = _jitted()

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = vg(jnp.asarray(z.reshape(Z0.shape)), *args)
        v, g = float(v), np.asarray(g).ravel()
        if not np.isfinite(v) or not np.all(np.isfinite(g)):
            return 1e20, np.zeros_like(z)
        return v, g

    start, _ = fun(Z0.ravel())
    res = minimize(fun, Z0.ravel(), jac=True, method="L-BFGS-B", options={"maxiter": max_iter})
    Z = res.x.reshape(Z0.shape)
    if not res.fun <= start:  # never return something worse than the start
        Z, res.fun = Z0, start
    log.info("FITC pseudo-inputs: nlml %.3f -> %.3f in %d iterations", start, res.fun, res.nit)
    return Z, {"nlml_start": start, "nlml_end": float(res.fun), "iterations": int(res.nit)}


def make_posterior(
    X: Any,
    Y: Any,
    hyp: GPHyper,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    rng: np.random.Generator,
    optimise: bool = False,
    max_iter: int = 50,
    jitter: float = DEFAULT_JITTER,
) -> GPPosterior:
    """Full GP for n <= max_points, else FITC on ``max_points`` pseudo-inputs.

    The pseudo-inputs start as a random subset of the data (drawn with ``rng``)
    and are moved by :func:`optimise_pseudo_inputs` if ``optimise`` (needs JAX).
    """
    X, Y = validate_data(X, Y)
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    n = X.shape[0]
    if n <= max_points:
        return posterior(X, Y, hyp)
    Z = X[np.sort(rng.choice(n, size=max_points, replace=False))]
    if optimise:
        Z, _ = optimise_pseudo_inputs(X, Y, hyp, Z, max_iter=max_iter, jitter=jitter)
    return fitc_posterior(X, Y, hyp, Z, jitter=jitter)

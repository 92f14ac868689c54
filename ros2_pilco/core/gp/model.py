"""Gaussian-process regression with the SE-ARD kernel (thesis chapter 2, section 3-2).

One GP per output dimension ``a = 1..E``, all sharing the training inputs
``X``: [n, Din] (Eq. 3-6).  The posterior is stored in the form the moment
matching of :mod:`ros2_pilco.core.gp.moments` needs:

* ``beta``: [E, n], ``beta_a = (K_a + sn_a^2 I)^-1 y_a`` (Eqs. 2-17, 3-11);
* ``iK``: [E, n, n] with latent predictive variance ``sf_a^2 - k^T iK_a k``
  (Eq. 2-35).  For the full GP ``iK_a = (K_a + sn_a^2 I)^-1``; the FITC sparse
  GP (:mod:`ros2_pilco.core.gp.sparse`) fills in its own ``beta``/``iK`` for
  pseudo-inputs, so the same prediction code serves both.

The kernel is written against ``xp`` (numpy or jax.numpy); :func:`posterior`
is NumPy-only (it needs concrete values for the jitter retry).  This module
never imports JAX, so the run-time monitor node can use :func:`predict`.
"""

from __future__ import annotations

import logging
from typing import Any, Mapping, NamedTuple

import numpy as np

from ros2_pilco.core.backend import is_jax_array, xp_of
from ros2_pilco.core.types import Array

log = logging.getLogger(__name__)

#: Smallest Cholesky pivot accepted, relative to the largest diagonal entry.
#: A smaller pivot means the matrix is numerically singular (cond >~ 1e12).
MIN_REL_PIVOT = 1e-12


class NumericalError(ValueError):
    """A kernel matrix could not be factorised even with the largest jitter."""


class GPHyper(NamedTuple):
    """Log hyper-parameters of E independent SE-ARD GPs (Eq. 2-18)."""

    log_ell: Array  # [E, Din] log characteristic length-scales
    log_sf: Array  # [E] log signal standard deviation
    log_sn: Array  # [E] log noise standard deviation


class GPPosterior(NamedTuple):
    """Everything needed to predict (deterministically or by moment matching).

    A NamedTuple, hence a JAX pytree.  ``X`` are the training inputs (full GP)
    or the pseudo-inputs (FITC).  ``iK`` may be ``None`` for models whose
    predictive variance is never needed (the RBF/GP controllers).
    """

    X: Array  # [n, Din]
    beta: Array  # [E, n]
    iK: Array | None  # [E, n, n]
    log_ell: Array  # [E, Din]
    log_sf: Array  # [E]
    log_sn: Array  # [E]


def posterior_from_arrays(arrays: Mapping[str, Any], with_iK: bool = True) -> GPPosterior:
    """The posterior stored as named arrays (a ``gp_model`` artefact, a GPModel message);
    ``with_iK`` False drops the inverse Gram matrices (models used for means only)."""
    iK = arrays.get("iK") if with_iK else None
    return GPPosterior(arrays["X"], arrays["beta"], iK, arrays["log_ell"], arrays["log_sf"], arrays["log_sn"])


# ----------------------------------------------------------------- validation
def check_finite(name: str, a: Array) -> None:
    """Raise ``ValueError`` if a concrete (non-traced) array holds NaN/inf."""
    if a is None or (is_jax_array(a) and type(a).__name__.endswith("Tracer")):
        return  # traced values are only known at run time
    if not bool(np.all(np.isfinite(np.asarray(a)))):
        raise ValueError(f"{name} contains NaN or inf")


def check_shape(name: str, a: Array, shape: tuple[int | None, ...]) -> None:
    """Raise ``ValueError`` unless ``a.shape`` matches ``shape`` (None = any)."""
    got = tuple(np.shape(a))
    if len(got) != len(shape) or any(s is not None and g != s for g, s in zip(got, shape)):
        raise ValueError(f"{name} has shape {got}, expected {shape}")


def check_hyper(hyp: GPHyper, n_in: int | None = None) -> tuple[int, int]:
    """Validate a :class:`GPHyper`; return ``(E, Din)``."""
    if np.ndim(hyp.log_ell) != 2:
        raise ValueError(f"log_ell must be [E, Din], got shape {np.shape(hyp.log_ell)}")
    e, d = np.shape(hyp.log_ell)
    if n_in is not None and d != n_in:
        raise ValueError(f"log_ell has {d} input dims, data has {n_in}")
    check_shape("log_sf", hyp.log_sf, (e,))
    check_shape("log_sn", hyp.log_sn, (e,))
    for name in ("log_ell", "log_sf", "log_sn"):
        check_finite(name, getattr(hyp, name))
    return e, d


def check_posterior(post: GPPosterior, need_iK: bool = True) -> tuple[int, int, int]:
    """Validate shapes (and finiteness of concrete arrays); return ``(E, n, Din)``."""
    if np.ndim(post.X) != 2:
        raise ValueError(f"posterior X must be [n, Din], got shape {np.shape(post.X)}")
    n, d = np.shape(post.X)
    if np.ndim(post.beta) != 2 or np.shape(post.beta)[1] != n:
        raise ValueError(f"beta has shape {np.shape(post.beta)}, expected [E, {n}]")
    e = np.shape(post.beta)[0]
    check_shape("log_ell", post.log_ell, (e, d))
    check_shape("log_sf", post.log_sf, (e,))
    check_shape("log_sn", post.log_sn, (e,))
    if need_iK:
        if post.iK is None:
            raise ValueError("posterior iK is None but the predictive variance is required")
        check_shape("iK", post.iK, (e, n, n))
    for name in ("X", "beta", "iK", "log_ell", "log_sf", "log_sn"):
        check_finite(name, getattr(post, name))
    return e, n, d


# --------------------------------------------------------------------- kernel
def se_kernel(X1: Array, X2: Array, log_ell: Array, log_sf: Array) -> Array:
    """SE-ARD covariance without noise, Eq. (2-18)/(3-6).

    X1: [n1, D], X2: [n2, D], log_ell: [..., D], log_sf: [...]
    -> [..., n1, n2] with ``sf^2 exp(-1/2 (x-x')^T Lambda^-1 (x-x'))``.
    The squared distance is expanded into matrix products (no [n1, n2, D] array).
    With ``X1 is X2`` the diagonal is exactly ``sf^2``.
    """
    xp = xp_of(X1, X2, log_ell, log_sf)
    centre = xp.mean(X1, axis=0)  # distances are shift-invariant; centring limits round-off
    il = xp.exp(-log_ell)[..., None, :]  # [..., 1, D]
    a = (X1 - centre) * il  # [..., n1, D]
    b = (X2 - centre) * il  # [..., n2, D]
    aa = xp.sum(a * a, axis=-1)[..., :, None]
    bb = xp.sum(b * b, axis=-1)[..., None, :]
    d2 = xp.maximum(aa + bb - 2.0 * (a @ xp.swapaxes(b, -1, -2)), 0.0)
    if X1 is X2:
        d2 = d2 * (1.0 - xp.eye(np.shape(X1)[0]))
    return xp.exp(2.0 * xp.asarray(log_sf)[..., None, None] - 0.5 * d2)


# ------------------------------------------------------------------ Cholesky
def jitter_cholesky(
    A: np.ndarray, *, jitter_start: float = 0.0, max_jitter: float = 1e-2, name: str = "K"
) -> tuple[np.ndarray, float]:
    """Cholesky factor of a symmetric PSD matrix, adding jitter until it works.

    Tries ``A + j * mean(diag A) * I`` for ``j = jitter_start`` and then
    ``1e-10, 1e-9, ...`` up to ``max_jitter`` (relative).  A factor is accepted
    only if every pivot exceeds ``MIN_REL_PIVOT * max(diag A)``.  Returns
    ``(L, absolute_jitter_used)``; raises :class:`NumericalError` otherwise.
    """
    A = 0.5 * (A + A.T)
    scale = float(np.mean(np.diag(A)))
    if not np.isfinite(scale) or scale <= 0.0:
        raise NumericalError(f"{name} has a non-positive or non-finite diagonal")
    ladder = [jitter_start] + [10.0**k for k in range(-10, 1) if jitter_start < 10.0**k <= max_jitter]
    eye = np.eye(A.shape[0])
    for rel in ladder:
        jit = rel * scale
        try:
            L = np.linalg.cholesky(A + jit * eye)
        except np.linalg.LinAlgError:
            continue
        if np.all(np.isfinite(L)) and np.min(np.diag(L)) ** 2 > MIN_REL_PIVOT * np.max(np.diag(A)):
            if rel > jitter_start:
                log.warning("%s needed jitter %.1e (relative) for its Cholesky factor", name, rel)
            return L, jit
    raise NumericalError(
        f"{name} ({A.shape[0]}x{A.shape[0]}) is not positive definite even with relative "
        f"jitter {max_jitter:g}; check for duplicated inputs or a vanishing noise level"
    )


def chol_inverse(L: np.ndarray) -> np.ndarray:
    """``(L L^T)^-1`` from a lower Cholesky factor (Eqs. 5-5, 5-6)."""
    from scipy.linalg import solve_triangular

    Li = solve_triangular(L, np.eye(L.shape[0]), lower=True)
    return Li.T @ Li


# ------------------------------------------------------------------ posterior
def validate_data(X: Array, Y: Array) -> tuple[np.ndarray, np.ndarray]:
    """Check training data X: [n, Din], Y: [n, E]; return float64 copies."""
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or X.shape[0] == 0:
        raise ValueError(f"training inputs X must be a non-empty [n, Din] array, got {X.shape}")
    if Y.ndim != 2 or Y.shape[0] != X.shape[0]:
        raise ValueError(f"training targets Y must be [n={X.shape[0]}, E], got {Y.shape}")
    check_finite("training inputs X", X)
    check_finite("training targets Y", Y)
    return X, Y


def posterior(
    X: Array, Y: Array, hyp: GPHyper, *, jitter_start: float = 0.0, max_jitter: float = 1e-2
) -> GPPosterior:
    """Full-GP posterior of E outputs, Eqs. (2-14)..(2-17), (3-11).

    X: [n, Din], Y: [n, E] -> GPPosterior with beta [E, n] and iK [E, n, n]
    (``iK_a = (K_a + sn_a^2 I)^-1``).  NumPy only; uses :func:`jitter_cholesky`.
    """
    X, Y = validate_data(X, Y)
    e, _ = check_hyper(hyp, X.shape[1])
    if Y.shape[1] != e:
        raise ValueError(f"Y has {Y.shape[1]} outputs but the hyper-parameters have {e}")
    log_ell, log_sf, log_sn = (np.asarray(h, dtype=float) for h in hyp)
    K = se_kernel(X, X, log_ell, log_sf)  # [E, n, n]
    n = X.shape[0]
    betas, iKs = [], []
    for a in range(e):
        Ka = K[a] + np.exp(2.0 * log_sn[a]) * np.eye(n)
        L, _ = jitter_cholesky(Ka, jitter_start=jitter_start, max_jitter=max_jitter, name=f"K[{a}]")
        iK = chol_inverse(L)
        iKs.append(iK)
        betas.append(iK @ Y[:, a])
    return GPPosterior(X, np.stack(betas), np.stack(iKs), log_ell, log_sf, log_sn)


def predict(post: GPPosterior, x: Array, *, include_noise: bool = False) -> tuple[Array, Array]:
    """Deterministic prediction, Eqs. (2-32) and (2-35).

    x: [Din] -> (mean [E], var [E]);  x: [N, Din] -> (mean [N, E], var [N, E]).
    ``var`` is the latent variance ``sf^2 - k^T iK k`` (clipped at 0), plus
    ``sn^2`` if ``include_noise``.
    """
    _, _, d = check_posterior(post)
    xp = xp_of(x, *post)
    single = np.ndim(x) == 1
    if np.ndim(x) not in (1, 2) or np.shape(x)[-1] != d:
        raise ValueError(f"test input must be [{d}] or [N, {d}], got shape {np.shape(x)}")
    check_finite("test input x", x)
    xs = xp.reshape(xp.asarray(x, dtype=float), (-1, d))
    k = se_kernel(post.X, xs, post.log_ell, post.log_sf)  # [E, n, N]
    mean = xp.einsum("en,enm->me", post.beta, k)  # Eq. (2-32)
    kik = xp.einsum("enm,enk,ekm->me", k, post.iK, k)
    var = xp.maximum(xp.exp(2.0 * post.log_sf)[None, :] - kik, 0.0)  # Eq. (2-35)
    if include_noise:
        var = var + xp.exp(2.0 * post.log_sn)[None, :]
    if single:
        return mean[0], var[0]
    return mean, var

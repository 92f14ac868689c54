"""Exact moment matching of a GP with a Gaussian input (thesis section 3-2-1).

For ``x ~ N(m, s)`` pushed through E independent GPs sharing inputs ``X``
this returns the mean (Eqs. 3-10..3-13), the covariance (Eq. 3-14 with the
numerically stable Q of Eqs. 3-16..3-18) and ``io`` with
``cov[x, Delta] = s @ io`` (Eq. 3-28).  The same function serves the RBF and
GP controllers with ``model_variance=False`` (Eqs. 3-44..3-46, 3-50..3-52).

Written against ``xp`` so the learner can differentiate it with JAX.
Performance: all E(E+1)/2 output pairs (a <= b) are evaluated at once; each
``Q_ab`` is the exp of a rank-Din matrix product plus two vectors, so the
largest temporary is [P, n, n] with P = E(E+1)/2; nothing of size
[E, E, n, n, D] is formed.  Measured value+gradient of a 40-step
``lax.scan`` rollout with n = 300, E = 4, Din = 6 (jit, after compile):
about 0.25 s on the shared 2-core CPU host, 0.35-0.5 s while it was busy
(``tests/core/test_gp_moments.py::test_rollout_value_and_grad_time``).

Two misprints of the thesis are not copied: the determinant in Eq. (3-13)
enters as ``|s Lambda^-1 + I|^(-1/2)`` (as in Eqs. 2-38, 3-46), and the
exponent of Eq. (3-17) is ``... + z^T R^-1 s z / 2`` (as in Eq. 3-15).
"""

from __future__ import annotations

import numpy as np

from ros2_pilco.core.backend import xp_of
from ros2_pilco.core.gp.model import GPPosterior, check_finite, check_posterior, check_shape
from ros2_pilco.core.types import Array, Moments


def _pairs(e: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Output pairs a <= b, diagonal ones first; plus the [E, E] pair index."""
    ia = list(range(e))
    ib = list(range(e))
    for a in range(e):
        for b in range(a + 1, e):
            ia.append(a)
            ib.append(b)
    index = np.zeros((e, e), dtype=int)
    for p, (a, b) in enumerate(zip(ia, ib)):
        index[a, b] = index[b, a] = p
    return np.array(ia), np.array(ib), index


def _q_contractions(xp, va, vb, uaR, ub, beta, iK, ia, ib, e, model_variance):
    """``beta_a^T Q_ab beta_b`` for every pair and ``tr(iK_a Q_aa)``, Eqs. (3-14), (3-16).

    ``log Q_ab[i, j] = va[i] + vb[j] + uaR[i] . ub[j]``.  Under JAX the block is
    wrapped in ``jax.checkpoint``: the [P, n, n] matrix Q is recomputed in the
    backward pass instead of being stored for every step of a ``lax.scan``
    rollout (which would cost P*n^2*T floats of memory traffic).
    """

    def block(va, vb, uaR, ub, beta, iK):
        Q = xp.exp(va[:, :, None] + vb[:, None, :] + uaR @ xp.swapaxes(ub, -1, -2))  # Eq. (3-16)
        bQb = xp.einsum("pi,pij,pj->p", beta[ia], Q, beta[ib])
        trQ = xp.einsum("eij,eji->e", iK, Q[:e]) if model_variance else None
        return bQb, trQ

    if xp is not np:
        import jax

        block = jax.checkpoint(block)
    return block(va, vb, uaR, ub, beta, iK)


def gp_moments(post: GPPosterior, m: Array, s: Array, *, model_variance: bool = True) -> Moments:
    """Moment-matched prediction of a GP at an uncertain input.

    post: GPPosterior with X [n, D], beta [E, n], iK [E, n, n];
    m: [D], s: [D, D] (symmetric PSD) -> Moments(mean [E], cov [E, E], io [D, E]).

    ``model_variance=False`` drops ``E_x[var_f(x)] = sf^2 - tr(iK Q)`` from the
    diagonal of ``cov`` (deterministic controllers, Eqs. 3-45, 3-51); ``iK``
    may then be ``None``.
    """
    e, n, d = check_posterior(post, need_iK=model_variance)
    check_shape("input mean m", m, (d,))
    check_shape("input covariance s", s, (d, d))
    check_finite("input mean m", m)
    check_finite("input covariance s", s)
    xp = xp_of(m, s, *post)
    X, beta, iK, log_ell, log_sf = post.X, post.beta, post.iK, post.log_ell, post.log_sf
    eye = xp.eye(d)

    zeta = X - m[None, :]  # [n, D], zeta_i = X_i - m, Eq. (3-18)
    il = xp.exp(-log_ell)  # [E, D] = diag(Lambda_a^-1/2)
    il2 = il * il  # [E, D] = diag(Lambda_a^-1)

    # ---- mean, Eqs. (3-10)..(3-13), and input-output term, Eq. (3-28)
    iN = zeta[None, :, :] * il[:, None, :]  # [E, n, D] = Lambda_a^-1/2 zeta_i
    B = il[:, :, None] * s[None, :, :] * il[:, None, :] + eye  # [E, D, D] = L^-1/2 s L^-1/2 + I
    # Small [D, D] inverses, then matmuls: a solve with an [E, D, n] right-hand side becomes
    # slow batched triangular solves in XLA (and in their gradients).  B and R have all
    # eigenvalues >= 1, so inverting them is well conditioned.
    iB = xp.linalg.inv(B)
    t = iN @ iB  # [E, n, D] = iN B^-1 (B symmetric)
    lq = xp.exp(-0.5 * xp.sum(iN * t, axis=-1))  # [E, n]
    _, logdet_b = xp.linalg.slogdet(B)
    c = xp.exp(2.0 * log_sf - 0.5 * logdet_b)  # sf^2 |s Lambda^-1 + I|^-1/2
    q = c[:, None] * lq  # [E, n], Eq. (3-13)
    bq = beta * q  # [E, n]
    mean = xp.sum(bq, axis=-1)  # Eq. (3-10)
    # (s + Lambda_a)^-1 zeta_i = Lambda_a^-1/2 t_i, so s @ io = cov[x, Delta], Eq. (3-28)
    io = xp.einsum("en,end->de", bq, t * il[:, None, :])  # [D, E]

    # ---- covariance, Eqs. (3-14), (3-16)..(3-18), only for pairs a <= b
    ia, ib, index = _pairs(e)
    k = 2.0 * log_sf[:, None] - 0.5 * xp.sum(iN * iN, axis=-1)  # [E, n] = log k_a(X_i, m)
    ua = zeta[None, :, :] * il2[ia][:, None, :]  # [P, n, D] = Lambda_a^-1 zeta_i
    ub = zeta[None, :, :] * il2[ib][:, None, :]  # [P, n, D] = Lambda_b^-1 zeta_j
    R = s[None, :, :] * (il2[ia] + il2[ib])[:, None, :] + eye  # [P, D, D], Eq. (3-18)
    Rs = xp.linalg.inv(R) @ s[None, :, :]  # [P, D, D] = R^-1 s (symmetric)
    Rs = 0.5 * (Rs + xp.swapaxes(Rs, -1, -2))
    _, logdet_r = xp.linalg.slogdet(R)
    # z_ij^T R^-1 s z_ij / 2 with z_ij = ua_i + ub_j, expanded into matrix products
    uaR = ua @ Rs  # [P, n, D]
    ubR = ub @ Rs
    va = k[ia] + 0.5 * xp.sum(uaR * ua, axis=-1) - 0.5 * logdet_r[:, None]  # [P, n]
    vb = k[ib] + 0.5 * xp.sum(ubR * ub, axis=-1)  # [P, n]
    bQb, trQ = _q_contractions(xp, va, vb, uaR, ub, beta, iK, ia, ib, e, model_variance)
    cov_pairs = bQb - mean[ia] * mean[ib]
    if model_variance:
        # E_x[var_f(x)] = sf_a^2 - tr(iK_a Q_aa) on the diagonal (pairs 0..E-1), Eq. (3-14)
        ev = xp.exp(2.0 * log_sf) - trQ
        cov_pairs = cov_pairs + xp.concatenate([ev, xp.zeros(len(ia) - e, dtype=ev.dtype)])
    cov = cov_pairs[index]  # [E, E], symmetric by construction
    return Moments(mean, cov, io)

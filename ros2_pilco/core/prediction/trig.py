"""Exact moments of sines and cosines of Gaussian angles (thesis Appendix A-1).

Angles are represented by their sine and cosine ("augmented state", Eq. (A-1))
for the GP inputs and the cost. For ``x ~ N(m, s)`` and angles
``a = x[angle_idx]`` the output vector is interleaved per angle,
``[sin a_1, cos a_1, sin a_2, cos a_2, ...]``, and its mean, covariance and
input-output covariance are exact (the output is not Gaussian; the moments are).

All formulas follow from ``E[exp(i w^T a)] = exp(i w^T mu - w^T Sigma w / 2)``
with product-to-sum identities; for a single angle they reduce to
Eqs. (A-4)…(A-12). The cross-covariance uses Stein's lemma
``cov[x, f(a)] = cov[x, a] E[f'(a)]`` (Eqs. (A-14)…(A-16)).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ros2_pilco.core.backend import is_jax_array, xp_of
from ros2_pilco.core.types import Array, Moments


def wrap_to_pi(a: np.ndarray) -> np.ndarray:
    """Angles (or angle differences) mapped to [-π, π)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def check_gaussian(m: Array, s: Array) -> None:
    """Raise ``ValueError`` unless ``m`` is [D] and ``s`` is [D, D] (and finite, for NumPy).

    Shapes are static, so they are checked under JAX tracing too; values are
    only checked for concrete NumPy inputs (a tracer has no values).
    """
    if not (hasattr(m, "ndim") and hasattr(s, "ndim")):
        raise ValueError(f"mean and covariance must be arrays, got {type(m).__name__}, {type(s).__name__}")
    if m.ndim != 1:
        raise ValueError(f"mean must be 1-D [D], got shape {tuple(m.shape)}")
    d = m.shape[0]
    if s.shape != (d, d):
        raise ValueError(f"covariance must be [{d}, {d}] to match the mean, got {tuple(s.shape)}")
    if not is_jax_array(m) and not np.all(np.isfinite(m)):
        raise ValueError("mean contains NaN or inf")
    if not is_jax_array(s) and not np.all(np.isfinite(s)):
        raise ValueError("covariance contains NaN or inf")


def check_angle_idx(angle_idx: Sequence[int], dim: int) -> tuple[int, ...]:
    """Validate angle indices against a state dimension; return them as a tuple."""
    idx = tuple(int(i) for i in angle_idx)
    if len(set(idx)) != len(idx):
        raise ValueError(f"angle indices must be distinct, got {idx}")
    bad = [i for i in idx if not 0 <= i < dim]
    if bad:
        raise ValueError(f"angle indices {bad} out of range for state dimension {dim}")
    return idx


class SinCosBlocks(NamedTuple):
    """Moments of ``sin a`` and ``cos a`` for a Gaussian vector ``a ~ N(mu, sig)`` ([K])."""

    e_sin: Array  # [K]   E[sin a_i]
    e_cos: Array  # [K]   E[cos a_i]
    c_ss: Array  # [K, K] cov[sin a_i, sin a_j]
    c_sc: Array  # [K, K] cov[sin a_i, cos a_j]
    c_cc: Array  # [K, K] cov[cos a_i, cos a_j]


def sincos_blocks(mu: Array, sig: Array) -> SinCosBlocks:
    """Exact means and covariances of ``sin a``, ``cos a`` for ``a ~ N(mu, sig)``.

    mu: [K], sig: [K, K]. Covariances are written with ``expm1`` so they stay
    accurate (and non-negative on the diagonal) for tiny variances.
    """
    xp = xp_of(mu, sig)
    v = xp.diagonal(sig)
    damp = xp.exp(-v / 2.0)  # Eqs. (A-4)/(A-5): E[sin a] = exp(-Σ/2) sin μ
    e_sin = damp * xp.sin(mu)
    e_cos = damp * xp.cos(mu)
    # E[cos(a_i ± a_j)] = exp(-(v_i + v_j ± 2 Σ_ij)/2) cos(μ_i ± μ_j); subtracting the
    # product of the means leaves the factor exp(±Σ_ij) - 1 (Eqs. …(A-12) for i = j).
    base = -(v[:, None] + v[None, :]) / 2.0  # log of damp_i damp_j
    em = _half_damped_expm1(sig, base, xp)  # pairs with the difference a_i - a_j
    ep = _half_damped_expm1(-sig, base, xp)  # pairs with the sum a_i + a_j
    dif = mu[:, None] - mu[None, :]
    add = mu[:, None] + mu[None, :]
    c_ss = em * xp.cos(dif) - ep * xp.cos(add)
    c_cc = em * xp.cos(dif) + ep * xp.cos(add)
    c_sc = ep * xp.sin(add) + em * xp.sin(dif)
    return SinCosBlocks(e_sin, e_cos, c_ss, c_sc, c_cc)


def _half_damped_expm1(x: Array, base: Array, xp) -> Array:
    """``exp(base) (exp(x) - 1) / 2`` without overflow for large variances.

    ``expm1`` keeps tiny variances accurate; for |x| >= 1 the exponents are
    combined first (``base + x <= 0`` because |Σ_ij| <= (v_i + v_j)/2), so a
    widely spread angle gives a finite (vanishing) result instead of inf * 0.
    Both branches see clamped arguments, so neither value nor gradient is NaN.
    """
    small = xp.abs(x) < 1.0
    xs = xp.where(small, x, 0.0)
    xb = xp.where(small, 0.0, x)
    return 0.5 * xp.where(small, xp.exp(base) * xp.expm1(xs), xp.exp(base + xb) - xp.exp(base))


def _selector(dim: int, angle_idx: tuple[int, ...]) -> np.ndarray:
    """Constant one-hot matrix P [D, K] with P[angle_idx[k], k] = 1 (picks the angles)."""
    p = np.zeros((dim, len(angle_idx)))
    p[list(angle_idx), list(range(len(angle_idx)))] = 1.0
    return p


def trig_moments(m: Array, s: Array, angle_idx: Sequence[int]) -> Moments:
    """Moments of ``[sin x_i, cos x_i for i in angle_idx]`` for ``x ~ N(m, s)``.

    m: [D], s: [D, D] -> Moments(mean [2K], cov [2K, 2K], io [D, 2K]) with
    ``cov[x, trig] = s @ io`` (Eq. (A-16), with the minus sign on the cosine column).
    """
    check_gaussian(m, s)
    idx = check_angle_idx(angle_idx, m.shape[0])
    xp = xp_of(m, s)
    k = len(idx)
    p = _selector(m.shape[0], idx)
    ia = np.asarray(idx, dtype=int)
    mu = m[ia]
    sig = s[ia][:, ia]
    b = sincos_blocks(mu, sig)
    mean = xp.stack([b.e_sin, b.e_cos], axis=-1).reshape(2 * k)  # Eq.
    # cov[(i, a), (j, b)] with a, b in {sin, cos} -> [K, 2, K, 2] -> [2K, 2K]
    row_sin = xp.stack([b.c_ss, b.c_sc], axis=-1)
    row_cos = xp.stack([b.c_sc.T, b.c_cc], axis=-1)
    cov = xp.stack([row_sin, row_cos], axis=1).reshape(2 * k, 2 * k)
    cov = 0.5 * (cov + cov.T)
    # Eqs. (A-14)/(A-15): d sin/da = cos, d cos/da = -sin (Stein's lemma)
    io = xp.stack([p * b.e_cos[None, :], -p * b.e_sin[None, :]], axis=-1).reshape(m.shape[0], 2 * k)
    return Moments(mean, cov, io)


def augment(m: Array, s: Array, angle_idx: Sequence[int]) -> tuple[Array, Array]:
    """Joint Gaussian (moment-matched) of ``[x, sin, cos]`` (Eq. (A-13)).

    m: [D], s: [D, D] -> (m_full [D + 2K], s_full [D + 2K, D + 2K]).
    With no angles the input is returned unchanged.
    """
    check_gaussian(m, s)
    if len(tuple(angle_idx)) == 0:
        return m, s
    xp = xp_of(m, s)
    t = trig_moments(m, s, angle_idx)
    c = s @ t.io  # cov[x, trig]
    m_full = xp.concatenate([m, t.mean])
    s_full = xp.concatenate(
        [xp.concatenate([s, c], axis=1), xp.concatenate([c.T, t.cov], axis=1)], axis=0
    )
    return m_full, s_full


def augment_point(x: np.ndarray, angle_idx: Sequence[int]) -> np.ndarray:
    """Point version of :func:`augment`: x [D] or [N, D] -> [..., D + 2K] (NumPy)."""
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2):
        raise ValueError(f"x must be [D] or [N, D], got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x contains NaN or inf")
    idx = check_angle_idx(angle_idx, x.shape[-1])
    a = x[..., np.asarray(idx, dtype=int)]
    trig = np.stack([np.sin(a), np.cos(a)], axis=-1).reshape(*x.shape[:-1], 2 * len(idx))
    return np.concatenate([x, trig], axis=-1)

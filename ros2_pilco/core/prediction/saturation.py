"""Sine saturation of the policy output and its exact Gaussian moments (Section 3-3-2).

``S(x) = u_max (9 sin x + sin 3x) / 8`` (Eq. (3-53)) squashes the unbounded
policy output ``pi`` into ``[-u_max, u_max]``, with zero first and second
derivatives at ``x = ±pi/2``. For ``pi ~ N(mu, Sigma)`` of any dimension F the
stacked vector ``z = [pi, 3 pi]`` is Gaussian (Eq. (3-55), generalised to F > 1
with the full joint covariance) and ``u = A sin z`` is linear in ``sin z``, so
the exact mean and covariance follow from :func:`sincos_blocks`
(Eqs. (3-56)…(3-64) for F = 1).
"""

from __future__ import annotations

import numpy as np

from ros2_pilco.core.backend import xp_of
from ros2_pilco.core.prediction.trig import check_gaussian, sincos_blocks
from ros2_pilco.core.types import Array, Moments


def _u_max_vector(u_max: Array, f: int, xp) -> Array:
    """Broadcast u_max (scalar or [F]) to [F]; positive and finite (NumPy values)."""
    u = xp.asarray(u_max, dtype=float)
    if u.ndim > 1 or (u.ndim == 1 and u.shape[0] != f):
        raise ValueError(f"u_max must be a scalar or [{f}], got shape {tuple(u.shape)}")
    if xp is np and not (np.all(np.isfinite(u)) and np.all(u > 0)):
        raise ValueError(f"u_max must be positive and finite, got {u}")
    return xp.broadcast_to(u, (f,))


def saturate(u: Array, u_max: Array) -> Array:
    """Point saturation, Eq. (3-53): u [F] or [N, F]; u_max scalar or [F] (broadcast)."""
    xp = xp_of(u, u_max)
    u = xp.asarray(u, dtype=float)
    if xp is np and not np.all(np.isfinite(u)):
        raise ValueError("policy output contains NaN or inf")
    u_max = xp.asarray(u_max, dtype=float)
    if xp is np and not (np.all(np.isfinite(u_max)) and np.all(u_max > 0)):
        raise ValueError(f"u_max must be positive and finite, got {u_max}")
    return u_max * (9.0 * xp.sin(u) + xp.sin(3.0 * u)) / 8.0


def saturation_moments(m: Array, s: Array, u_max: Array) -> Moments:
    """Moments of ``u = S(pi)`` for ``pi ~ N(m, s)``.

    m: [F], s: [F, F], u_max scalar or [F] -> Moments(mean [F], cov [F, F], io [F, F])
    with ``io = inv(s) cov[pi, u]`` (diagonal, Eq. (3-66)), so
    ``cov[x, u] = cov[x, pi] @ io`` (Eq. (3-65)).
    """
    check_gaussian(m, s)
    xp = xp_of(m, s, u_max)
    f = m.shape[0]
    um = _u_max_vector(u_max, f, xp)
    # Eq. (3-55): z = [pi, 3 pi] ~ N([m, 3m], [[s, 3s], [3s, 9s]])
    mz = xp.concatenate([m, 3.0 * m])
    sz = xp.concatenate(
        [xp.concatenate([s, 3.0 * s], axis=1), xp.concatenate([3.0 * s, 9.0 * s], axis=1)],
        axis=0,
    )
    b = sincos_blocks(mz, sz)
    # u = A sin z with A = [diag(9 u_max / 8), diag(u_max / 8)]   (Eq. (3-53))
    a = xp.concatenate([xp.diag(9.0 * um / 8.0), xp.diag(um / 8.0)], axis=1)  # [F, 2F]
    mean = a @ b.e_sin  # Eq. (3-57)
    cov = a @ b.c_ss @ a.T  # Eqs. (3-58)…(3-64)
    cov = 0.5 * (cov + cov.T)
    # cov[pi, sin z_j] = cov[pi, z_j] E[cos z_j] with cov[pi, z] = s [I, 3I] (Stein's lemma),
    # hence inv(s) cov[pi, u] = diag(9/8 u_max E[cos pi] + 3/8 u_max E[cos 3pi])  (Eq. (3-66))
    io = xp.diag(um * (9.0 * b.e_cos[:f] + 3.0 * b.e_cos[f:]) / 8.0)
    return Moments(mean, cov, io)

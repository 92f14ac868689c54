"""Saturating immediate cost and its expectation under a Gaussian (Section 3-3-3).

``c(z) = 1 - exp(-(z - z_t)^T T^{-1} (z - z_t) / 2)`` (Eqs. (3-68)/(3-70)) with
``T^{-1} = weight / width**2``: ``weight`` is the metric whose quadratic form is
the squared distance to the target (Eq. (3-69)) and ``width`` is sigma_c.
If ``angle_idx`` is set, the cost is evaluated on the trig-augmented state
``z = [x, sin, cos]`` (Eq. (A-13)), as for the cart-pole tip distance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from ros2_pilco.core.backend import xp_of
from ros2_pilco.core.prediction.trig import augment, augment_point, check_angle_idx, check_gaussian
from ros2_pilco.core.types import Array


@dataclass(frozen=True, eq=False)
class CostSpec:
    """Target and metric of the saturating cost.

    target: [Dz] (entries without weight are irrelevant, stored as 0),
    weight: [Dz, Dz] symmetric PSD metric, width: sigma_c (default 1, so that
    ``weight`` may also be given directly as T^{-1}), angle_idx: angles of the
    original state [D] to augment with (sin, cos) before evaluating; Dz = D + 2K.
    """

    target: np.ndarray
    weight: np.ndarray
    width: float = 1.0
    angle_idx: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        t = np.asarray(self.target, dtype=float)
        w = np.asarray(self.weight, dtype=float)
        if t.ndim != 1:
            raise ValueError(f"target must be 1-D [Dz], got shape {t.shape}")
        dz = t.shape[0]
        if w.shape != (dz, dz):
            raise ValueError(f"weight must be [{dz}, {dz}] to match the target, got {w.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(w))):
            raise ValueError("target and weight must be finite")
        if not np.allclose(w, w.T, rtol=0, atol=1e-12 * max(1.0, np.abs(w).max())):
            raise ValueError("weight must be symmetric")
        if np.linalg.eigvalsh(w).min() < -1e-10 * max(1.0, np.abs(w).max()):
            raise ValueError("weight must be positive semi-definite")
        if not (np.isfinite(self.width) and self.width > 0):
            raise ValueError(f"width must be positive and finite, got {self.width}")
        idx = tuple(int(i) for i in self.angle_idx)
        if dz - 2 * len(idx) < 1:
            raise ValueError(f"{len(idx)} angles need Dz >= {2 * len(idx) + 1}, got Dz = {dz}")
        check_angle_idx(idx, dz - 2 * len(idx))
        t.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "target", t)
        object.__setattr__(self, "weight", w)
        object.__setattr__(self, "width", float(self.width))
        object.__setattr__(self, "angle_idx", idx)

    @property
    def state_dim(self) -> int:
        """Dimension D of the (un-augmented) state the cost takes."""
        return self.target.shape[0] - 2 * len(self.angle_idx)

    @property
    def inv_t(self) -> np.ndarray:
        """T^{-1} = weight / width**2 (Eq. (3-71)), [Dz, Dz]."""
        return self.weight / self.width**2


def _lik_moment(d: Array, sz: Array, w: Array) -> Array:
    """E[exp(-(z - t)^T w (z - t) / 2)] for z - t ~ N(d, sz)  (Eq. (3-73))."""
    xp = xp_of(d, sz, w)
    a = xp.eye(d.shape[0]) + sz @ w  # I + Σ T^{-1}
    _, logdet = xp.linalg.slogdet(a)
    # (d^T T^{-1} (I + Σ T^{-1})^{-1} d) with T^{-1} symmetric
    quad = (w @ d) @ xp.linalg.solve(a, d)
    return xp.exp(-0.5 * logdet - 0.5 * quad)


def expected_cost(spec: CostSpec, m: Array, s: Array) -> tuple[Array, Array]:
    """Mean and variance of the cost for ``x ~ N(m, s)``.

    m: [D], s: [D, D] (the state before augmentation) -> (E[c], var[c]) scalars.
    Mean: Eq. (3-73); variance: ``E[L^2] - E[L]^2`` with ``L = 1 - c`` and
    ``E[L^2]`` the same integral with ``2 T^{-1}``. With angles, the
    augmented Gaussian is the moment-matched one (Eq. (A-13)), as in PILCO.
    """
    check_gaussian(m, s)
    if m.shape[0] != spec.state_dim:
        raise ValueError(f"state has dimension {m.shape[0]}, the cost expects {spec.state_dim}")
    mz, sz = augment(m, s, spec.angle_idx)
    xp = xp_of(mz, sz)
    w = xp.asarray(spec.inv_t)
    d = mz - xp.asarray(spec.target)
    e1 = _lik_moment(d, sz, w)
    e2 = _lik_moment(d, sz, 2.0 * w)
    return 1.0 - e1, xp.maximum(e2 - e1**2, 0.0)


def point_cost(spec: CostSpec, x: np.ndarray) -> np.ndarray:
    """Cost of a state x [D] (-> scalar) or a batch [N, D] (-> [N]), Eq. (3-70)."""
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2) or x.shape[-1] != spec.state_dim:
        raise ValueError(f"x must be [{spec.state_dim}] or [N, {spec.state_dim}], got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x contains NaN or inf")
    z = augment_point(x, spec.angle_idx) if spec.angle_idx else x
    d = z - spec.target
    q = np.einsum("...i,ij,...j->...", d, spec.inv_t, d)
    return 1.0 - np.exp(-0.5 * q)


def cartpole_cost(width: float = 0.25, l: float = 0.5) -> CostSpec:  # noqa: E741
    """Tip-distance cost of the cart-pole (Eqs. (3-69)…(3-71), target (4-12)).

    State [x, x_dot, theta_dot, theta] is augmented to
    [x, x_dot, theta_dot, theta, sin theta, cos theta]; target [0, *, *, *, 0, -1].
    The quadratic form gives d^2 = x^2 + 2 x l sin θ + 2 l^2 + 2 l^2 cos θ, the
    squared distance of the pole tip from the upright tip above the centre.
    """
    if not (np.isfinite(l) and l > 0):
        raise ValueError(f"pole length l must be positive, got {l}")
    w = np.zeros((6, 6))
    w[0, 0] = 1.0
    w[0, 4] = w[4, 0] = l
    w[4, 4] = l**2
    w[5, 5] = l**2
    target = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    return CostSpec(target=target, weight=w, width=width, angle_idx=(3,))


def quadratic_target_cost(
    target: Sequence[Optional[float]],
    weights: Optional[Array] = None,
    width: float = 0.25,
    angle_idx: Sequence[int] = (),
) -> CostSpec:
    """General "target + weight" cost; only the listed target dimensions count.

    target: [Dz] with ``None`` (or NaN) for "don't care" entries (Dz = D + 2K
    when angles are augmented; z = [x, sin a_1, cos a_1, ...]); weights:
    ``None`` (1 on every listed dimension), a vector [Dz] (diagonal) or a matrix
    [Dz, Dz]. Weight on a "don't care" dimension raises ``ValueError``.
    """
    t = np.array([np.nan if v is None else float(v) for v in target], dtype=float)
    listed = ~np.isnan(t)
    if not listed.any():
        raise ValueError("target lists no dimension")
    if weights is None:
        w = np.diag(listed.astype(float))
    else:
        w = np.asarray(weights, dtype=float)
        if w.ndim == 1:
            if w.shape[0] != t.shape[0]:
                raise ValueError(f"weights must have length {t.shape[0]}, got {w.shape[0]}")
            w = np.diag(w)
    if w.shape != (t.shape[0], t.shape[0]):
        raise ValueError(f"weights must be [{t.shape[0]}] or [{t.shape[0]}, {t.shape[0]}], got {w.shape}")
    unlisted = np.flatnonzero(~listed)
    if np.any(w[unlisted, :] != 0) or np.any(w[:, unlisted] != 0):
        raise ValueError(f"weights must be zero on don't-care dimensions {unlisted.tolist()}")
    return CostSpec(target=np.where(listed, t, 0.0), weight=w, width=width, angle_idx=tuple(angle_idx))

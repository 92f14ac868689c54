"""Long-term prediction: chain the Gaussian blocks over the horizon (Eqs. (3-9), (3-30)).

One step maps the state distribution ``p(x_t) = N(m, s)`` to ``p(x_{t+1})``:

1. augment the state with sin/cos of its angles (Appendix A-1);
2. push the *measured* state (state plus observation noise, as the controller
   only sees measurements, Eq. (3-2)) through the controller (Section 3-3-1)
   and the saturation (Section 3-3-2), giving the joint ``p(x_t, u_t)`` of the
   true state and the action (Eq. (3-31), :func:`state_action`);
3. moment-match the GP dynamics at ``[features(x_t), u_t]`` (Section 3-2-1)
   and update ``m_{t+1} = m + E[Δ]``,
   ``s_{t+1} = s + cov[Δ] + cov[x, Δ] + cov[Δ, x]`` (Eq. (3-9)).

:func:`propagate` is written against ``xp`` (NumPy or JAX); :func:`rollout`
and :func:`expected_return` use ``jax.lax.scan`` and are for the learner only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ros2_pilco.core.backend import xp_of
from ros2_pilco.core.gp.model import GPPosterior
from ros2_pilco.core.gp.moments import gp_moments
from ros2_pilco.core.policy import controllers
from ros2_pilco.core.prediction.cost import CostSpec, expected_cost
from ros2_pilco.core.prediction.features import StateLayout
from ros2_pilco.core.prediction.saturation import saturation_moments
from ros2_pilco.core.prediction.trig import augment
from ros2_pilco.core.types import Array


@dataclass(frozen=True, eq=False)
class RolloutSpec:
    """Static settings of a rollout (hashable by identity, so usable as a jit static arg)."""

    layout: StateLayout
    u_max: tuple[float, ...]
    cost: CostSpec
    horizon: int
    # added to the controller's action variance before the saturation; the PILCO toolbox's
    # gp2.m adds 1e-6 "for numerical reasons" (learning.policy_jitter)
    action_jitter: float = 0.0

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1 step, got {self.horizon}")
        if not self.u_max or any(not (u > 0 and np.isfinite(u)) for u in self.u_max):
            raise ValueError(f"u_max must be positive and finite per action, got {self.u_max}")
        if self.cost.state_dim != self.layout.state_dim:
            raise ValueError(f"cost expects state dim {self.cost.state_dim}, layout has {self.layout.state_dim}")
        if not (self.action_jitter >= 0 and np.isfinite(self.action_jitter)):
            raise ValueError(f"action_jitter must be finite and >= 0, got {self.action_jitter}")

    @property
    def action_dim(self) -> int:
        return len(self.u_max)


def _block(a: Array, b: Array, c: Array, xp) -> Array:
    """[[a, b], [b^T, c]]."""
    return xp.concatenate([xp.concatenate([a, b], axis=1), xp.concatenate([b.T, c], axis=1)], axis=0)


def observation_variance(model: GPPosterior) -> Array:
    """Per-state measurement-noise variance implied by the model: sn^2 / 2.

    The GP targets are differences of two noisy measurements (Eq. (3-4)), so
    their noise variance is twice the measurement-noise variance (as in the
    PILCO toolbox's propagate).
    """
    xp = xp_of(model.log_sn)
    return xp.exp(2.0 * model.log_sn) / 2.0


def state_action(m: Array, s: Array, policy: controllers.ControllerParams, spec: RolloutSpec,
                 noise: Array) -> tuple[Array, Array]:
    """Joint Gaussian ``p(z_t, u_t)`` of the augmented *true* state and the saturated action
    (Eq. (3-31)), for ``x_t ~ N(m, s)`` and a controller that sees ``y_t = x_t + eps``,
    ``eps ~ N(0, diag(noise))`` (Eq. (3-2)).  Returns (mean [Dz+F], cov [Dz+F, Dz+F]).

    The action moments come from the measured features.  Its covariance with the true
    state is ``cov[z, y_f] C_pi C_sat`` (Eq. (3-65)) with ``C_pi = cov[y_f]^-1 cov[y_f, pi]``;
    since the noise is independent of the state, ``cov[z, y_f]`` is the *noise-free*
    ``cov[z, z_f]`` (exact for the plain states, for sin/cos features up to a factor
    ``exp(-sigma^2/2)``), as in the PILCO toolbox's propagate.  Taking the noisy
    covariance there instead would credit the action with tracking the noise as if it were
    the state, and so predict too tight a closed loop under measurement noise.
    """
    xp = xp_of(m, s, *policy)
    lay = spec.layout
    fi = lay.feature_idx
    mz, sz = augment(m, s, lay.angle_idx)  # Appendix A-1
    _, szn = augment(m, s + xp.diag(noise), lay.angle_idx)  # the measured state
    # controller on the measured features, then saturation (Eqs. (3-32), (3-54)-(3-66))
    pi = controllers.moments(policy, mz[fi], szn[fi][:, fi])
    cov = pi.cov + spec.action_jitter * xp.eye(spec.action_dim) if spec.action_jitter else pi.cov
    u = saturation_moments(pi.mean, cov, xp.asarray(spec.u_max))
    q = sz[:, fi] @ (pi.io @ u.io)  # cov[z, u], Eq. (3-65)
    return xp.concatenate([mz, u.mean]), _block(sz, q, u.cov, xp)


def propagate(m: Array, s: Array, model: GPPosterior, policy: controllers.ControllerParams,
              spec: RolloutSpec, obs_var: Array | None = None) -> tuple[Array, Array]:
    """One step ``N(m, s) -> N(m_next, s_next)``; m: [D], s: [D, D].

    ``obs_var`` [D]: measurement-noise variance of the controller's input; None: the
    model's own (:func:`observation_variance`).
    """
    xp = xp_of(m, s, model.X, *policy)
    noise = observation_variance(model) if obs_var is None else xp.asarray(obs_var)
    lay = spec.layout
    d, dz, f = lay.state_dim, lay.full_dim, spec.action_dim
    mj, sj = state_action(m, s, policy, spec, noise)
    # GP moment matching at [features, u] and the state update (Eq. (3-9))
    gi = np.concatenate([lay.feature_idx, dz + np.arange(f)])
    delta = gp_moments(model, mj[gi], sj[gi][:, gi])
    c = sj[:d][:, gi] @ delta.io  # cov[x_t, Δ], Eq. (3-29)
    s_next = s + delta.cov + c + c.T
    return m + delta.mean, nearest_psd_shift(0.5 * (s_next + s_next.T))


def nearest_psd_shift(s: Array) -> Array:
    """Shift a symmetric matrix by ``max(0, -λ_min) I`` so it is positive semi-definite.

    The chained Gaussian approximations (sin/cos features, Eq. (A-13); moment
    matching, Eq. (3-14)) can leave the predicted covariance slightly indefinite
    (λ_min ≈ -5e-6 at a variance scale of 0.6 has been seen). Left alone, the
    expected cost of an indefinite covariance can leave [0, 1] and the optimiser
    exploits it; the shift is the smallest isotropic correction.
    """
    xp = xp_of(s)
    lam = xp.linalg.eigvalsh(s)[0]
    return s + xp.maximum(0.0, -lam) * xp.eye(s.shape[0])


def rollout(policy: controllers.ControllerParams, model: GPPosterior, m0: Array, s0: Array,
            spec: RolloutSpec, *, checkpoint: bool = False, obs_var: Array | None = None):
    """Predicted state distributions and expected costs over the horizon (JAX).

    Returns (means [H+1, D], covs [H+1, D, D], cost means [H], cost variances [H]).
    ``checkpoint`` recomputes each step in the backward pass instead of storing
    its intermediates (memory O(H) states instead of O(H n^2)). Off by default:
    at n = 300, H = 40 the stored intermediates take well under 1 GB and skipping
    the recomputation halves the gradient time (0.46 s -> 0.25 s measured).
    ``obs_var``: as in :func:`propagate`.
    """
    import jax
    import jax.numpy as jnp

    def step(carry, _):
        m, s = carry
        m1, s1 = propagate(m, s, model, policy, spec, obs_var)
        c, v = expected_cost(spec.cost, m1, s1)
        return (m1, s1), (m1, s1, c, v, step_is_valid(s1, c))

    body = jax.checkpoint(step) if checkpoint else step
    m0, s0 = jnp.asarray(m0, dtype=float), jnp.asarray(s0, dtype=float)
    _, (ms, ss, cs, vs, ok) = jax.lax.scan(body, (m0, s0), None, length=spec.horizon)
    # A numerically broken prediction (indefinite covariance, cost outside [0, 1]) must
    # never look attractive to the optimiser: it turns every later cost into NaN.
    bad = jnp.cumsum(~ok) > 0
    cs = jnp.where(bad, jnp.nan, cs)
    return jnp.concatenate([m0[None], ms]), jnp.concatenate([s0[None], ss]), cs, vs


def step_is_valid(s: Array, c: Array, tol: float = 1e-7) -> Array:
    """A finite, PSD predicted covariance and an expected cost in [0, 1] (up to ``tol``)."""
    import jax.numpy as jnp

    scale = jnp.maximum(1.0, jnp.max(jnp.abs(jnp.diag(s))))
    psd = jnp.linalg.eigvalsh(s)[0] >= -tol * scale
    return psd & jnp.all(jnp.isfinite(s)) & (c >= -tol) & (c <= 1.0 + tol)


def expected_return(policy: controllers.ControllerParams, model: GPPosterior, m0: Array, s0: Array,
                    spec: RolloutSpec, obs_var: Array | None = None) -> Array:
    """J = sum_{t=1..H} E[c(x_t)] (Eq. (3-3)); the t = 0 term does not depend on the policy.

    NaN if any predicted step is numerically invalid (see :func:`rollout`).
    """
    return rollout(policy, model, m0, s0, spec, obs_var=obs_var)[2].sum()

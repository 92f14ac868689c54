"""Policies: linear, RBF network and GP controller (thesis section 3-3-1, 4-1).

Each controller maps a state ``x``: [D] to an *unsaturated* action
``u``: [F] (saturation is a separate block).  For each type there is

* a parameter NamedTuple (a JAX pytree),
* ``init_<type>(..., rng)`` following Eq. (4-1),
* ``moments(params, m, s) -> Moments`` for a Gaussian state (the RBF and GP
  controllers reuse :func:`gp_moments` with ``model_variance=False``),
* ``act(params, x)`` point evaluation for [D] or [N, D] (NumPy, no JAX).

Persistence: :func:`to_arrays` / :func:`from_arrays` (dict of arrays plus a
``"type"`` string).  Optimisation: :func:`flatten` / :func:`unflatten` between
params and a 1-D vector of the *trainable* entries (the GP controller's noise
level is fixed by the user, Eq. 3-49, and is not part of the vector).
"""

from __future__ import annotations

from typing import NamedTuple, Union

import numpy as np

from ros2_pilco.core.backend import xp_of
from ros2_pilco.core.gp.model import GPPosterior, check_finite, se_kernel
from ros2_pilco.core.gp.moments import gp_moments
from ros2_pilco.core.types import Array, Moments

#: Standard deviation of initial RBF weights / GP-controller targets, Eq. (4-1).
INIT_STD = 0.1


class LinearParams(NamedTuple):
    """Affine policy ``u = W x + b``, Eq. (3-33)."""

    W: Array  # [F, D]
    b: Array  # [F]


class RBFParams(NamedTuple):
    """RBF network ``u_a = sum_i w_ia phi_ai(x)``, Eqs. (3-42), (3-43)."""

    centres: Array  # [n, D]
    weights: Array  # [n, F]
    log_ell: Array  # [F, D]


class GPControllerParams(NamedTuple):
    """GP controller, Eqs. (3-47)..(3-49); ``sf_pi = 1`` fixed, ``sn_pi`` fixed by the user."""

    inputs: Array  # [n, D] pseudo-training inputs X_pi
    targets: Array  # [n, F] pseudo-training targets y_pi
    log_ell: Array  # [F, D]
    log_sn: Array  # [F] log sigma_eps_pi (not optimised)


ControllerParams = Union[LinearParams, RBFParams, GPControllerParams]

_TYPES: dict[str, type] = {"linear": LinearParams, "rbf": RBFParams, "gp": GPControllerParams}
_TRAINABLE: dict[type, tuple[str, ...]] = {
    LinearParams: ("W", "b"),
    RBFParams: ("centres", "weights", "log_ell"),
    GPControllerParams: ("inputs", "targets", "log_ell"),
}


def type_name(params: ControllerParams) -> str:
    """The persistence type string of a parameter tuple."""
    for name, cls in _TYPES.items():
        if isinstance(params, cls):
            return name
    raise ValueError(f"unknown controller parameter type {type(params).__name__}")


def dims(params: ControllerParams) -> tuple[int, int]:
    """``(D, F)``: state and action dimension (after validating shapes)."""
    validate(params, check_values=False)
    if isinstance(params, LinearParams):
        f, d = np.shape(params.W)
    elif isinstance(params, RBFParams):
        d, f = np.shape(params.centres)[1], np.shape(params.weights)[1]
    else:
        d, f = np.shape(params.inputs)[1], np.shape(params.targets)[1]
    return d, f


def validate(params: ControllerParams, *, check_values: bool = True) -> None:
    """Raise ``ValueError`` on inconsistent shapes or (concrete) non-finite values."""
    shape = {k: np.shape(v) for k, v in params._asdict().items()}
    if isinstance(params, LinearParams):
        ok = len(shape["W"]) == 2 and shape["b"] == shape["W"][:1]
    elif isinstance(params, RBFParams):
        c, w, ell = shape["centres"], shape["weights"], shape["log_ell"]
        ok = len(c) == 2 and len(w) == 2 and w[0] == c[0] and ell == (w[1], c[1])
    elif isinstance(params, GPControllerParams):
        x, y, ell = shape["inputs"], shape["targets"], shape["log_ell"]
        ok = len(x) == 2 and len(y) == 2 and y[0] == x[0] and ell == (y[1], x[1])
        ok = ok and shape["log_sn"] == (y[1],)
    else:
        raise ValueError(f"unknown controller parameter type {type(params).__name__}")
    if not ok:
        raise ValueError(f"inconsistent {type_name(params)} controller shapes: {shape}")
    if check_values:
        for k, v in params._asdict().items():
            check_finite(f"{type_name(params)} controller {k}", v)


# ----------------------------------------------------------------- init
def _log_ell(ell: Array | None, d: int, f: int) -> np.ndarray:
    ell = np.ones(d) if ell is None else np.asarray(ell, dtype=float)
    if ell.shape != (d,) or not np.all(ell > 0):
        raise ValueError(f"initial length-scales must be positive with shape ({d},), got {ell}")
    return np.tile(np.log(ell), (f, 1))


def _centres(n: int, mu0: Array, S0: Array, rng: np.random.Generator) -> np.ndarray:
    mu0 = np.asarray(mu0, dtype=float)
    S0 = np.asarray(S0, dtype=float)
    if mu0.ndim != 1 or S0.shape != (mu0.size, mu0.size):
        raise ValueError(f"mu0 must be [D] and S0 [D, D], got {mu0.shape} and {S0.shape}")
    check_finite("mu0", mu0)
    check_finite("S0", S0)
    return rng.multivariate_normal(mu0, S0, size=n)  # X_pi ~ N(mu0, S0), Eq. (4-1)


def init_linear(n_state: int, n_action: int, rng: np.random.Generator) -> LinearParams:
    """Small random gains ``W ~ N(0, 0.1^2)`` and zero offset."""
    return LinearParams(INIT_STD * rng.standard_normal((n_action, n_state)), np.zeros(n_action))


def init_rbf(
    n_basis: int, mu0: Array, S0: Array, n_action: int, rng: np.random.Generator, *, ell: Array | None = None
) -> RBFParams:
    """Centres ~ N(mu0, S0), weights ~ N(0, 0.1^2), length-scales ``ell`` [D], Eq. (4-1)."""
    c = _centres(n_basis, mu0, S0, rng)
    w = INIT_STD * rng.standard_normal((n_basis, n_action))
    return RBFParams(c, w, _log_ell(ell, c.shape[1], n_action))


def init_gp_controller(
    n_basis: int,
    mu0: Array,
    S0: Array,
    n_action: int,
    rng: np.random.Generator,
    *,
    ell: Array | None = None,
    noise_std: float = 0.01,
) -> GPControllerParams:
    """Inputs ~ N(mu0, S0), targets ~ N(0, 0.1^2), fixed ``sigma_eps_pi = noise_std``, Eq. (4-1)."""
    if not noise_std > 0:
        raise ValueError(f"GP controller noise_std must be > 0 (Eq. 3-49), got {noise_std}")
    x = _centres(n_basis, mu0, S0, rng)
    y = INIT_STD * rng.standard_normal((n_basis, n_action))
    return GPControllerParams(x, y, _log_ell(ell, x.shape[1], n_action), np.full(n_action, np.log(noise_std)))


# ----------------------------------------------------------------- evaluation
def _gp_controller_gram(params: GPControllerParams) -> Array:
    """``K_pi + sn_pi^2 I`` per action dim (sf_pi = 1), Eq. (3-49) -> [F, n, n]."""
    xp = xp_of(*params)
    X, _, log_ell, log_sn = params
    K = se_kernel(X, X, log_ell, xp.zeros(np.shape(log_sn)))
    return K + xp.exp(2.0 * log_sn)[:, None, None] * xp.eye(np.shape(X)[0])


def gp_controller_beta(params: GPControllerParams) -> Array:
    """``beta_pi = (K_pi + sn_pi^2 I)^-1 y_pi`` per action dim, Eq. (3-49) -> [F, n]."""
    xp = xp_of(*params)
    return xp.linalg.solve(_gp_controller_gram(params), xp.swapaxes(params.targets, 0, 1)[:, :, None])[:, :, 0]


def gp_controller_with_noise(params: GPControllerParams, sigma_pi: float) -> GPControllerParams:
    """The same GP controller with σ_ε,π = ``sigma_pi``: pseudo-targets y' = (K_pi + σ'² I) β_pi.

    Actions and action moments depend on σ_ε,π only through β_pi (Eq. (3-49)), which this
    keeps; σ_ε,π itself still shapes the policy search from here on and is the χ² test's
    reference (Eq. (7-4)). Replacing σ_ε,π alone would change the controller.
    """
    if not sigma_pi > 0:
        raise ValueError(f"GP controller sigma_pi must be > 0 (Eq. 3-49), got {sigma_pi}")
    beta = np.asarray(gp_controller_beta(params))  # [F, n]
    new = params._replace(log_sn=np.full(np.shape(params.log_sn), np.log(sigma_pi)))
    return new._replace(targets=np.einsum("fnm,fm->nf", np.asarray(_gp_controller_gram(new)), beta))


def as_posterior(params: RBFParams | GPControllerParams) -> GPPosterior:
    """The RBF/GP controller as a GP posterior with ``sf = 1`` and no ``iK``."""
    xp = xp_of(*params)
    if isinstance(params, RBFParams):
        X, beta = params.centres, xp.swapaxes(params.weights, 0, 1)
        log_sn = xp.zeros(np.shape(params.log_ell)[0])
    else:
        X, beta, log_sn = params.inputs, gp_controller_beta(params), params.log_sn
    zeros = xp.zeros(np.shape(params.log_ell)[0])
    return GPPosterior(X, beta, None, params.log_ell, zeros, log_sn)


def moments(params: ControllerParams, m: Array, s: Array) -> Moments:
    """Unsaturated action moments for ``x ~ N(m, s)``; m: [D], s: [D, D].

    Linear: Eqs. (3-34), (3-36), (3-41).  RBF: Eqs. (3-44)..(3-46).
    GP: Eqs. (3-50)..(3-52).  Returns Moments(mean [F], cov [F, F], io [D, F]).
    """
    validate(params)
    if isinstance(params, LinearParams):
        d = np.shape(params.W)[1]
        if np.shape(m) != (d,) or np.shape(s) != (d, d):
            raise ValueError(f"state moments must be [{d}] and [{d}, {d}], got {np.shape(m)}, {np.shape(s)}")
        check_finite("state mean m", m)
        check_finite("state covariance s", s)
        W = params.W
        return Moments(W @ m + params.b, W @ s @ W.T, W.T)  # cov[x, u] = s W^T
    return gp_moments(as_posterior(params), m, s, model_variance=False)


def act(params: ControllerParams, x: Array, posterior: GPPosterior | None = None) -> Array:
    """Unsaturated action for a state x: [D] -> [F] or a batch [N, D] -> [N, F].

    ``posterior``: ``as_posterior(params)`` computed once beforehand (a deployed policy
    does this, so a GP controller does not solve for its β, Eq. (3-49), at every step).
    """
    d, _ = dims(params)
    validate(params)
    if np.ndim(x) not in (1, 2) or np.shape(x)[-1] != d:
        raise ValueError(f"state must be [{d}] or [N, {d}], got shape {np.shape(x)}")
    check_finite("state x", x)
    xp = xp_of(x, *params)
    xs = xp.reshape(xp.asarray(x, dtype=float), (-1, d))
    if isinstance(params, LinearParams):
        u = xs @ params.W.T + params.b[None, :]  # Eq. (3-33)
    else:
        post = as_posterior(params) if posterior is None else posterior
        k = se_kernel(post.X, xs, post.log_ell, post.log_sf)  # [F, n, N]
        u = xp.einsum("fn,fnm->mf", post.beta, k)  # Eqs. (3-42), (3-47)
    return u[0] if np.ndim(x) == 1 else u


# ----------------------------------------------------------------- persistence
def to_arrays(params: ControllerParams) -> dict[str, object]:
    """``{"type": name, field: numpy array, ...}`` for saving (e.g. ``np.savez``)."""
    validate(params)
    out: dict[str, object] = {"type": type_name(params)}
    out.update({k: np.asarray(v, dtype=float) for k, v in params._asdict().items()})
    return out


def from_arrays(arrays: dict[str, object]) -> ControllerParams:
    """Inverse of :func:`to_arrays`; validates keys, shapes and finiteness."""
    if "type" not in arrays:
        raise ValueError("controller arrays lack a 'type' entry")
    name = str(np.asarray(arrays["type"]))
    if name not in _TYPES:
        raise ValueError(f"unknown controller type {name!r}; expected one of {sorted(_TYPES)}")
    cls = _TYPES[name]
    missing = [f for f in cls._fields if f not in arrays]
    if missing:
        raise ValueError(f"{name} controller arrays lack {missing}")
    params = cls(*(np.array(arrays[f], dtype=float) for f in cls._fields))
    validate(params)
    return params


def flatten(params: ControllerParams) -> np.ndarray:
    """Concatenate the trainable entries into a 1-D NumPy vector (for scipy)."""
    validate(params, check_values=False)
    fields = _TRAINABLE[type(params)]
    return np.concatenate([np.ravel(np.asarray(getattr(params, f), dtype=float)) for f in fields])


#: Policy-search range of the controllers' log length-scales: 0.01 to 100 in the units of each
#: input feature (Section 4-1 starts them at 1 and 0.7). Unbounded, an RBF-10 cart-pole search
#: (seed 1) had run four of its five to e^14-e^27 by its fifth iteration: a controller constant
#: in all inputs but one, whose gradient in them vanishes; its 15 trials all cost 37.9-38.9.
LOG_ELL_RANGE = (float(np.log(1e-2)), float(np.log(1e2)))


def search_bounds(params: ControllerParams) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds, one per entry of :func:`flatten`: log length-scales within
    :data:`LOG_ELL_RANGE`, every other entry unbounded (-inf, inf)."""
    validate(params, check_values=False)
    ranges = [LOG_ELL_RANGE if f == "log_ell" else (-np.inf, np.inf) for f in _TRAINABLE[type(params)]]
    sizes = [int(np.size(getattr(params, f))) for f in _TRAINABLE[type(params)]]
    lo, hi = (np.repeat([r[k] for r in ranges], sizes).astype(float) for k in (0, 1))
    return lo, hi


def unflatten(vec: Array, like: ControllerParams) -> ControllerParams:
    """Rebuild params of the same type/shapes as ``like`` from ``vec`` (xp-generic).

    Non-trainable fields (the GP controller's ``log_sn``) are taken from ``like``.
    """
    validate(like, check_values=False)
    xp = xp_of(vec)
    fields = _TRAINABLE[type(like)]
    size = sum(int(np.size(getattr(like, f))) for f in fields)
    if np.shape(vec) != (size,):
        raise ValueError(f"parameter vector must have shape ({size},), got {np.shape(vec)}")
    values, start = {}, 0
    for f in fields:
        shp = np.shape(getattr(like, f))
        cnt = int(np.prod(shp))
        values[f] = xp.reshape(vec[start : start + cnt], shp)
        start += cnt
    return like._replace(**values)

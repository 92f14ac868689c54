"""Tests for controllers.py: Monte Carlo moments, naive point evaluation, persistence, init."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.policy import controllers as C

N_MC = 200_000
Z_TOL = 4.5  # tolerance in sampling standard errors
D, F = 3, 2


def _gaussian(rng: np.random.Generator, scale: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    A = scale * rng.normal(size=(D, D))
    return 0.2 * rng.normal(size=D), A @ A.T + 0.05 * np.eye(D)


def _all_params(rng: np.random.Generator):
    mu0, S0 = np.zeros(D), np.eye(D)
    lin = C.LinearParams(rng.normal(size=(F, D)), rng.normal(size=F))
    rbf = C.init_rbf(6, mu0, S0, F, rng, ell=np.array([1.0, 0.8, 0.7]))
    rbf = rbf._replace(weights=rng.normal(size=rbf.weights.shape))  # larger than the init: stronger test
    gp = C.init_gp_controller(6, mu0, S0, F, rng, ell=np.array([1.0, 0.8, 0.7]), noise_std=0.1)
    gp = gp._replace(targets=rng.normal(size=gp.targets.shape))
    return {"linear": lin, "rbf": rbf, "gp": gp}


def _naive_act(params, x):
    """Loop implementation of Eqs. (3-33), (3-42)/(3-43) and (3-47)..(3-49) for one state."""
    if isinstance(params, C.LinearParams):
        return params.W @ x + params.b
    X = params.centres if isinstance(params, C.RBFParams) else params.inputs
    u = np.zeros(F)
    for a in range(F):
        ell2 = np.exp(2 * params.log_ell[a])
        phi = np.array([np.exp(-0.5 * np.sum((xi - x) ** 2 / ell2)) for xi in X])
        if isinstance(params, C.RBFParams):
            w = params.weights[:, a]
        else:
            K = np.array([[np.exp(-0.5 * np.sum((xi - xj) ** 2 / ell2)) for xj in X] for xi in X])
            w = np.linalg.solve(K + np.exp(2 * params.log_sn[a]) * np.eye(len(X)), params.targets[:, a])
        u[a] = w @ phi
    return u


@pytest.mark.parametrize("kind", ["linear", "rbf", "gp"])
def test_moments_match_monte_carlo(kind):
    rng = np.random.default_rng({"linear": 0, "rbf": 1, "gp": 2}[kind])
    params = _all_params(rng)[kind]
    m, s = _gaussian(rng)
    mo = C.moments(params, m, s)
    x = rng.multivariate_normal(m, s, size=N_MC)
    u = C.act(params, x)
    um, n = u.mean(0), len(u)
    assert np.all(np.abs(mo.mean - um) < Z_TOL * u.std(0) / np.sqrt(n)), (mo.mean, um)
    uc, xc = u - um, x - x.mean(0)
    p = uc[:, :, None] * uc[:, None, :]
    assert np.all(np.abs(mo.cov - p.mean(0)) < Z_TOL * p.std(0) / np.sqrt(n) + 1e-12), (mo.cov, p.mean(0))
    q = xc[:, :, None] * uc[:, None, :]
    assert np.all(np.abs(s @ mo.io - q.mean(0)) < Z_TOL * q.std(0) / np.sqrt(n) + 1e-12)


@pytest.mark.parametrize("kind", ["linear", "rbf", "gp"])
def test_act_matches_naive_loops_single_and_batch(kind):
    rng = np.random.default_rng(3)
    params = _all_params(rng)[kind]
    xs = rng.normal(size=(5, D))
    batch = C.act(params, xs)
    assert batch.shape == (5, F)
    for x, ub in zip(xs, batch):
        np.testing.assert_allclose(C.act(params, x), _naive_act(params, x), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ub, _naive_act(params, x), rtol=1e-10, atol=1e-12)


def test_gp_controller_equals_rbf_with_weights_beta():
    rng = np.random.default_rng(4)
    gp = _all_params(rng)["gp"]
    rbf = C.RBFParams(gp.inputs, C.gp_controller_beta(gp).T, gp.log_ell)
    m, s = _gaussian(rng)
    for a, b in zip(C.moments(gp, m, s), C.moments(rbf, m, s)):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    # deterministic input: zero action variance (Eqs. 3-45, 3-51 have no model-variance term)
    np.testing.assert_allclose(C.moments(gp, m, np.zeros((D, D))).cov, 0.0, atol=1e-12)


def test_jax_gradients_match_finite_differences():
    enable_jax_x64()
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(5)
    params = _all_params(rng)
    m, s = _gaussian(rng)
    w = [rng.normal(size=F), rng.normal(size=(F, F)), rng.normal(size=(D, F))]

    def f(vec, like, m, s):  # numpy or JAX
        mo = C.moments(C.unflatten(vec, like), m, s)
        return (w[0] * mo.mean).sum() + (w[1] * mo.cov).sum() + (w[2] * mo.io).sum()

    for kind in ("gp",):  # the GP controller exercises Eq. (3-49) and the shared gp_moments path
        like = params[kind]
        vec = C.flatten(like)
        grad_f = jax.jit(jax.grad(lambda v, mm, ss, like=like: f(v, like, mm, ss), argnums=(0, 1)))
        g_vec, g_m = grad_f(jnp.asarray(vec), jnp.asarray(m), jnp.asarray(s))
        eps = 1e-5
        for direction, grad, slot in [(rng.normal(size=vec.size), g_vec, 0), (rng.normal(size=D), g_m, 2)]:
            def shifted(h):
                a = [vec, like, m, s]
                a[slot] = a[slot] + h * direction
                return float(f(*a))

            fd = (shifted(eps) - shifted(-eps)) / (2 * eps)
            an = float(np.asarray(grad) @ direction)
            assert abs(an - fd) <= 1e-4 * max(abs(fd), 1e-3), (kind, slot, an, fd)


def test_init_follows_eq_4_1():
    rng = np.random.default_rng(6)
    mu0 = np.array([1.0, -2.0, 0.5])
    S0 = np.diag([0.04, 0.25, 0.01])
    ell = np.array([1.0, 0.7, 0.7])  # original state dim, then sin/cos dims (section 4-1)
    n = 4000
    rbf = C.init_rbf(n, mu0, S0, F, rng, ell=ell)
    gp = C.init_gp_controller(n, mu0, S0, F, rng, ell=ell, noise_std=0.01)
    for centres in (rbf.centres, gp.inputs):  # ~ N(mu0, S0)
        assert np.all(np.abs(centres.mean(0) - mu0) < 4.5 * np.sqrt(np.diag(S0) / n))
        np.testing.assert_allclose(np.cov(centres.T), S0, atol=4.5 * 0.25 * np.sqrt(2 / n))
    for v in (rbf.weights, gp.targets):  # ~ N(0, 0.1^2)
        assert abs(v.std() - 0.1) < 0.005 and abs(v.mean()) < 0.005
    np.testing.assert_allclose(rbf.log_ell, np.log(np.tile(ell, (F, 1))))
    np.testing.assert_allclose(gp.log_sn, np.log(0.01))
    assert C.init_linear(3, F, rng).W.shape == (F, 3)
    assert C.dims(rbf) == (3, F) and C.dims(gp) == (3, F)
    with pytest.raises(ValueError, match="noise_std"):
        C.init_gp_controller(3, mu0, S0, F, rng, noise_std=0.0)
    with pytest.raises(ValueError, match="length-scales"):
        C.init_rbf(3, mu0, S0, F, rng, ell=np.ones(2))


def test_persistence_roundtrip_and_validation():
    rng = np.random.default_rng(7)
    for kind, params in _all_params(rng).items():
        arrays = C.to_arrays(params)
        assert arrays["type"] == kind
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        buf.seek(0)
        with np.load(buf) as loaded:
            back = C.from_arrays(dict(loaded))
        assert type(back) is type(params)
        for a, b in zip(back, params):
            np.testing.assert_array_equal(a, b)
    good = C.to_arrays(_all_params(rng)["rbf"])
    with pytest.raises(ValueError, match="type"):
        C.from_arrays({k: v for k, v in good.items() if k != "type"})
    with pytest.raises(ValueError, match="unknown controller type"):
        C.from_arrays({**good, "type": "mlp"})
    with pytest.raises(ValueError, match="lack"):
        C.from_arrays({k: v for k, v in good.items() if k != "weights"})
    with pytest.raises(ValueError, match="inconsistent"):
        C.from_arrays({**good, "weights": np.zeros((5, F))})
    bad = dict(good)
    bad["centres"] = good["centres"].copy()
    bad["centres"][0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        C.from_arrays(bad)
    with pytest.raises(ValueError, match="state"):
        C.act(_all_params(rng)["gp"], np.zeros(D + 1))


def test_flatten_unflatten():
    rng = np.random.default_rng(8)
    for params in _all_params(rng).values():
        vec = C.flatten(params)
        assert vec.ndim == 1
        back = C.unflatten(vec, params)
        for a, b in zip(back, params):
            np.testing.assert_array_equal(a, b)
        with pytest.raises(ValueError, match="shape"):
            C.unflatten(vec[:-1], params)
    gp = _all_params(rng)["gp"]
    assert C.flatten(gp).size == gp.inputs.size + gp.targets.size + gp.log_ell.size  # log_sn is fixed
    moved = C.unflatten(C.flatten(gp) + 1.0, gp)
    np.testing.assert_array_equal(moved.log_sn, gp.log_sn)


def test_search_bounds_hold_exactly_the_log_length_scales():
    rng = np.random.default_rng(9)
    for params in _all_params(rng).values():
        lo, hi = C.search_bounds(params)
        assert lo.shape == hi.shape == C.flatten(params).shape
        free = np.isneginf(lo) & np.isposinf(hi)
        if not hasattr(params, "log_ell"):  # linear: nothing bounded
            assert free.all()
            continue
        marked = C.unflatten((~free).astype(float), params)
        np.testing.assert_array_equal(marked.log_ell, np.ones_like(params.log_ell))
        assert all(np.all(np.asarray(v) == 0) for k, v in marked._asdict().items() if k not in ("log_ell", "log_sn"))
        assert set(zip(lo[~free], hi[~free])) == {C.LOG_ELL_RANGE}


def test_runtime_modules_do_not_import_jax():
    code = (
        "import sys, numpy as np\n"
        "from ros2_pilco.core.policy import controllers as C\n"
        "from ros2_pilco.core.gp import model, moments, sparse\n"
        "p = C.init_gp_controller(4, np.zeros(2), np.eye(2), 1, np.random.default_rng(0))\n"
        "C.act(p, np.zeros(2)); C.moments(p, np.zeros(2), np.eye(2))\n"
        "assert 'jax' not in sys.modules, 'jax was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_gp_controller_re_expressed_for_a_new_sigma_pi_keeps_its_actions_and_moments():
    """A-PILCO relearning starts from the old controller with σ_ε,π = σ̂: the same β_pi
    (Eq. 3-49), hence the same actions and moments, under the new σ_ε,π. Replacing σ_ε,π
    alone gives a different controller."""
    rng = np.random.default_rng(11)
    gp = C.init_gp_controller(20, np.zeros(D), np.eye(D), F, rng, ell=np.array([1.0, 0.8, 0.7]), noise_std=0.01)
    gp = gp._replace(targets=rng.normal(size=gp.targets.shape))  # a trained-looking controller
    new = C.gp_controller_with_noise(gp, 0.04)
    np.testing.assert_allclose(new.log_sn, np.log(0.04))
    np.testing.assert_array_equal(new.inputs, gp.inputs)
    np.testing.assert_array_equal(new.log_ell, gp.log_ell)
    x = rng.normal(size=(30, D))
    np.testing.assert_allclose(C.act(new, x), C.act(gp, x), rtol=1e-8, atol=1e-9)
    m, s = _gaussian(rng)
    for a, b in zip(C.moments(new, m, s), C.moments(gp, m, s)):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-10)
    only_sn = gp._replace(log_sn=np.full(F, np.log(0.04)))
    assert np.abs(C.act(only_sn, x) - C.act(gp, x)).max() > 0.1  # the naive swap is another controller
    with pytest.raises(ValueError, match="sigma_pi"):
        C.gp_controller_with_noise(gp, 0.0)

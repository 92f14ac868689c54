"""Tests for gp.py (posterior, prediction, jitter), gp_training.py and sparse.py."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.gp.model import GPHyper, GPPosterior, NumericalError, posterior, predict, se_kernel
from ros2_pilco.core.gp.sparse import fitc_nlml, fitc_posterior, make_posterior, optimise_pseudo_inputs

enable_jax_x64()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ros2_pilco.core.gp import training as gp_training  # noqa: E402


def _data(rng: np.random.Generator, n: int = 40, d: int = 3, noise: float = 0.05):
    X = rng.uniform(-2, 2, size=(n, d))
    f = np.column_stack([np.sin(X[:, 0]) + 0.3 * X[:, 1], np.cos(X[:, 1]) * X[:, -1]])
    return X, f + noise * rng.standard_normal(f.shape)


def _hyp(rng: np.random.Generator, e: int, d: int) -> GPHyper:
    return GPHyper(rng.uniform(-0.3, 0.5, (e, d)), rng.uniform(-0.5, 0.5, e), rng.uniform(-3, -1.5, e))


def _naive_kernel(A, B, ell, sf):
    K = np.zeros((len(A), len(B)))
    for i, a in enumerate(A):
        for j, b in enumerate(B):
            K[i, j] = sf**2 * np.exp(-0.5 * np.sum(((a - b) / ell) ** 2))
    return K


# ------------------------------------------------------------------ gp.py
def test_se_kernel_matches_loop():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(7, 3)) + 5.0, rng.normal(size=(4, 3)) + 5.0
    hyp = _hyp(rng, 2, 3)
    K = se_kernel(A, B, hyp.log_ell, hyp.log_sf)
    for a in range(2):
        ref = _naive_kernel(A, B, np.exp(hyp.log_ell[a]), np.exp(hyp.log_sf[a]))
        np.testing.assert_allclose(K[a], ref, rtol=1e-12, atol=1e-14)
    Kaa = se_kernel(A, A, hyp.log_ell, hyp.log_sf)
    sf2 = np.exp(2 * hyp.log_sf)[:, None] * np.ones(7)
    np.testing.assert_array_equal(np.diagonal(Kaa, axis1=1, axis2=2), sf2)


def test_posterior_and_predict_match_dense_formulas():
    rng = np.random.default_rng(1)
    X, Y = _data(rng)
    hyp = _hyp(rng, 2, 3)
    post = posterior(X, Y, hyp)
    xs = rng.uniform(-2, 2, size=(5, 3))
    mean, var = predict(post, xs)
    mean_n, var_n = predict(post, xs, include_noise=True)
    for a in range(2):
        ell, sf, sn = np.exp(hyp.log_ell[a]), np.exp(hyp.log_sf[a]), np.exp(hyp.log_sn[a])
        Kn = _naive_kernel(X, X, ell, sf) + sn**2 * np.eye(len(X))
        Ks = _naive_kernel(X, xs, ell, sf)
        np.testing.assert_allclose(post.beta[a], np.linalg.solve(Kn, Y[:, a]), rtol=1e-9)
        np.testing.assert_allclose(mean[:, a], Ks.T @ np.linalg.solve(Kn, Y[:, a]), rtol=1e-9)  # Eq. (2-32)
        ref_var = sf**2 - np.einsum("ij,ij->j", Ks, np.linalg.solve(Kn, Ks))  # Eq. (2-35)
        np.testing.assert_allclose(var[:, a], ref_var, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(var_n[:, a], ref_var + sn**2, rtol=1e-8)
    m1, v1 = predict(post, xs[2])
    np.testing.assert_allclose(m1, mean[2], rtol=1e-12)
    np.testing.assert_allclose(v1, var[2], rtol=1e-12)


def test_jitter_retry_on_duplicated_inputs(caplog):
    rng = np.random.default_rng(2)
    X = np.repeat(rng.normal(size=(5, 2)), 2, axis=0)  # every input twice
    Y = rng.normal(size=(10, 1))
    hyp = GPHyper(np.zeros((1, 2)), np.zeros(1), np.array([-40.0]))  # sn ~ 4e-18: K singular
    with caplog.at_level(logging.WARNING):
        post = posterior(X, Y, hyp)
    assert "jitter" in caplog.text
    assert np.all(np.isfinite(post.beta)) and np.all(np.isfinite(post.iK))
    mean, var = predict(post, X)
    np.testing.assert_allclose(mean[::2], mean[1::2], rtol=1e-9, atol=1e-12)  # duplicates agree
    assert np.all(var >= 0)
    with pytest.raises(NumericalError, match="not positive definite"):
        posterior(X, Y, hyp, max_jitter=1e-14)
    assert issubclass(NumericalError, ValueError)


def test_bad_inputs_raise():
    rng = np.random.default_rng(3)
    X, Y = _data(rng, n=10)
    hyp = _hyp(rng, 2, 3)
    bad = X.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        posterior(bad, Y, hyp)
    with pytest.raises(ValueError, match="targets"):
        posterior(X, Y[:5], hyp)
    with pytest.raises(ValueError, match="input dims"):
        posterior(X[:, :2], Y, hyp)
    with pytest.raises(ValueError, match="log_sn"):
        posterior(X, Y, hyp._replace(log_sn=np.array([np.inf, 0.0])))
    post = posterior(X, Y, hyp)
    with pytest.raises(ValueError, match="test input"):
        predict(post, np.zeros(2))
    with pytest.raises(ValueError, match="NaN"):
        predict(post, np.array([0.0, np.inf, 0.0]))
    with pytest.raises(ValueError, match="iK is None"):
        predict(post._replace(iK=None), np.zeros(3))


def test_posterior_is_a_jax_pytree():
    rng = np.random.default_rng(4)
    X, Y = _data(rng, n=8)
    post = posterior(X, Y, _hyp(rng, 2, 3))
    leaves = jax.tree_util.tree_leaves(post)
    assert len(leaves) == 6
    out = jax.jit(lambda p: p)(jax.tree_util.tree_map(jnp.asarray, post))
    assert isinstance(out, GPPosterior)
    m_jax, v_jax = jax.jit(predict)(out, jnp.asarray(X[:3]))
    m_np, v_np = predict(post, X[:3])
    np.testing.assert_allclose(np.asarray(m_jax), m_np, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(v_jax), v_np, rtol=1e-8, atol=1e-12)


# ------------------------------------------------------------ gp_training.py
def test_nlml_matches_gaussian_log_density():
    rng = np.random.default_rng(5)
    X, Y = _data(rng, n=25)
    hyp = _hyp(rng, 2, 3)
    val = np.asarray(gp_training.nlml(hyp, X, Y))
    for a in range(2):
        K = se_kernel(X, X, hyp.log_ell[a], hyp.log_sf[a]) + np.exp(2 * hyp.log_sn[a]) * np.eye(25)
        ref = -multivariate_normal(np.zeros(25), K).logpdf(Y[:, a])  # Eq. (2-25)
        np.testing.assert_allclose(val[a], ref, rtol=1e-10)


def test_nlml_gradient_matches_finite_differences():
    rng = np.random.default_rng(6)
    X, Y = _data(rng, n=20)
    hyp = _hyp(rng, 2, 3)
    w = np.array([0.7, 1.3])
    hyp_j = jax.tree_util.tree_map(jnp.asarray, hyp)
    grad = jax.grad(lambda h: jnp.sum(w * gp_training.nlml(h, X, Y)))(hyp_j)

    def f_ref(h):  # independent NumPy/SciPy evaluation of Eq. (2-25)
        total = 0.0
        for a in range(2):
            K = se_kernel(X, X, h.log_ell[a], h.log_sf[a]) + np.exp(2 * h.log_sn[a]) * np.eye(len(X))
            total -= w[a] * multivariate_normal(np.zeros(len(X)), K).logpdf(Y[:, a])
        return total

    eps = 1e-5
    for field in GPHyper._fields:
        base = np.asarray(getattr(hyp, field))
        for idx in np.ndindex(base.shape):
            up, dn = base.copy(), base.copy()
            up[idx] += eps
            dn[idx] -= eps
            fd = (f_ref(hyp._replace(**{field: up})) - f_ref(hyp._replace(**{field: dn}))) / (2 * eps)
            g = float(np.asarray(getattr(grad, field))[idx])
            assert abs(g - fd) <= 1e-4 * max(abs(fd), 1e-2), (field, idx, g, fd)


def test_penalty_is_small_inside_and_steep_outside():
    rng = np.random.default_rng(7)
    X, _ = _data(rng, n=30)
    sd = np.log(np.std(X, axis=0))
    inside = GPHyper(np.tile(sd, (1, 1)), np.zeros(1), np.array([-2.0]))
    assert float(gp_training.penalty(inside, X)[0]) < 1e-10
    long_ell = inside._replace(log_ell=inside.log_ell + np.log(300.0))
    high_snr = inside._replace(log_sn=np.array([-np.log(5000.0)]))
    ok_snr = inside._replace(log_sn=np.array([-np.log(100.0)]))
    assert float(gp_training.penalty(ok_snr, X)[0]) < 1e-3
    assert float(gp_training.penalty(long_ell, X)[0]) > 1e3
    assert float(gp_training.penalty(high_snr, X)[0]) > 1e3


def test_training_batched_equals_one_at_a_time_and_keeps_best():
    rng = np.random.default_rng(8)
    X, Y = _data(rng, n=40, d=2, noise=0.05)
    hyp_b, info_b = gp_training.train_gp(X, Y, rng=np.random.default_rng(0), restarts=1, batched=True)
    hyp_s, info_s = gp_training.train_gp(X, Y, rng=np.random.default_rng(0), restarts=1, batched=False)
    for field in GPHyper._fields:
        np.testing.assert_allclose(getattr(hyp_b, field), getattr(hyp_s, field), atol=2e-3)
    np.testing.assert_allclose(info_b["objective"], info_s["objective"], rtol=1e-6, atol=1e-6)
    for info in (info_b, info_s):
        np.testing.assert_allclose(info["objective"], info["runs"].min(axis=0), rtol=0, atol=0)
        assert info["runs"].shape == (2, 2)
    theta0 = jnp.asarray(gp_training._to_theta(gp_training.init_hyper(X, Y)))
    lsx = jnp.asarray(gp_training._log_std(X))
    init_obj = np.asarray(gp_training._vg_batched(theta0, jnp.asarray(X), jnp.asarray(Y), lsx)[0])
    assert np.all(info_b["objective"] < init_obj)
    assert np.all(np.abs(np.exp(hyp_b.log_sn) / 0.05 - 1) < 0.5)  # recovers the noise level
    # a warm start at the optimum stays there and needs few iterations
    hyp_w, info_w = gp_training.train_gp(X, Y, rng=np.random.default_rng(1), restarts=0, init=hyp_b)
    np.testing.assert_allclose(info_w["objective"], info_b["objective"], rtol=1e-8, atol=1e-8)
    assert np.all(info_w["iterations"] < 10)
    with pytest.raises(ValueError):
        gp_training.train_gp(X, Y[:, :1], rng=np.random.default_rng(1), restarts=0, init=hyp_b)


# ------------------------------------------------------------------ sparse.py
def test_fitc_equals_full_gp_when_pseudo_inputs_are_the_data():
    rng = np.random.default_rng(9)
    X = rng.uniform(-3, 3, size=(15, 2))
    Y = rng.normal(size=(15, 2))
    hyp = GPHyper(np.log(np.full((2, 2), 0.6)), np.zeros(2), np.log([0.1, 0.2]))
    full = posterior(X, Y, hyp)
    sp = fitc_posterior(X, Y, hyp, X, jitter=1e-12)
    xs = rng.uniform(-3, 3, size=(6, 2))
    for (mf, vf), (ms, vs) in [(predict(full, xs), predict(sp, xs))]:
        np.testing.assert_allclose(ms, mf, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(vs, vf, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(sp.beta, full.beta, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(fitc_nlml(X, Y, hyp, X, jitter=1e-12)),
                               np.asarray(gp_training.nlml(hyp, X, Y)), rtol=1e-7)


def test_fitc_matches_dense_fitc_formulas():
    rng = np.random.default_rng(10)
    X, Y = _data(rng, n=30, d=2)
    Z = X[rng.choice(30, 6, replace=False)] + 0.1
    hyp = _hyp(rng, 2, 2)
    sp = fitc_posterior(X, Y, hyp, Z, jitter=1e-8)
    xs = rng.uniform(-2, 2, size=(4, 2))
    mean, var = predict(sp, xs)
    for a in range(2):
        ell, sf, sn = np.exp(hyp.log_ell[a]), np.exp(hyp.log_sf[a]), np.exp(hyp.log_sn[a])
        Kmm = _naive_kernel(Z, Z, ell, sf) + 1e-8 * sf**2 * np.eye(6)
        Kmn, Kms = _naive_kernel(Z, X, ell, sf), _naive_kernel(Z, xs, ell, sf)
        Qnn = Kmn.T @ np.linalg.solve(Kmm, Kmn)
        C = Qnn + np.diag(sf**2 - np.diag(Qnn) + sn**2)  # FITC prior covariance of y
        Qsn = Kms.T @ np.linalg.solve(Kmm, Kmn)
        np.testing.assert_allclose(mean[:, a], Qsn @ np.linalg.solve(C, Y[:, a]), rtol=1e-7)
        ref = sf**2 - np.einsum("ij,ij->i", Qsn, np.linalg.solve(C, Qsn.T).T)
        np.testing.assert_allclose(var[:, a], ref, rtol=1e-7, atol=1e-10)
        ref_nlml = -multivariate_normal(np.zeros(30), C).logpdf(Y[:, a])
        np.testing.assert_allclose(float(fitc_nlml(X, Y, hyp, Z, jitter=1e-8)[a]), ref_nlml, rtol=1e-8)


def test_make_posterior_switches_and_pseudo_input_optimisation_improves():
    rng = np.random.default_rng(11)
    X, Y = _data(rng, n=50, d=2)
    hyp = _hyp(rng, 2, 2)
    full = make_posterior(X, Y, hyp, max_points=50, rng=np.random.default_rng(0))
    assert full.X.shape == (50, 2)
    sp = make_posterior(X, Y, hyp, max_points=8, rng=np.random.default_rng(0))
    assert sp.X.shape == (8, 2) and sp.iK.shape == (2, 8, 8)
    assert all(any(np.allclose(z, x) for x in X) for z in sp.X)  # a subset of the data
    Z, info = optimise_pseudo_inputs(X, Y, hyp, sp.X, max_iter=15)
    assert info["nlml_end"] < info["nlml_start"] - 1e-3
    assert np.isclose(float(np.sum(fitc_nlml(X, Y, hyp, Z))), info["nlml_end"])
    sp_opt = make_posterior(X, Y, hyp, max_points=8, rng=np.random.default_rng(0), optimise=True, max_iter=15)
    np.testing.assert_allclose(sp_opt.X, Z)


# --------------------------------------------- gp_training.py: analytic gradient, lock-step
def _objective_ref(theta: np.ndarray, X: np.ndarray, y: np.ndarray) -> float:
    """Penalised training objective from SciPy's Gaussian log density and the penalty's definition."""
    d = X.shape[1]
    ell, sf, sn = np.exp(theta[:d]), np.exp(theta[d]), np.exp(theta[d + 1])
    K = _naive_kernel(X, X, ell, sf) + (sn**2 + gp_training.TRAIN_JITTER * sf**2) * np.eye(len(X))
    lsx = np.log(np.std(X, axis=0))
    pen = np.sum(((theta[:d] - lsx) / np.log(gp_training.LS_RATIO)) ** 30)
    pen += ((theta[d] - theta[d + 1]) / np.log(gp_training.SNR_MAX)) ** 30
    return -multivariate_normal(np.zeros(len(X)), K).logpdf(y) + pen


def test_analytic_training_gradient_matches_finite_differences_and_autodiff():
    rng = np.random.default_rng(12)
    X, Y = _data(rng, n=30, d=3)
    lsx = gp_training._log_std(X)
    theta = np.column_stack([rng.uniform(-0.5, 0.5, (2, 3)), rng.uniform(-0.3, 0.3, 2), rng.uniform(-3, -1.5, 2)])
    theta[1, 0] = lsx[0] + 1.3 * np.log(gp_training.LS_RATIO)  # penalty active (1.3^30 ~ 2600)
    theta[1, 4] = theta[1, 3] - 1.1 * np.log(gp_training.SNR_MAX)  # SNR penalty active
    vals, grads = gp_training._value_grad(theta, X, Y, lsx)
    eps = 1e-5  # truncation ~eps^2, round-off ~1e-16 |f| cond(K) / eps: both << 1e-6 relative
    for a in range(2):
        assert vals[a] == pytest.approx(_objective_ref(theta[a], X, Y[:, a]), rel=1e-10)
        for j in range(5):
            up, dn = theta[a].copy(), theta[a].copy()
            up[j] += eps
            dn[j] -= eps
            fd = (_objective_ref(up, X, Y[:, a]) - _objective_ref(dn, X, Y[:, a])) / (2 * eps)
            assert abs(grads[a, j] - fd) <= 1e-6 * max(abs(fd), 1.0), (a, j, grads[a, j], fd)
    assert np.abs(gp_training._penalty_grad(theta, lsx)[1, [0, 3, 4]]).min() > 50  # penalty terms exercised
    v_jax, g_jax = gp_training._vg_batched(jnp.asarray(theta), jnp.asarray(X), jnp.asarray(Y), jnp.asarray(lsx))
    np.testing.assert_allclose(vals, np.asarray(v_jax), rtol=1e-11)
    np.testing.assert_allclose(grads, np.asarray(g_jax), rtol=1e-8, atol=1e-8)


def test_analytic_objective_is_nan_where_the_cholesky_fails():
    rng = np.random.default_rng(13)
    X = np.repeat(rng.uniform(-2, 2, (10, 3)), 3, axis=0)  # triplicated inputs, no noise: K singular
    y = rng.normal(size=30)
    val, grad = gp_training._nlml_value_grad(np.array([0.0, 0.0, 0.0, 0.0, -25.0]), X, y, jitter=0.0)
    assert np.isnan(val) and np.all(np.isnan(grad))


def test_training_modes_agree_on_cartpole_data():
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.session import PilcoSession
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("cartpole")
    rng = np.random.default_rng(14)
    # n <= 64 keeps OpenBLAS's potri single-threaded (threaded it is very slow on a loaded machine)
    X, Y = collect_random(PilcoSession(scn, rng=rng), SimulatedSystem(scn, rng), 64)
    hyp_b, info_b = gp_training.train_gp(X, Y, rng=np.random.default_rng(0), restarts=0, max_iter=300)
    hyp_s, info_s = gp_training.train_gp(X, Y, rng=np.random.default_rng(0), restarts=0, max_iter=300,
                                         batched=False)
    assert Y.shape[1] == 4 and info_b["iterations"].shape == (4,) and info_b["converged"].shape == (4,)
    assert np.all(info_b["converged"])
    np.testing.assert_allclose(info_b["objective"], info_s["objective"], rtol=1e-7, atol=1e-6)
    assert np.all(info_b["iterations"] <= 2 * info_s["iterations"] + 5)  # lock step needs no extra iterations
    np.testing.assert_allclose(info_b["nlml"], np.asarray(gp_training.nlml(hyp_b, X, Y)), rtol=1e-9)
    np.testing.assert_allclose(info_b["objective"] - gp_training.penalty(hyp_b, X), info_b["nlml"], rtol=1e-6)

"""Tests for gp_moments.py: Monte Carlo, closed forms, naive loops, finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.gp.model import GPHyper, GPPosterior, posterior, predict
from ros2_pilco.core.gp.moments import gp_moments

enable_jax_x64()
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

N_MC = 200_000
Z_TOL = 4.5  # tolerance in sampling standard errors


def _model(rng: np.random.Generator, n: int = 15, d: int = 3, e: int = 3) -> GPPosterior:
    X = rng.uniform(-1.5, 1.5, size=(n, d))
    Y = np.column_stack([np.sin(X @ rng.normal(size=d)) for _ in range(e)])
    Y = Y + 0.1 * rng.standard_normal((n, e))
    hyp = GPHyper(rng.uniform(-0.2, 0.6, (e, d)), rng.uniform(-0.3, 0.3, e), rng.uniform(-2.5, -1.5, e))
    return posterior(X, Y, hyp)


def _gaussian(rng: np.random.Generator, d: int, scale: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    A = scale * rng.normal(size=(d, d))
    return 0.3 * rng.normal(size=d), A @ A.T + 0.05 * np.eye(d)


def _mc_check(mo, x, y, s):
    """Compare Moments with samples x [N, D], y [N, E] within Z_TOL standard errors."""
    n = len(x)
    ym = y.mean(0)
    se = y.std(0) / np.sqrt(n)
    assert np.all(np.abs(mo.mean - ym) < Z_TOL * se + 1e-12), (mo.mean, ym, se)
    yc, xc = y - ym, x - x.mean(0)
    prod = yc[:, :, None] * yc[:, None, :]
    cov, cov_se = prod.mean(0), prod.std(0) / np.sqrt(n)
    assert np.all(np.abs(mo.cov - cov) < Z_TOL * cov_se + 1e-12), (mo.cov, cov, cov_se)
    cxy = xc[:, :, None] * yc[:, None, :]
    c, c_se = cxy.mean(0), cxy.std(0) / np.sqrt(n)
    assert np.all(np.abs(s @ mo.io - c) < Z_TOL * c_se + 1e-12), (s @ mo.io, c, c_se)


@pytest.mark.parametrize("seed", [0, 1])
def test_moments_match_monte_carlo(seed):
    rng = np.random.default_rng(seed)
    post = _model(rng)
    m, s = _gaussian(rng, 3)
    x = rng.multivariate_normal(m, s, size=N_MC)
    mean, var = predict(post, x)
    # conditionally independent outputs given x: Delta_a = mean_a(x) + sqrt(var_a(x)) eps_a
    y = mean + np.sqrt(var) * rng.standard_normal(mean.shape)
    _mc_check(gp_moments(post, m, s), x, y, s)
    # without the model variance the target is the predictive mean alone
    _mc_check(gp_moments(post, m, s, model_variance=False), x, mean, s)


def test_deterministic_input_reduces_to_prediction_and_gradient():
    rng = np.random.default_rng(2)
    post = _model(rng)
    m = np.array([0.2, -0.4, 0.1])
    mo = gp_moments(post, m, np.zeros((3, 3)))
    mean, var = predict(post, m)
    np.testing.assert_allclose(mo.mean, mean, rtol=1e-12)
    np.testing.assert_allclose(mo.cov, np.diag(var), rtol=1e-9, atol=1e-12)  # Eqs. (2-32), (2-35)
    # for s -> 0, io = inv(s) cov[x, Delta] -> d mean / d x (the Jacobian of Eq. 2-32)
    h = 1e-6
    cols = [(predict(post, m + h * u)[0] - predict(post, m - h * u)[0]) / (2 * h) for u in np.eye(3)]
    jac = np.column_stack(cols)
    np.testing.assert_allclose(mo.io, jac.T, rtol=1e-6, atol=1e-8)


def _naive_moments(post: GPPosterior, m, s):
    """Loop-by-loop Eqs. (3-10)..(3-15), (3-28), with explicit inverses (reference only)."""
    X, beta, iK = post.X, post.beta, post.iK
    e, (n, d) = beta.shape[0], X.shape
    Lam = [np.diag(np.exp(2 * post.log_ell[a])) for a in range(e)]
    sf2 = np.exp(2 * post.log_sf)
    q = np.zeros((e, n))
    mean, io_cov = np.zeros(e), np.zeros((d, e))
    for a in range(e):
        Sinv = np.linalg.inv(s + Lam[a])
        for i in range(n):
            z = X[i] - m
            det = np.linalg.det(s @ np.linalg.inv(Lam[a]) + np.eye(d))
            q[a, i] = sf2[a] / np.sqrt(det) * np.exp(-0.5 * z @ Sinv @ z)  # Eq. (3-13)
            io_cov[:, a] += beta[a, i] * q[a, i] * (s @ Sinv @ z)  # Eq. (3-28)
        mean[a] = beta[a] @ q[a]
    cov = np.zeros((e, e))
    for a in range(e):
        for b in range(e):
            iLa, iLb = np.linalg.inv(Lam[a]), np.linalg.inv(Lam[b])
            R = s @ (iLa + iLb) + np.eye(d)
            Q = np.zeros((n, n))
            for i in range(n):
                for j in range(n):
                    za, zb = X[i] - m, X[j] - m
                    ka = sf2[a] * np.exp(-0.5 * za @ iLa @ za)
                    kb = sf2[b] * np.exp(-0.5 * zb @ iLb @ zb)
                    z = iLa @ za + iLb @ zb
                    expo = 0.5 * z @ np.linalg.solve(R, s) @ z
                    Q[i, j] = ka * kb / np.sqrt(np.linalg.det(R)) * np.exp(expo)  # Eq. (3-15)
            cov[a, b] = beta[a] @ Q @ beta[b] - mean[a] * mean[b]
            if a == b:
                cov[a, a] += sf2[a] - np.trace(iK[a] @ Q)
    return mean, cov, io_cov


def test_matches_naive_loops():
    rng = np.random.default_rng(3)
    post = _model(rng, n=6, d=3, e=2)
    m, s = _gaussian(rng, 3)
    mo = gp_moments(post, m, s)
    mean, cov, io_cov = _naive_moments(post, m, s)
    np.testing.assert_allclose(mo.mean, mean, rtol=1e-10)
    np.testing.assert_allclose(mo.cov, cov, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(s @ mo.io, io_cov, rtol=1e-9, atol=1e-12)


def test_jax_gradients_match_finite_differences():
    rng = np.random.default_rng(4)
    post = _model(rng, n=8, d=3, e=2)
    m, s = _gaussian(rng, 3)
    w = [rng.normal(size=2), rng.normal(size=(2, 2)), rng.normal(size=(3, 2))]

    def f(post, m, s):  # works for numpy and JAX arguments alike
        mo = gp_moments(post, m, s)
        return (w[0] * mo.mean).sum() + (w[1] * mo.cov).sum() + (w[2] * mo.io).sum()

    args = (jax.tree_util.tree_map(jnp.asarray, post), jnp.asarray(m), jnp.asarray(s))
    value, grads = jax.jit(jax.value_and_grad(f, argnums=(0, 1, 2)))(*args)
    np.testing.assert_allclose(float(value), float(f(post, m, s)), rtol=1e-12)  # jax == numpy

    def directional(i, field, direction, eps=1e-5):
        """Central difference of the NumPy evaluation along ``direction``."""

        def shifted(h):
            a = [post, m, s]
            if field is None:
                a[i] = a[i] + h * direction
            else:
                a[i] = a[i]._replace(**{field: getattr(a[i], field) + h * direction})
            return float(f(*a))

        return (shifted(eps) - shifted(-eps)) / (2 * eps)

    def sym(a):
        return a + np.swapaxes(a, -1, -2)

    cases = [(1, None, rng.normal(size=3), grads[1]), (2, None, sym(rng.normal(size=(3, 3))), grads[2])]
    for field in ("X", "beta", "iK", "log_ell", "log_sf"):
        v = rng.normal(size=np.shape(getattr(post, field)))
        cases.append((0, field, sym(v) if field == "iK" else v, getattr(grads[0], field)))
    for i, field, v, g in cases:
        fd = directional(i, field, v)
        an = float(np.sum(np.asarray(g) * v))
        assert abs(an - fd) <= 1e-4 * max(abs(fd), 1e-3), (i, field, an, fd)


def test_bad_inputs_raise():
    rng = np.random.default_rng(5)
    post = _model(rng)
    m, s = _gaussian(rng, 3)
    with pytest.raises(ValueError, match="input mean"):
        gp_moments(post, m[:2], s)
    with pytest.raises(ValueError, match="input covariance"):
        gp_moments(post, m, s[:2])
    bad = s.copy()
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        gp_moments(post, m, bad)
    with pytest.raises(ValueError, match="iK is None"):
        gp_moments(post._replace(iK=None), m, s)
    assert gp_moments(post._replace(iK=None), m, s, model_variance=False).cov.shape == (3, 3)

"""Tests of the measured one-step residuals and their noise gain (core/apilco/residuals.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from ros2_pilco.core.apilco.residuals import (
    feature_jacobian,
    increment_jacobian,
    mean_and_input_jacobian,
    normalised,
    one_step,
)
from ros2_pilco.core.gp.model import GPHyper, GPPosterior, posterior, predict, se_kernel
from ros2_pilco.core.prediction.features import StateLayout

DT = 0.1


def _linear_system() -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of G(s) = 1/(s^2 + s + 1), state [x, x_dot] (Eq. (4-3))."""
    a = np.array([[0.0, 1.0], [-1.0, -1.0]])
    b = np.array([[0.0], [1.0]])
    m = expm(np.block([[a, b], [np.zeros((1, 3))]]) * DT)
    return m[:2, :2], m[:2, 2:]


def _fit_linear_gp(rng: np.random.Generator) -> tuple[GPPosterior, np.ndarray, np.ndarray]:
    ad, bd = _linear_system()
    x = rng.uniform(-1.5, 1.5, size=(150, 2))
    u = rng.uniform(-1.5, 1.5, size=(150, 1))
    y = x @ (ad - np.eye(2)).T + u @ bd.T  # increments, Eq. (3-4)
    hyp = GPHyper(np.full((2, 3), np.log(4.0)), np.log(np.std(y, axis=0) * 4), np.full(2, np.log(1e-4)))
    return posterior(np.hstack([x, u]), y, hyp), ad, bd


def _random_posterior(rng: np.random.Generator, d_in: int, e: int, n: int = 25) -> GPPosterior:
    return GPPosterior(rng.normal(size=(n, d_in)), rng.normal(size=(e, n)), None,
                       np.log(rng.uniform(0.6, 2.0, size=(e, d_in))), np.log(rng.uniform(0.5, 1.5, e)),
                       np.full(e, np.log(0.01)))


def test_mean_matches_gp_predict_and_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    post, _, _ = _fit_linear_gp(rng)
    z = rng.uniform(-1, 1, size=(7, 3))
    np.testing.assert_allclose(mean_and_input_jacobian(post, z)[0], predict(post, z)[0], rtol=1e-10, atol=1e-12)
    # gradient on a well-conditioned posterior (the fitted one has huge, cancelling beta)
    post = _random_posterior(rng, 3, 2)
    mean, grad = mean_and_input_jacobian(post, z)
    h = 1e-6
    for j in range(3):
        dz = np.zeros(3)
        dz[j] = h
        fd = (mean_and_input_jacobian(post, z + dz)[0] - mean_and_input_jacobian(post, z - dz)[0]) / (2 * h)
        np.testing.assert_allclose(grad[:, :, j], fd, rtol=1e-6, atol=1e-8)


def test_increment_jacobian_through_sin_cos_matches_finite_differences():
    rng = np.random.default_rng(2)
    lay = StateLayout(3, (1,))  # [v, angle, w] -> features [v, w, sin, cos]
    post = _random_posterior(rng, lay.feature_dim + 1, 3)
    y = rng.normal(size=(5, 3)) * [1.0, 3.0, 1.0]
    u = rng.normal(size=(5, 1))
    _, jac = increment_jacobian(post, lay, y, u)
    h = 1e-6
    for k in range(3):
        dy = np.zeros(3)
        dy[k] = h
        fd = (increment_jacobian(post, lay, y + dy, u)[0] - increment_jacobian(post, lay, y - dy, u)[0]) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], fd, rtol=1e-6, atol=1e-8)
    fj = feature_jacobian(lay, y)
    assert fj.shape == (5, 4, 3) and np.allclose(fj[:, 2, 1], np.cos(y[:, 1]))


def test_linear_gp_fit_recovers_the_system():
    post, ad, bd = _fit_linear_gp(np.random.default_rng(3))
    lay = StateLayout(2)
    y = np.random.default_rng(4).uniform(-1, 1, size=(50, 2))
    u = np.random.default_rng(5).uniform(-1, 1, size=(50, 1))
    mu, jac = increment_jacobian(post, lay, y, u)
    np.testing.assert_allclose(mu, y @ (ad - np.eye(2)).T + u @ bd.T, atol=2e-4)
    np.testing.assert_allclose(jac, np.broadcast_to(ad - np.eye(2), jac.shape), atol=2e-3)


def _monte_carlo(post, lay, step, x, u, sigma, rng, chunk=10_000):
    """Normalised and raw residual second moments over measured transitions of ``step``."""
    raw2 = np.zeros(lay.state_dim)
    norm2 = np.zeros(lay.state_dim)
    for s in range(0, x.shape[0], chunk):
        xs, us = x[s:s + chunk], u[s:s + chunk]
        y_prev = xs + sigma * rng.standard_normal(xs.shape)
        y_next = step(xs, us) + sigma * rng.standard_normal(xs.shape)
        _, r, g = one_step(post, lay, y_prev, us, y_next)
        raw2 += np.sum(r**2, axis=0)
        norm2 += np.sum(normalised(r, g) ** 2, axis=0)
    return raw2 / x.shape[0], norm2 / x.shape[0]


@pytest.mark.parametrize("sigma", [0.01, 0.04])
def test_normalised_residual_variance_is_sigma_squared_for_a_fitted_linear_system(sigma):
    rng = np.random.default_rng(6)
    post, ad, bd = _fit_linear_gp(rng)
    lay = StateLayout(2)
    n = 100_000
    x = rng.uniform(-1, 1, size=(n, 2))
    u = rng.uniform(-1, 1, size=(n, 1))
    raw, norm = _monte_carlo(post, lay, lambda xs, us: xs @ ad.T + us @ bd.T, x, u, sigma, rng)
    # E[r^2] = sigma^2 g per sample; the relative sampling error of a mean of n
    # chi^2_1-like terms is sqrt(2/n) = 0.45 %, so 5 % covers it plus the fit error.
    np.testing.assert_allclose(norm / sigma**2, 1.0, atol=0.05)
    g_exact = 1.0 + np.sum(ad**2, axis=1)  # J = A_d - I for a linear system
    np.testing.assert_allclose(raw / sigma**2, g_exact, rtol=0.05)
    assert np.all(raw / sigma**2 > 1.8)  # the raw residual is NOT the noise (thesis B-2 assumption)


def test_normalised_residual_variance_with_an_angle_state():
    """True dynamics = the GP mean itself (a known, exact model) on a state with an angle."""
    rng = np.random.default_rng(7)
    lay = StateLayout(2, (1,))  # [theta_dot, theta]
    post = _random_posterior(rng, lay.feature_dim + 1, 2, n=30)
    post = post._replace(beta=0.05 * post.beta)  # moderate dynamics: |J| ~ 0.1
    n, sigma = 100_000, 0.01

    def step(xs, us):
        k = se_kernel(post.X, lay.gp_inputs(xs, us), post.log_ell, post.log_sf)
        return xs + np.einsum("en,enm->me", post.beta, k)

    x = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-np.pi, np.pi, n)])
    u = rng.uniform(-1, 1, size=(n, 1))
    raw, norm = _monte_carlo(post, lay, step, x, u, sigma, rng)
    np.testing.assert_allclose(norm / sigma**2, 1.0, atol=0.05)
    assert np.all(raw / sigma**2 > 1.5)


def test_single_sample_shapes_and_bad_input():
    post, _, _ = _fit_linear_gp(np.random.default_rng(8))
    lay = StateLayout(2)
    pred, r, g = one_step(post, lay, np.zeros(2), np.zeros(1), np.ones(2))
    assert pred.shape == r.shape == g.shape == (2,) and np.all(g >= 1)
    np.testing.assert_allclose(r, 1.0 - pred)
    with pytest.raises(ValueError, match="NaN"):
        one_step(post, lay, np.array([np.nan, 0.0]), np.zeros(1), np.zeros(2))
    with pytest.raises(ValueError, match="must be"):
        one_step(post, lay, np.zeros(3), np.zeros(1), np.zeros(3))
    with pytest.raises(ValueError, match="increments"):
        one_step(post, StateLayout(1), np.zeros(1), np.zeros(2), np.zeros(1))

"""Tests for ros2_pilco.core.prediction.saturation: sine saturation and its exact moments (Section 3-3-2)."""

from __future__ import annotations

import numpy as np
import pytest

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.prediction.saturation import saturate, saturation_moments
from tests.core.mc import assert_cross_cov as _assert_cross_cov
from tests.core.mc import assert_mean as _assert_mean

N_MC = 200_000
Z = 5.0  # tolerance in standard errors (seeded, so deterministic)




def _cases():
    rng = np.random.default_rng(5)
    a = rng.standard_normal((3, 3))
    v = rng.standard_normal(3)
    return [
        ("F=1", np.array([0.4]), np.array([[0.3]]), 10.0),
        ("F=1 wide", np.array([-1.2]), np.array([[2.5]]), 3.0),
        ("F=2 correlated", np.array([0.3, -0.8]), np.array([[0.5, 0.35], [0.35, 0.4]]), np.array([2.0, 5.0])),
        ("F=3 full", rng.standard_normal(3), a @ a.T / 3, 1.5),
        ("F=3 rank one", rng.standard_normal(3), 0.5 * np.outer(v, v), np.array([1.0, 2.0, 3.0])),
    ]


@pytest.mark.parametrize("name,m,s,u_max", _cases(), ids=[c[0] for c in _cases()])
def test_moments_match_monte_carlo(name, m, s, u_max):
    rng = np.random.default_rng(len(name) + 100 * m.shape[0])
    pi = rng.multivariate_normal(m, s, size=N_MC, method="eigh")
    u = saturate(pi, u_max)
    out = saturation_moments(m, s, u_max)
    f = m.shape[0]
    assert out.mean.shape == (f,) and out.cov.shape == (f, f) and out.io.shape == (f, f)
    _assert_mean(u, out.mean)
    _assert_cross_cov(u, u, out.cov)
    _assert_cross_cov(pi, u, s @ out.io)


def test_single_input_matches_thesis_closed_form():
    mu, v, um = 0.6, 0.2, 4.0
    out = saturation_moments(np.array([mu]), np.array([[v]]), um)
    mean = um * (9 * np.exp(-v / 2) * np.sin(mu) + np.exp(-9 * v / 2) * np.sin(3 * mu)) / 8  # (3-57)
    io = um * (9 * np.exp(-v / 2) * np.cos(mu) + 3 * np.exp(-9 * v / 2) * np.cos(3 * mu)) / 8  # (3-66)
    np.testing.assert_allclose(out.mean, [mean], rtol=1e-14)
    np.testing.assert_allclose(out.io, [[io]], rtol=1e-14)


def test_state_action_covariance_chains_through_io():
    """cov[x, u] = cov[x, pi] @ io for jointly Gaussian (x, pi), Eq. (3-65)."""
    rng = np.random.default_rng(8)
    a = rng.standard_normal((5, 5))
    joint = a @ a.T / 5  # x: first 3, pi: last 2
    mj = rng.standard_normal(5)
    out = saturation_moments(mj[3:], joint[3:, 3:], 2.0)
    xs = rng.multivariate_normal(mj, joint, size=N_MC)
    _assert_cross_cov(xs[:, :3], saturate(xs[:, 3:], 2.0), joint[:3, 3:] @ out.io)


def test_point_version_equals_moments_at_zero_covariance():
    m = np.array([0.3, -2.0, 1.4])
    out = saturation_moments(m, np.zeros((3, 3)), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(out.mean, saturate(m, np.array([1.0, 2.0, 3.0])), rtol=1e-14)
    np.testing.assert_array_equal(out.cov, 0.0)
    # io at zero covariance is the derivative S'(m)
    h = 1e-6
    deriv = (saturate(m + h, [1.0, 2.0, 3.0]) - saturate(m - h, [1.0, 2.0, 3.0])) / (2 * h)
    np.testing.assert_allclose(np.diag(out.io), deriv, rtol=1e-7)


def test_saturate_shape_and_bounds():
    x = np.linspace(-10, 10, 2001)
    u = saturate(x[:, None], 3.0)[:, 0]
    assert np.all(np.abs(u) <= 3.0 + 1e-12)
    np.testing.assert_allclose(saturate(np.array([np.pi / 2, -np.pi / 2]), 3.0), [3.0, -3.0], rtol=1e-15)
    inner = x[np.abs(x) <= np.pi / 2]
    assert np.all(np.diff(saturate(inner, 1.0)) > 0)  # monotone on [-pi/2, pi/2]


@pytest.mark.parametrize(
    "m,s,u_max,msg",
    [
        (np.zeros(2), np.eye(2), 0.0, "positive"),
        (np.zeros(2), np.eye(2), np.array([1.0, 2.0, 3.0]), "u_max"),
        (np.zeros(2), np.eye(3), 1.0, "covariance"),
        (np.array([np.nan, 0.0]), np.eye(2), 1.0, "NaN"),
    ],
)
def test_bad_inputs_raise(m, s, u_max, msg):
    with pytest.raises(ValueError, match=msg):
        saturation_moments(m, s, u_max)


def test_saturate_rejects_nan():
    with pytest.raises(ValueError, match="NaN"):
        saturate(np.array([np.nan]), 1.0)


def test_jax_gradients_match_finite_differences():
    enable_jax_x64()
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(2)
    m0 = np.array([0.3, -0.5])
    s0 = np.array([[0.4, 0.1], [0.1, 0.2]])
    um = np.array([2.0, 3.0])
    w1, w2, w3 = rng.standard_normal(2), rng.standard_normal((2, 2)), rng.standard_normal((2, 2))

    def f(m, s, u_max):
        o = saturation_moments(m, s, u_max)
        return (o.mean * w1).sum() + (o.cov * w2).sum() + (o.io * w3).sum()

    gm, gs, gu = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(jnp.asarray(m0), jnp.asarray(s0), jnp.asarray(um))
    h = 1e-6
    for _ in range(3):
        dm, b, du = rng.standard_normal(2), rng.standard_normal((2, 2)), rng.standard_normal(2)
        ds = b + b.T
        fd = f(m0 + h * dm, s0 + h * ds, um + h * du) - f(m0 - h * dm, s0 - h * ds, um - h * du)
        fd /= 2 * h
        ad = float(np.dot(gm, dm) + np.sum(np.asarray(gs) * ds) + np.dot(gu, du))
        assert abs(ad - fd) <= 1e-4 * max(abs(fd), 1e-8)

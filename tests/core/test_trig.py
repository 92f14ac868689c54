"""Tests for ros2_pilco.core.prediction.trig: exact sin/cos moments of Gaussian angles (Appendix A-1)."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.prediction.trig import augment, augment_point, trig_moments
from tests.core.mc import assert_cross_cov as _assert_cross_cov
from tests.core.mc import assert_mean as _assert_mean

N_MC = 200_000
Z = 5.0  # tolerance in standard errors (seeded, so deterministic)


def _random_cov(rng: np.random.Generator, d: int, scale: float) -> np.ndarray:
    a = rng.standard_normal((d, d))
    return scale * (a @ a.T) / d


def _cases() -> list[tuple[str, np.ndarray, np.ndarray, tuple[int, ...]]]:
    rng = np.random.default_rng(1)
    v = rng.standard_normal(4)
    return [
        ("one angle", rng.standard_normal(4), _random_cov(rng, 4, 0.5), (3,)),
        ("two correlated angles", rng.standard_normal(4), _random_cov(rng, 4, 1.0), (1, 3)),
        ("large variance", rng.standard_normal(3), _random_cov(rng, 3, 4.0), (0, 2)),
        ("rank one", rng.standard_normal(4), 0.3 * np.outer(v, v), (0, 3)),
        ("tiny variance", rng.standard_normal(4), 1e-8 * np.eye(4), (2, 3)),
    ]


def _samples(rng, m, s, n=N_MC):
    return rng.multivariate_normal(m, s, size=n, method="eigh")


def _trig_samples(x, idx):
    a = x[:, list(idx)]
    return np.stack([np.sin(a), np.cos(a)], axis=-1).reshape(len(x), 2 * len(idx))




@pytest.mark.parametrize("name,m,s,idx", _cases(), ids=[c[0] for c in _cases()])
def test_trig_moments_match_monte_carlo(name, m, s, idx):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    x = _samples(rng, m, s)
    y = _trig_samples(x, idx)
    out = trig_moments(m, s, idx)
    assert out.mean.shape == (2 * len(idx),)
    assert out.cov.shape == (2 * len(idx), 2 * len(idx))
    assert out.io.shape == (len(m), 2 * len(idx))
    _assert_mean(y, out.mean)
    _assert_cross_cov(y, y, out.cov)
    _assert_cross_cov(x, y, s @ out.io)  # cov[x, trig] = s @ io (Eq.)


def test_single_angle_matches_appendix_closed_forms():
    mu, var = 0.7, 0.3
    out = trig_moments(np.array([mu]), np.array([[var]]), (0,))
    es, ec = np.exp(-var / 2) * np.sin(mu), np.exp(-var / 2) * np.cos(mu)
    ess = 0.5 * (1 - np.exp(-2 * var) * np.cos(2 * mu))
    ecc = 0.5 * (1 + np.exp(-2 * var) * np.cos(2 * mu))
    esc = 0.5 * np.exp(-2 * var) * np.sin(2 * mu)
    np.testing.assert_allclose(out.mean, [es, ec], rtol=1e-14)
    expected = np.array([[ess - es**2, esc - es * ec], [esc - es * ec, ecc - ec**2]])
    np.testing.assert_allclose(out.cov, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.io, [[ec, -es]], rtol=1e-14)


def test_augment_is_the_joint_of_state_and_trig():
    rng = np.random.default_rng(7)
    m, s = rng.standard_normal(4), _random_cov(rng, 4, 0.8)
    mf, sf = augment(m, s, (1, 3))
    t = trig_moments(m, s, (1, 3))
    np.testing.assert_array_equal(mf[:4], m)
    np.testing.assert_array_equal(mf[4:], t.mean)
    np.testing.assert_array_equal(sf[:4, :4], s)
    np.testing.assert_allclose(sf[:4, 4:], s @ t.io)
    np.testing.assert_allclose(sf, sf.T, atol=1e-15)
    assert np.linalg.eigvalsh(sf).min() > -1e-12  # a true joint covariance is PSD
    x = _samples(rng, m, s)
    full = np.concatenate([x, _trig_samples(x, (1, 3))], axis=1)
    _assert_cross_cov(full, full, sf)


def test_augment_without_angles_is_identity():
    m, s = np.array([1.0, 2.0]), np.eye(2)
    mf, sf = augment(m, s, ())
    np.testing.assert_array_equal(mf, m)
    np.testing.assert_array_equal(sf, s)


def test_point_version_equals_moments_at_zero_covariance():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((5, 4)) * 3
    pts = augment_point(x, (1, 3))
    assert pts.shape == (5, 8)
    for row, p in zip(x, pts):
        mf, sf = augment(row, np.zeros((4, 4)), (1, 3))
        np.testing.assert_allclose(mf, p, rtol=1e-14, atol=1e-15)
        np.testing.assert_array_equal(sf, 0.0)
    np.testing.assert_allclose(augment_point(x[0], (1, 3)), pts[0])
    np.testing.assert_allclose(pts[:, 4:6], np.c_[np.sin(x[:, 1]), np.cos(x[:, 1])])


@pytest.mark.parametrize(
    "m,s,idx,msg",
    [
        (np.zeros(3), np.eye(3), (3,), "out of range"),
        (np.zeros(3), np.eye(3), (1, 1), "distinct"),
        (np.zeros(3), np.eye(2), (0,), "covariance"),
        (np.zeros((3, 1)), np.eye(3), (0,), "1-D"),
        (np.array([0.0, np.nan, 0.0]), np.eye(3), (0,), "NaN"),
        (np.zeros(3), np.full((3, 3), np.inf), (0,), "NaN"),
    ],
)
def test_bad_inputs_raise(m, s, idx, msg):
    with pytest.raises(ValueError, match=msg):
        trig_moments(m, s, idx)


def test_augment_point_rejects_nan():
    with pytest.raises(ValueError, match="NaN"):
        augment_point(np.array([0.0, np.nan]), (1,))


def test_jax_gradients_match_finite_differences():
    enable_jax_x64()
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(11)
    m0, s0 = rng.standard_normal(4), _random_cov(rng, 4, 0.7)
    idx = (1, 3)
    wm, wc, wi = rng.standard_normal(4), rng.standard_normal((4, 4)), rng.standard_normal((4, 4))

    def f(m, s):
        mf, sf = augment(m, s, idx)
        t = trig_moments(m, s, idx)
        return (t.mean * wm).sum() + (t.cov * wc).sum() + (t.io * wi).sum() + sf.sum() + mf.sum()

    gm, gs = jax.jit(jax.grad(f, argnums=(0, 1)))(jnp.asarray(m0), jnp.asarray(s0))
    np.testing.assert_allclose(float(f(jnp.asarray(m0), jnp.asarray(s0))), f(m0, s0), rtol=1e-13)
    h = 1e-6
    for _ in range(3):
        dm = rng.standard_normal(4)
        b = rng.standard_normal((4, 4))
        ds = b + b.T
        fd = (f(m0 + h * dm, s0 + h * ds) - f(m0 - h * dm, s0 - h * ds)) / (2 * h)
        ad = float(np.dot(np.asarray(gm), dm) + np.sum(np.asarray(gs) * ds))
        assert abs(ad - fd) <= 1e-4 * max(abs(fd), 1e-8)


def test_widely_spread_angles_give_finite_moments_and_gradients():
    """Late in a rollout an angle's variance can reach hundreds of rad^2 (seen in cart-pole
    learning): the moments must tend to those of a uniform angle, not overflow to NaN."""
    enable_jax_x64()
    import jax
    import jax.numpy as jnp

    m = np.array([0.3, 2.0])
    s = np.array([[800.0, 700.0], [700.0, 733.0]])
    t = trig_moments(m, s, [0, 1])
    assert np.all(np.isfinite(t.cov)) and np.all(np.isfinite(t.io)) and np.all(np.isfinite(t.mean))
    np.testing.assert_allclose(np.diag(t.cov), 0.5, atol=1e-12)  # var of sin/cos of a uniform angle
    g = jax.grad(lambda s_: jnp.sum(trig_moments(jnp.asarray(m), s_, [0, 1]).cov))(jnp.asarray(s))
    assert np.all(np.isfinite(np.asarray(g)))

"""Tests for ros2_pilco.core.sim.noise: zero-mean noise models and σ schedules (Chapters 6, 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from ros2_pilco.core.sim.noise import (
    GaussianNoise,
    NoiseSchedule,
    SaltPepperNoise,
    SkewNormalNoise,
    StudentTNoise,
    make_noise,
)

N_MC = 200_000
Z = 5.0  # tolerance in standard errors (seeded, so deterministic)


def _assert_mean_var(x: np.ndarray, var: float) -> None:
    """Column-wise: sample mean 0 and E[x^2] = var, each within Z standard errors."""
    n = x.shape[0]
    assert np.all(np.abs(x.mean(axis=0)) <= Z * x.std(axis=0) / np.sqrt(n))
    sq = x**2
    tol = Z * sq.std(axis=0) / np.sqrt(n) + 1e-9 * np.asarray(var)  # 1e-9: degenerate (constant) x^2
    assert np.all(np.abs(sq.mean(axis=0) - var) <= tol)


def test_gaussian_per_state_sigma():
    sig = np.array([0.01, 0.04, 0.0, 1.0])
    x = make_noise("gaussian", sig).sample(np.random.default_rng(0), (N_MC, 4))
    assert x.shape == (N_MC, 4)
    _assert_mean_var(x[:, [0, 1, 3]], sig[[0, 1, 3]] ** 2)
    np.testing.assert_array_equal(x[:, 2], 0.0)
    assert stats.kstest(x[:, 1] / 0.04, "norm").pvalue > 1e-3


@pytest.mark.parametrize("alpha", [-8.0, -2.0, 0.0, 3.0, 10.0])
def test_skew_normal_moments_and_distribution(alpha):
    sigma = 0.02
    noise = make_noise("skew_normal", sigma, alpha=alpha)
    x = noise.sample(np.random.default_rng(1), N_MC)
    _assert_mean_var(x[:, None], sigma**2)
    z3 = (x / sigma) ** 3  # E[(x/σ)^3] is the skewness since mean 0, variance σ²
    ref = float(stats.skewnorm.stats(alpha, moments="s"))
    assert noise.skewness == pytest.approx(ref, abs=1e-12)
    assert abs(z3.mean() - ref) <= Z * z3.std() / np.sqrt(N_MC)
    if alpha != 0:
        assert np.sign(z3.mean()) == np.sign(alpha)
    # distribution check against scipy's skew-normal with location/scale from Eq. (6-4)
    d = alpha / math.sqrt(1 + alpha**2)
    omega = sigma / math.sqrt(1 - 2 * d**2 / math.pi)
    xi = -omega * d * math.sqrt(2 / math.pi)
    assert stats.kstest(x, stats.skewnorm(alpha, loc=xi, scale=omega).cdf).pvalue > 1e-3


@pytest.mark.parametrize("nu", [3.0, 10.0, math.inf])
def test_student_t_variance_and_distribution(nu):
    sigma = 0.01
    noise = make_noise("student_t", sigma, nu=nu)
    x = noise.sample(np.random.default_rng(2), N_MC)
    expected = sigma**2 * (nu / (nu - 2) if math.isfinite(nu) else 1.0)
    assert float(noise.variance) == pytest.approx(expected)
    if nu > 4:  # finite fourth moment -> standard error of the variance exists
        _assert_mean_var(x[:, None], expected)
    dist = stats.t(nu) if math.isfinite(nu) else stats.norm
    se_median = sigma / (2 * dist.pdf(0.0) * np.sqrt(N_MC))
    assert abs(np.median(x)) <= Z * se_median  # symmetric about 0
    cdf = dist.cdf
    assert stats.kstest(x / sigma, cdf).pvalue > 1e-3


def test_student_t_allows_small_dof():
    noise = make_noise("student_t", 0.01, nu=1.5)
    assert math.isinf(float(noise.variance))
    x = noise.sample(np.random.default_rng(3), 1000)
    assert np.all(np.isfinite(x))


def test_salt_pepper_support_probability_and_variance():
    sigma, a = 0.01, 0.05
    noise = make_noise("salt_pepper", sigma, a=a)
    x = noise.sample(np.random.default_rng(4), N_MC)
    assert set(np.unique(x)) <= {-a, 0.0, a}
    p = sigma**2 / (2 * a**2)  # Eq. (6-10)
    assert float(noise.p) == pytest.approx(p)
    se = math.sqrt(p * (1 - p) / N_MC)
    assert abs(np.mean(x == a) - p) <= Z * se
    assert abs(np.mean(x == -a) - p) <= Z * se
    _assert_mean_var(x[:, None], sigma**2)


def test_salt_pepper_per_state_and_at_a_equal_sigma():
    noise = make_noise("salt_pepper", [0.01, 0.02], a=0.02)
    x = noise.sample(np.random.default_rng(5), (N_MC, 2))
    assert set(np.unique(x[:, 1])) <= {-0.02, 0.02}  # a = σ: p = 1/2, never zero
    _assert_mean_var(x, np.array([0.01, 0.02]) ** 2)


def test_sigma_override_and_shapes():
    noise = make_noise("gaussian", 0.01)
    rng = np.random.default_rng(6)
    assert noise.sample(rng, 4).shape == (4,)
    assert noise.sample(rng, (3, 2)).shape == (3, 2)
    x = noise.sample(rng, (N_MC, 1), sigma=0.5)
    _assert_mean_var(x, 0.25)
    with pytest.raises(ValueError, match="broadcast"):
        noise.sample(rng, 3, sigma=[0.1, 0.2])
    with pytest.raises(ValueError, match="sigma"):
        noise.sample(rng, 3, sigma=-0.1)
    with pytest.raises(ValueError, match="Generator"):
        noise.sample(np.random, 3)
    sp = make_noise("salt_pepper", 0.01, a=0.05)
    with pytest.raises(ValueError, match=">= sigma"):
        sp.sample(rng, 3, sigma=0.1)


def test_same_seed_same_samples():
    for noise in (
        GaussianNoise(0.1),
        SkewNormalNoise(0.1, alpha=2.0),
        StudentTNoise(0.1, nu=4.0),
        SaltPepperNoise(0.1, a=0.3),
    ):
        a = noise.sample(np.random.default_rng(9), 10)
        b = noise.sample(np.random.default_rng(9), 10)
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "kind,sigma,params,msg",
    [
        ("laplace", 0.01, {}, "unknown noise kind 'laplace'"),
        ("gaussian", 0.01, {"alpha": 1.0}, r"unknown parameters \['alpha'\]"),
        ("skew_normal", 0.01, {}, r"needs parameters \['alpha'\]"),
        ("student_t", 0.01, {"nu": 0.0}, "nu must be > 0"),
        ("student_t", 0.01, {"nu": float("nan")}, "nu must be > 0"),
        ("salt_pepper", 0.05, {"a": 0.01}, ">= sigma"),
        ("salt_pepper", 0.01, {}, r"needs parameters \['a'\]"),
        ("gaussian", -0.01, {}, "sigma must be finite and >= 0"),
        ("gaussian", float("inf"), {}, "sigma must be finite"),
        ("skew_normal", 0.01, {"alpha": float("inf")}, "alpha must be finite"),
    ],
)
def test_make_noise_rejects_bad_specs(kind, sigma, params, msg):
    with pytest.raises(ValueError, match=msg):
        make_noise(kind, sigma, **params)


def test_schedule_from_string_steps():
    s = NoiseSchedule.parse("0.01,60:0.04")
    assert s.sigma_at(0.0) == 0.01 and s.sigma_at(-5.0) == 0.01
    assert s.sigma_at(59.99) == 0.01
    assert s.sigma_at(60.0) == 0.04 and s.sigma_at(1e4) == 0.04
    assert s.sigma_at(600 * 0.1) == 0.04 and s.sigma_at(59.99999999999) == 0.04  # rounding of t0 + k dt
    np.testing.assert_array_equal(s.sigma_at(np.array([0.0, 59.0, 61.0])), [0.01, 0.01, 0.04])
    assert NoiseSchedule.parse(s.to_spec()) == s


@pytest.mark.parametrize(
    "spec",
    [
        [[0, 0.01], [60, 0.04], [120, 0.02]],
        [{"t": 0, "sigma": 0.01}, {"time": 60, "sigma": 0.04}, {"t": 120, "sigma": 0.02}],
        ["0:0.01", "60:0.04", "120:0.02"],
        [0.01, "60:0.04", [120, 0.02]],
        "0.01, 60:0.04, 120:0.02",
    ],
)
def test_schedule_from_yaml_style_lists(spec):
    s = NoiseSchedule.parse(spec)
    np.testing.assert_array_equal(s.sigma_at(np.array([10.0, 60.0, 100.0, 130.0])), [0.01, 0.04, 0.04, 0.02])


def test_schedule_constant_and_number():
    assert NoiseSchedule.parse(0.03).sigma_at(1e6) == 0.03
    assert NoiseSchedule.constant(0.02).sigma_at(-1.0) == 0.02


@pytest.mark.parametrize(
    "spec",
    ["", "0.01,,60:0.04", "abc", "0.01,60:-0.1", "0.01,60:0.02,30:0.03", "0.01,0.02", "0.01,60:0.02:3",
     [], [{"t": 1, "sigma": 0.1, "x": 2}], [[0, 0.01], [0, 0.02]], {"sigma": 0.1}, "0.01,nan:0.02"],
)
def test_schedule_rejects_bad_specs(spec):
    with pytest.raises(ValueError):
        NoiseSchedule.parse(spec)

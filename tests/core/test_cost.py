"""Tests for ros2_pilco.core.prediction.cost: saturating cost and its Gaussian expectation (Section 3-3-3)."""

from __future__ import annotations

import numpy as np
import pytest

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.prediction.cost import CostSpec, cartpole_cost, expected_cost, point_cost, quadratic_target_cost
from ros2_pilco.core.prediction.trig import augment

N_MC = 200_000
Z = 5.0  # tolerance in standard errors (seeded, so deterministic)


def _assert_mc_mean_var(c: np.ndarray, mean: float, var: float) -> None:
    n = len(c)
    se_mean = c.std() / np.sqrt(n)
    assert abs(c.mean() - mean) <= Z * se_mean + 1e-12
    dev2 = (c - c.mean()) ** 2
    se_var = dev2.std() / np.sqrt(n)
    assert abs(dev2.mean() - var) <= Z * se_var + 1e-12


def _tip_cost(x: np.ndarray, width: float, l: float) -> np.ndarray:  # noqa: E741
    """Independent reference: squared distance of the pole tip to the upright tip (3-69)."""
    tip_x = x[..., 0] + l * np.sin(x[..., 3])
    tip_y = -l * np.cos(x[..., 3])
    d2 = tip_x**2 + (tip_y - l) ** 2
    return 1.0 - np.exp(-d2 / (2 * width**2))


def test_cartpole_point_cost_is_tip_distance():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 4)) * [1.0, 1.0, 1.0, 3.0]
    spec = cartpole_cost(width=0.25, l=0.5)
    np.testing.assert_allclose(point_cost(spec, x), _tip_cost(x, 0.25, 0.5), rtol=1e-12, atol=1e-15)
    assert point_cost(spec, np.array([0.0, 3.0, -2.0, np.pi])) == pytest.approx(0.0, abs=1e-15)
    assert point_cost(spec, np.zeros(4)) == pytest.approx(1 - np.exp(-1.0 / (2 * 0.25**2)))


def test_cartpole_weight_matches_thesis_matrix():
    spec = cartpole_cost(width=0.25, l=0.5)
    l = 0.5  # noqa: E741
    t_inv = np.zeros((6, 6))
    t_inv[0, 0], t_inv[0, 4], t_inv[4, 0], t_inv[4, 4], t_inv[5, 5] = 1, l, l, l**2, l**2
    np.testing.assert_allclose(spec.inv_t, t_inv / 0.25**2)  # Eq. (3-71)
    assert spec.state_dim == 4 and spec.angle_idx == (3,)
    np.testing.assert_array_equal(spec.target[[0, 4, 5]], [0, 0, -1])  # Eq. (4-12)


def _exact_cases():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((3, 3))
    v = rng.standard_normal(3)
    spec3 = quadratic_target_cost([1.0, None, -0.5], weights=[1.0, 0.0, 2.0], width=0.8)
    full = rng.standard_normal((3, 3))
    spec_full = CostSpec(target=rng.standard_normal(3), weight=full @ full.T, width=1.3)
    return [
        ("second order", quadratic_target_cost([1.0, 0.0]), np.array([0.8, 0.1]), np.diag([0.02, 0.05])),
        ("diag weights", spec3, rng.standard_normal(3), a @ a.T / 3),
        ("full weight", spec_full, rng.standard_normal(3), 0.5 * a @ a.T),
        ("rank one", spec_full, rng.standard_normal(3), 0.3 * np.outer(v, v)),
    ]


@pytest.mark.parametrize("name,spec,m,s", _exact_cases(), ids=[c[0] for c in _exact_cases()])
def test_expected_cost_matches_monte_carlo(name, spec, m, s):
    """Without angles Eq. (3-73) is exact: compare with the cost of Gaussian samples."""
    rng = np.random.default_rng(len(name))
    x = rng.multivariate_normal(m, s, size=N_MC, method="eigh")
    mean, var = expected_cost(spec, m, s)
    _assert_mc_mean_var(point_cost(spec, x), float(mean), float(var))


def test_expected_cost_with_angles_is_exact_for_the_augmented_gaussian():
    """With angles the cost is the exact expectation under the moment-matched N(m_full, s_full)."""
    rng = np.random.default_rng(4)
    spec = cartpole_cost(width=0.5, l=0.5)
    m = np.array([0.1, 0.0, 0.2, 2.8])
    a = rng.standard_normal((4, 4))
    s = 0.05 * a @ a.T
    mz, sz = augment(m, s, (3,))
    z = rng.multivariate_normal(mz, sz, size=N_MC, method="eigh")
    flat = CostSpec(target=spec.target, weight=spec.weight, width=spec.width)  # no augmentation
    mean, var = expected_cost(spec, m, s)
    _assert_mc_mean_var(point_cost(flat, z), float(mean), float(var))


def test_expected_cost_with_angles_approximates_true_expectation_for_small_spread():
    """Sanity: for small covariances moment matching is close to the true E[c] (not exact)."""
    rng = np.random.default_rng(6)
    spec = cartpole_cost()
    m = np.array([0.05, 0.0, 0.0, np.pi - 0.1])
    s = np.diag([1e-3, 1e-3, 1e-3, 2e-3])
    x = rng.multivariate_normal(m, s, size=N_MC)
    mean, _ = expected_cost(spec, m, s)
    assert abs(float(mean) - point_cost(spec, x).mean()) < 5e-3


def test_point_cost_equals_expected_cost_at_zero_covariance():
    rng = np.random.default_rng(9)
    spec = cartpole_cost()
    for x in rng.standard_normal((5, 4)):
        mean, var = expected_cost(spec, x, np.zeros((4, 4)))
        assert float(mean) == pytest.approx(float(point_cost(spec, x)), rel=1e-12, abs=1e-15)
        assert float(var) == pytest.approx(0.0, abs=1e-15)
    batch = rng.standard_normal((7, 4))
    np.testing.assert_allclose(point_cost(spec, batch), [point_cost(spec, b) for b in batch])


def test_quadratic_target_cost_ignores_dont_care_dimensions():
    spec = quadratic_target_cost([1.0, None], width=0.5)
    assert point_cost(spec, np.array([1.0, 123.0])) == 0.0
    assert point_cost(spec, np.array([1.5, -7.0])) == pytest.approx(1 - np.exp(-0.5 * 0.25 / 0.25))


def test_quadratic_target_cost_with_angle_augmentation():
    spec = quadratic_target_cost([None, None, 0.0, -1.0], width=1.0, angle_idx=(1,))  # pendulum up
    assert spec.state_dim == 2
    assert point_cost(spec, np.array([0.0, np.pi])) == pytest.approx(0.0, abs=1e-15)
    assert point_cost(spec, np.array([0.0, 0.0])) == pytest.approx(1 - np.exp(-2.0))


@pytest.mark.parametrize(
    "kwargs,msg",
    [
        (dict(target=[1.0, None], weights=np.eye(2)), "don't-care"),
        (dict(target=[None, None]), "no dimension"),
        (dict(target=[1.0, 0.0], weights=[1.0, 1.0, 1.0]), "length"),
        (dict(target=[1.0, 0.0], width=0.0), "width"),
        (dict(target=[1.0, 0.0, 0.0], angle_idx=(1,)), "out of range"),
        (dict(target=[1.0, 0.0], angle_idx=(0,)), "Dz"),
    ],
)
def test_quadratic_target_cost_rejects_bad_specs(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        quadratic_target_cost(**kwargs)


@pytest.mark.parametrize(
    "weight,msg",
    [
        (np.array([[1.0, 1.0], [0.0, 1.0]]), "symmetric"),
        (np.diag([1.0, -1.0]), "semi-definite"),
        (np.eye(3), r"\[2, 2\]"),
    ],
)
def test_cost_spec_rejects_bad_weight(weight, msg):
    with pytest.raises(ValueError, match=msg):
        CostSpec(target=np.zeros(2), weight=weight)


def test_expected_cost_rejects_bad_inputs():
    spec = cartpole_cost()
    with pytest.raises(ValueError, match="dimension"):
        expected_cost(spec, np.zeros(6), np.eye(6))
    with pytest.raises(ValueError, match="NaN"):
        expected_cost(spec, np.array([0.0, 0.0, np.nan, 0.0]), np.eye(4))
    with pytest.raises(ValueError, match="NaN"):
        point_cost(spec, np.array([0.0, 0.0, np.inf, 0.0]))


def test_jax_gradients_match_finite_differences():
    enable_jax_x64()
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(12)
    spec = cartpole_cost()
    m0 = np.array([0.1, -0.2, 0.3, 2.5])
    a = rng.standard_normal((4, 4))
    s0 = 0.05 * a @ a.T

    def f(m, s):
        mean, var = expected_cost(spec, m, s)
        return mean + 3.0 * var

    gm, gs = jax.jit(jax.grad(f, argnums=(0, 1)))(jnp.asarray(m0), jnp.asarray(s0))
    h = 1e-6
    for _ in range(3):
        dm, b = rng.standard_normal(4), rng.standard_normal((4, 4))
        ds = b + b.T
        fd = (f(m0 + h * dm, s0 + h * ds) - f(m0 - h * dm, s0 - h * ds)) / (2 * h)
        ad = float(np.dot(gm, dm) + np.sum(np.asarray(gs) * ds))
        assert abs(ad - fd) <= 1e-4 * max(abs(fd), 1e-8)

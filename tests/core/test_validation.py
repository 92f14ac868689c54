"""Tests of GP model validation: VAF (Eq. 7-8) and the residual test (section 7-2-2)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from ros2_pilco.core.apilco.validation import residual_report, residual_test, vaf


def test_vaf_perfect_prediction_is_100() -> None:
    y = np.random.default_rng(0).standard_normal((200, 4))
    np.testing.assert_allclose(vaf(y, y), 100.0)


def test_vaf_zero_predictor_on_zero_mean_data_is_zero() -> None:
    y = np.random.default_rng(1).standard_normal((1000, 3))
    np.testing.assert_allclose(vaf(y, np.zeros_like(y)), 0.0, atol=1e-12)


def test_vaf_matches_naive_loop_and_accepts_1d() -> None:
    rng = np.random.default_rng(2)
    y = rng.standard_normal((50, 2)) * [1.0, 3.0] + [2.0, -1.0]
    yh = y + rng.standard_normal((50, 2)) * [0.3, 0.1]
    expected = []
    for d in range(2):
        e = [y[t, d] - yh[t, d] for t in range(50)]
        me, my = sum(e) / 50, sum(y[:, d]) / 50
        ve = sum((v - me) ** 2 for v in e) / 50
        vy = sum((v - my) ** 2 for v in y[:, d]) / 50
        expected.append((1 - ve / vy) * 100)
    np.testing.assert_allclose(vaf(y, yh), expected, rtol=1e-12)
    np.testing.assert_allclose(vaf(y[:, 0], yh[:, 0]), expected[:1], rtol=1e-12)


def test_vaf_monte_carlo_signal_plus_noise() -> None:
    rng = np.random.default_rng(3)
    a = rng.standard_normal(100000)
    y = a + 0.5 * rng.standard_normal(100000)
    # Expected 100 * (1 - 0.25 / 1.25) = 80 %; SE of the ratio ~ 0.2 * sqrt(2/n) * 2 -> 0.18 pp.
    assert vaf(y, a)[0] == pytest.approx(80.0, abs=0.6)


@pytest.mark.parametrize("y,yh", [
    (np.zeros((10, 2)), np.zeros((10, 3))),
    (np.ones((10, 2)), np.zeros((10, 2))),  # constant y: var[y] = 0
    (np.array([[np.nan, 1.0], [2.0, 3.0]]), np.zeros((2, 2))),
    (np.zeros((1, 2)), np.zeros((1, 2))),
])
def test_vaf_rejects_bad_input(y: np.ndarray, yh: np.ndarray) -> None:
    with pytest.raises(ValueError):
        vaf(y, yh)


def test_residual_test_accepts_correct_sigma_and_rejects_4x_off() -> None:
    eps = np.random.default_rng(4).standard_normal((1000, 4)) * 0.01  # Fig. 7-4 setting
    assert all(t.p_value > 0.01 for t in residual_test(eps, 0.01))
    assert all(t.p_value < 1e-6 for t in residual_test(eps, 0.04))  # Fig. 7-5 mismatch
    assert all(t.p_value < 1e-6 for t in residual_test(eps, 0.0025))
    assert all(t.p_value < 1e-6 for t in residual_test(eps * 4, 0.01))


def test_residual_test_is_calibrated_under_the_null() -> None:
    rng = np.random.default_rng(5)
    n_rep, alpha = 2000, 0.05
    p = np.array([residual_test(rng.standard_normal(100) * 0.02, 0.02)[0].p_value
                  for _ in range(n_rep)])
    se = math.sqrt(alpha * (1 - alpha) / n_rep)
    assert abs(np.mean(p < alpha) - alpha) < 4 * se


def test_residual_histogram_matches_bin_probabilities() -> None:
    n, sigma = 100000, 0.01
    eps = np.random.default_rng(6).standard_normal(n) * sigma
    (t,) = residual_test(eps, sigma, bins=40)
    widths = np.diff(t.bin_edges)
    assert np.sum(t.density * widths) == pytest.approx(1.0, abs=1e-12)
    centres = 0.5 * (t.bin_edges[:-1] + t.bin_edges[1:])
    np.testing.assert_allclose(t.model_density, np.exp(-0.5 * (centres / sigma) ** 2)
                               / (sigma * math.sqrt(2 * math.pi)), rtol=1e-12)
    prob = np.diff(stats.norm.cdf(t.bin_edges, scale=sigma))  # exact bin probabilities
    counts = t.density * widths * n
    # Conditional on the (data-dependent) outer edges, bins are ~binomial; 5 SE per bin.
    assert np.all(np.abs(counts - n * prob) < 5 * np.sqrt(n * prob * (1 - prob)) + 2)
    assert t.std == pytest.approx(sigma, rel=0.01) and abs(t.mean) < 5 * sigma / math.sqrt(n)


def test_residual_report_flags_a_model_error_that_vaf_misses() -> None:
    """Thesis section 7-2-3: large state variation keeps VAF high despite a model error."""
    rng = np.random.default_rng(7)
    signal = rng.standard_normal((1000, 4)) * [1.0, 2.0, 5.0, 3.0]
    y = signal + rng.standard_normal((1000, 4)) * 0.01
    yhat = signal.copy()
    yhat[:, 2] -= 0.02 + 0.01 * np.sin(np.arange(1000) / 5)  # theta_dot model error
    rep = residual_report(y, yhat, 0.01)
    assert rep["n_samples"] == 1000 and len(rep["histograms"]) == 4
    assert min(rep["vaf_percent"]) > 99.9
    assert rep["consistent"] == [True, True, False, True]
    assert rep["residual_mean"][2] == pytest.approx(0.02, abs=0.002)
    json.dumps(rep)  # plain Python types only


@pytest.mark.parametrize("kwargs", [
    {"sigma": 0.0}, {"sigma": -0.01}, {"sigma": [0.01, 0.01]}, {"sigma": np.nan},
    {"alpha": 0.0}, {"alpha": 1.5}, {"bins": 0},
])
def test_residual_report_rejects_bad_parameters(kwargs: dict) -> None:
    y = np.random.default_rng(8).standard_normal((20, 3))
    args = {"sigma": 0.01, **kwargs}
    with pytest.raises(ValueError):
        residual_report(y, np.zeros_like(y), **args)


def test_residual_test_rejects_non_finite_residuals() -> None:
    eps = np.zeros((10, 2))
    eps[3, 1] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        residual_test(eps, 0.01)

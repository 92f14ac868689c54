"""Monte Carlo assertions shared by the moment-matching tests (tolerances in standard errors)."""

from __future__ import annotations

import numpy as np

Z = 5.0  # tolerance in standard errors (tests are seeded, so deterministic)


def assert_mean(samples: np.ndarray, mean: np.ndarray, z: float = Z) -> None:
    """Sample mean of ``samples`` [N, P] vs ``mean`` [P], each entry within z standard errors."""
    se = samples.std(axis=0) / np.sqrt(len(samples))
    assert np.all(np.abs(samples.mean(axis=0) - mean) <= z * se + 1e-12)


def assert_cross_cov(a: np.ndarray, b: np.ndarray, cov: np.ndarray, z: float = Z) -> None:
    """Sample cov[a, b] ([P, Q]) vs ``cov``, each entry within z standard errors."""
    da = a - a.mean(axis=0)
    db = b - b.mean(axis=0)
    prod = da[:, :, None] * db[:, None, :]
    se = prod.std(axis=0) / np.sqrt(len(a))
    assert np.all(np.abs(prod.mean(axis=0) - cov) <= z * se + 1e-12)

"""Tests for lbfgs_batched.py: lock-stepped independent L-BFGS runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from ros2_pilco.core.gp.lbfgs_batched import minimise_batched


def _rosenbrock(x: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rosenbrock shifted by c (minimum 0 at x = c + 1); x, c: [k, P] -> ([k], [k, P])."""
    u = x - c
    r1, r2 = u[:, 1:] - u[:, :-1] ** 2, 1.0 - u[:, :-1]
    f = np.sum(100.0 * r1**2 + r2**2, axis=1)
    g = np.zeros_like(u)
    g[:, :-1] += -400.0 * u[:, :-1] * r1 - 2.0 * r2
    g[:, 1:] += 200.0 * r1
    return f, g


def _shifted_problems(b: int, p: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    shifts = rng.normal(size=(b, p))
    start = np.where(np.arange(p) % 2 == 0, -1.2, 1.0)  # the classic start, perturbed per problem
    return shifts, shifts + start + rng.uniform(0.0, 1.5, (b, 1)) * rng.normal(size=(b, p))


def test_rosenbrock_per_problem_matches_scipy_and_only_running_problems_are_evaluated():
    shifts, x0 = _shifted_problems(6, 4, seed=0)
    calls = []

    def fvg(x, idx):
        calls.append(np.array(idx))
        assert x.shape == (len(idx), 4)
        return _rosenbrock(x, shifts[idx])

    res = minimise_batched(fvg, x0, max_iter=2000)
    assert all(res.converged) and set(res.status) <= {"gtol", "ftol"}
    np.testing.assert_allclose(res.x, shifts + 1.0, atol=1e-6)
    assert res.rounds == len(calls) == res.evaluations.max()
    for a in range(6):
        ref = minimize(lambda x: _rosenbrock(x[None], shifts[a:a + 1]), x0[a], jac=True, method="L-BFGS-B",
                       options={"maxiter": 2000, "ftol": 1e-12, "gtol": 1e-7})
        assert res.fun[a] <= ref.fun + 1e-12  # same quality as a separate SciPy run (both ~0)
        assert res.evaluations[a] == sum(a in c for c in calls)  # frozen once done
        assert res.evaluations[a] <= 3 * ref.nfev
    assert len(set(res.iterations)) > 1  # the problems progress at their own pace


def test_batch_gives_exactly_the_solo_results():
    shifts, x0 = _shifted_problems(4, 2, seed=1)
    res = minimise_batched(lambda x, idx: _rosenbrock(x, shifts[idx]), x0, max_iter=500)
    for a in range(4):
        solo = minimise_batched(lambda x, idx: _rosenbrock(x, shifts[a:a + 1]), x0[a:a + 1], max_iter=500)
        np.testing.assert_array_equal(solo.x[0], res.x[a])  # no coupling between the problems
        assert solo.iterations[0] == res.iterations[a] and solo.status[0] == res.status[a]


def test_quadratic_known_minimum_and_box_bounds():
    rng = np.random.default_rng(2)
    b, p = 5, 6
    q = rng.normal(size=(b, p, p))
    A = q @ np.swapaxes(q, 1, 2) + 0.1 * np.eye(p)  # SPD, condition up to ~1e3
    c = rng.normal(size=(b, p))

    def quad(x, idx):
        r = x - c[idx]
        g = np.einsum("kij,kj->ki", A[idx], r)
        return 0.5 * np.einsum("ki,ki->k", r, g), g

    res = minimise_batched(quad, np.zeros((b, p)), max_iter=500)
    assert all(res.converged)
    np.testing.assert_allclose(res.x, c, atol=1e-6)

    # separable quadratic in a box: the minimiser is the centre clipped to the box
    w = rng.uniform(0.5, 20.0, (b, p))
    centre = 2.0 * rng.normal(size=(b, p))

    def box(x, idx):
        r = x - centre[idx]
        return 0.5 * np.sum(w[idx] * r * r, axis=1), w[idx] * r

    res = minimise_batched(box, np.zeros((b, p)), bounds=(-1.0, 1.0), max_iter=500)
    assert np.any(np.abs(centre) > 1.0) and all(res.converged)
    np.testing.assert_allclose(res.x, np.clip(centre, -1.0, 1.0), atol=1e-7)
    assert np.all(np.abs(res.x) <= 1.0)


def test_non_finite_region_is_a_rejected_step_and_does_not_affect_other_problems():
    # problem 0: (x - 2)^2 but NaN for x >= 1 (like a failed Cholesky), so it must stop below 1;
    # problem 1: an ordinary quadratic; problem 2: NaN already at its start.
    target = np.array([2.0, -3.0, 0.0])

    def fvg(x, idx):
        r = x - target[idx, None]
        f, g = np.sum(r * r, axis=1), 2.0 * r
        nan = ((idx == 0) & (x[:, 0] >= 1.0)) | (idx == 2)
        return np.where(nan, np.nan, f), np.where(nan[:, None], np.nan, g)

    res = minimise_batched(fvg, np.array([[0.0], [0.0], [0.0]]), max_iter=100)
    assert 0.999 < res.x[0, 0] < 1.0 and res.fun[0] == pytest.approx((res.x[0, 0] - 2.0) ** 2)  # f(0) = 4
    assert res.status[0] in ("ftol", "line_search")
    assert res.status[1] == "gtol" and abs(res.x[1, 0] + 3.0) < 1e-8
    assert res.status[2] == "non_finite_start" and res.fun[2] == np.inf and not res.converged[2]
    assert res.iterations[2] == 0 and res.evaluations[2] == 1
    solo = minimise_batched(lambda x, idx: fvg(x, idx + 1), np.zeros((1, 1)), max_iter=100)
    np.testing.assert_array_equal(solo.x[0], res.x[1])


def test_iteration_limit_and_bad_input():
    shifts, x0 = _shifted_problems(3, 2, seed=3)
    res = minimise_batched(lambda x, idx: _rosenbrock(x, shifts[idx]), x0, max_iter=3)
    assert list(res.iterations) == [3, 3, 3] and res.status == ("max_iter",) * 3 and not any(res.converged)
    f0, _ = _rosenbrock(x0, shifts)
    assert np.all(res.fun < f0)  # every accepted step decreases f
    with pytest.raises(ValueError, match="finite"):
        minimise_batched(lambda x, idx: _rosenbrock(x, shifts[idx]), np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match=r"\[B, P\]"):
        minimise_batched(lambda x, idx: _rosenbrock(x, shifts[idx]), np.zeros(2))
    with pytest.raises(ValueError, match="max_iter"):
        minimise_batched(lambda x, idx: _rosenbrock(x, shifts[idx]), x0, max_iter=0)


def test_round_off_floor_stops_as_converged_without_wasting_evaluations():
    # a quadratic with 1e-9 relative "round-off" noise: gtol = 1e-7 is unreachable in the noise,
    # the run must stop on ftol (predicted decrease below the resolution), not burn line searches
    rng = np.random.default_rng(4)
    c = rng.normal(size=(3, 4))

    def noisy(x, idx):
        r = x - c[idx]
        wobble = 1e-9 * np.sin(1e7 * x.sum(axis=1))
        return 500.0 + np.sum(r * r, axis=1) + 500.0 * wobble, 2.0 * r + 1e-6 * np.cos(1e7 * x)

    res = minimise_batched(noisy, np.zeros((3, 4)), max_iter=200, max_backtracks=20)
    assert all(res.converged) and set(res.status) == {"ftol"}
    np.testing.assert_allclose(res.x, c, atol=1e-5)
    assert res.evaluations.max() <= 8  # 12-14 when backtracking into the noise

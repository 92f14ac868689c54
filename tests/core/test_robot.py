"""Pure robot-side logic: learning-clock indices, settling, the initial-distribution test."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from ros2_pilco.core.robot.sampling import INITIAL_STATE_CONFIDENCE, History, Settler, due_samples, initial_state_check

DT = 100_000_000


def test_due_samples_are_those_whose_time_has_come_and_a_late_tick_takes_all_it_owes() -> None:
    t0 = 5
    assert list(due_samples(t0 + DT - 1_000_000, t0, DT, 0, 10)) == [1]  # 1 ms early: within the margin
    assert list(due_samples(t0 + DT - 3_000_000, t0, DT, 0, 10)) == []  # 3 ms early: not yet
    assert list(due_samples(t0 + DT + 90_000_000, t0, DT, 0, 10)) == [1]  # late, but sample 2 is not due
    assert list(due_samples(t0 + 4 * DT + 10, t0, DT, 1, 10)) == [2, 3, 4]  # a late tick catches up
    assert list(due_samples(t0 + 4 * DT, t0, DT, 4, 10)) == []  # taken already
    assert list(due_samples(t0 + 30 * DT, t0, DT, 4, 10)) == list(range(21, 31))  # too late: a gap


def test_history_holds_the_newest_value_at_or_before_a_time() -> None:
    h = History(maxlen=3)
    assert h.at(10) is None and h.newest() is None
    for t, v in ((10, "a"), (20, "b"), (15, "c"), (40, "d")):
        h.add(t, v)
    assert len(h) == 3 and h.at(19) is None  # (10, "a") dropped by maxlen
    assert h.at(20) == (20, "c") and h.at(39) == (20, "c") and h.at(1000) == (40, "d")  # "c" tagged 20


def test_history_mean_weights_each_held_value_by_how_long_it_was_in_force() -> None:
    h = History(maxlen=10)
    assert h.mean_over(0, 100) is None
    h.add(0, [1.0, 0.0])
    h.add(100, [3.0, 10.0])  # the next step's command, 0 % into the step [100, 200]
    h.add(230, [-1.0, 0.0])  # arrives 30 % into the step [200, 300]
    np.testing.assert_allclose(h.mean_over(0, 100), [1.0, 0.0])
    np.testing.assert_allclose(h.mean_over(100, 200), [3.0, 10.0])
    np.testing.assert_allclose(h.mean_over(200, 300), [0.3 * 3.0 + 0.7 * -1.0, 3.0])
    np.testing.assert_allclose(h.mean_over(50, 150), [2.0, 5.0])
    assert h.mean_over(-10, 100) is None  # nothing held at the start


def test_settler_needs_a_full_window_within_tolerance_on_the_checked_states() -> None:
    s = Settler([0.05, None], window=4)
    for x in (0.5, 0.2, 0.01, 0.02, 0.0):
        s.add(np.array([x, 100 * x]))
    assert not s.settled  # 0.2 still in the window
    s.add(np.array([0.03, -7.0]))  # the unchecked state may do anything
    assert s.settled
    np.testing.assert_allclose(s.spread()[0], 0.03)
    s.clear()
    assert not s.settled and np.isnan(s.spread()).all()
    with pytest.raises(ValueError, match="at least one state"):
        Settler([None, None], window=3)
    with pytest.raises(ValueError, match="window must be >= 2"):
        Settler([0.1], window=1)
    with pytest.raises(ValueError, match="state must have 2 entries"):
        Settler([0.1, 0.1], window=3).add(np.zeros(3))


def test_initial_state_check_is_a_calibrated_chi_square_test_of_the_measured_distribution() -> None:
    rng = np.random.default_rng(3)
    mu0, sigma0, noise = np.array([0.0, 1.0, 0.0]), np.diag([0.1, 0.2, 0.05]) ** 2, 0.01
    cov = sigma0 + noise**2 * np.eye(3)
    ys = rng.multivariate_normal(mu0, cov, size=20000)
    results = [initial_state_check(y, mu0, sigma0, noise) for y in ys]
    rate = 1 - np.mean([ok for ok, _ in results])
    assert abs(rate - (1 - INITIAL_STATE_CONFIDENCE)) < 0.0008, rate  # 0.1 % flagged, s.e. 0.02 %
    d2 = np.array([d for _, d in results]) ** 2
    assert abs(np.mean(d2) - 3.0) < 0.05  # E[chi^2_3] = 3
    ok, d = initial_state_check(mu0 + np.array([0.5, 0.0, 0.0]), mu0, sigma0, noise)
    assert not ok and d == pytest.approx(0.5 / np.sqrt(0.01 + 1e-4), rel=1e-6)
    assert d**2 > chi2.ppf(INITIAL_STATE_CONFIDENCE, 3)


def test_a_direction_without_variance_admits_only_round_off() -> None:
    mu0, sigma0 = np.zeros(2), np.diag([0.01, 0.0])
    assert initial_state_check(np.array([0.1, 0.0]), mu0, sigma0, 0.0)[0]
    assert not initial_state_check(np.array([0.0, 1e-3]), mu0, sigma0, 0.0)[0]
    assert not initial_state_check(np.array([np.nan, 0.0]), mu0, sigma0, 0.0)[0]

"""Dataset: recording, slicing and GP training data (Eq. 3-4 targets, Eq. 4-11 inputs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ros2_pilco.core.storage.dataset import Dataset, gp_inputs, input_dim


def _trial(rng: np.random.Generator, h: int, d: int, f: int) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(size=(h + 1, d)) * 3.0, rng.uniform(-10, 10, size=(h, f))


def _naive(trials, angle_idx):
    """Reference built element by element from the thesis' definitions."""
    xs, ys = [], []
    for obs, act in trials:
        for t in range(act.shape[0]):
            row = [obs[t, i] for i in range(obs.shape[1]) if i not in angle_idx]
            for a in angle_idx:
                row += [math.sin(obs[t, a]), math.cos(obs[t, a])]  # Eq. (4-11) / (A-2)
            row += list(act[t])
            xs.append(row)
            ys.append([obs[t + 1, i] - obs[t, i] for i in range(obs.shape[1])])  # Eq. (3-4)
    return np.array(xs), np.array(ys)


@pytest.mark.parametrize("d, f, angle_idx", [
    (4, 1, (3,)),  # cart-pole [x, x_dot, theta_dot, theta]
    (2, 1, ()),  # second-order system
    (1, 1, ()),  # first-order system
    (2, 1, (1,)),  # pendulum [theta_dot, theta]
    (5, 2, (4, 0)),  # two angles, given out of order, two actions
])
def test_training_data_matches_naive_loop(d: int, f: int, angle_idx: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    trials = [_trial(rng, h, d, f) for h in (7, 1, 12)]
    ds = Dataset(d, f, dt=0.1)
    for obs, act in trials:
        ds.add_trial(obs, act)
    x, y = ds.training_data(angle_idx)
    xr, yr = _naive(trials, angle_idx)
    assert x.shape == (20, input_dim(d, f, len(angle_idx))) and y.shape == (20, d)
    np.testing.assert_allclose(x, xr, rtol=0, atol=1e-15)
    np.testing.assert_allclose(y, yr, rtol=0, atol=1e-15)


def test_cartpole_input_layout_by_hand() -> None:
    obs = np.array([[1.0, 2.0, 3.0, math.pi / 2], [1.5, 2.5, 3.5, math.pi]])
    ds = Dataset(4, 1)
    ds.add_trial(obs, np.array([[-4.0]]))
    x, y = ds.training_data((3,))
    np.testing.assert_allclose(x, [[1.0, 2.0, 3.0, 1.0, 0.0, -4.0]], atol=1e-15)
    np.testing.assert_allclose(y, [[0.5, 0.5, 0.5, math.pi / 2]], atol=1e-15)


def test_online_append_equals_add_trial() -> None:
    rng = np.random.default_rng(1)
    obs, act = _trial(rng, 10, 4, 1)
    a, b = Dataset(4, 1, dt=0.1), Dataset(4, 1, dt=0.1)
    a.add_trial(obs, act, trial_id=3)
    for t in range(10):
        b.append_transition(obs[t], act[t], obs[t + 1], trial_id=3)
    for u, v in zip(a.transitions(), b.transitions()):
        np.testing.assert_array_equal(u, v)
    np.testing.assert_allclose(b.transitions().time, np.arange(10) * 0.1)
    assert b.trial_ids == (3,) and b.n == 10 and b.num_trials == 1


def test_trial_bookkeeping_and_slicing() -> None:
    rng = np.random.default_rng(2)
    ds = Dataset(2, 1)
    t0 = ds.add_trial(*_trial(rng, 4, 2, 1))
    t1 = ds.add_trial(*_trial(rng, 6, 2, 1), times=np.linspace(10.0, 16.0, 7))
    t5 = ds.add_trial(*_trial(rng, 3, 2, 1), trial_id=5)
    ds.append_transition(np.zeros(2), np.ones(1), np.ones(2), trial_id=1, t=17.0)
    assert (t0, t1, t5) == (0, 1, 5) and ds.add_trial(*_trial(rng, 1, 2, 1)) == 6
    assert ds.trial_ids == (0, 1, 5, 6) and ds.num_trials == 4 and len(ds) == ds.n == 15
    tr = ds.trial(1)
    assert tr.y_prev.shape == (7, 2) and set(tr.trial_id) == {1}
    np.testing.assert_allclose(tr.time, [10, 11, 12, 13, 14, 15, 17])
    np.testing.assert_allclose(ds.trial(0).time, np.arange(4.0))  # no dt: step index
    sub = ds.select_trials([5, 0])
    assert sub.trial_ids == (5, 0) and sub.n == 7
    np.testing.assert_array_equal(sub.trial(0).y_next, ds.trial(0).y_next)
    with pytest.raises(ValueError, match="no trial 9"):
        ds.trial(9)


def test_trial_observations_give_back_what_add_trial_took() -> None:
    rng = np.random.default_rng(3)
    ds = Dataset(4, 1)
    trials = [_trial(rng, h, 4, 1) for h in (5, 1, 8)]
    ids = [ds.add_trial(obs, act) for obs, act in trials]
    for tid, (obs, act) in zip(reversed(ids), reversed(trials)):
        got_obs, got_act = ds.trial_observations(tid)
        np.testing.assert_array_equal(got_obs, obs)
        np.testing.assert_array_equal(got_act, act)
    got_act[:] = 0.0  # a copy, not a view of the read-only cache
    with pytest.raises(ValueError, match="no trial 7"):
        ds.trial_observations(7)


def test_rebuild_from_transitions() -> None:
    rng = np.random.default_rng(3)
    ds = Dataset(4, 1, dt=0.1)
    ds.add_trial(*_trial(rng, 5, 4, 1), trial_id=2)
    ds.add_trial(*_trial(rng, 5, 4, 1), trial_id=0)
    again = Dataset.from_transitions(ds.transitions(), dt=0.1)
    assert again.trial_ids == (2, 0)
    for u, v in zip(ds.training_data((3,)), again.training_data((3,))):
        np.testing.assert_array_equal(u, v)


def test_cached_arrays_are_read_only_and_inputs_copied() -> None:
    obs, act = np.zeros((3, 2)), np.zeros((2, 1))
    ds = Dataset(2, 1)
    ds.add_trial(obs, act)
    obs[:] = 7.0  # caller's buffer changes after recording
    tr = ds.transitions()
    assert np.all(tr.y_prev == 0.0)
    with pytest.raises(ValueError):
        tr.y_prev[0, 0] = 1.0


def test_empty_dataset_training_data_shapes() -> None:
    x, y = Dataset(4, 1).training_data((3,))
    assert x.shape == (0, 6) and y.shape == (0, 4)


def test_wrap_angle_increments() -> None:
    obs = np.array([[0.0, 3.1], [0.0, -3.1]])  # wrapped angle crossing +-pi
    ds = Dataset(2, 1)
    ds.add_trial(obs, np.zeros((1, 1)))
    assert ds.training_data((1,))[1][0, 1] == pytest.approx(-6.2)
    assert ds.training_data((1,), wrap_angle_increments=True)[1][0, 1] == pytest.approx(
        2 * math.pi - 6.2)


@pytest.mark.parametrize("obs, act, message", [
    (np.zeros((5, 4)), np.zeros((5, 1)), r"observations \[H\+1, 4\]"),
    (np.zeros((5, 3)), np.zeros((4, 1)), r"observations \[H\+1, 4\]"),
    (np.zeros((5, 4)), np.zeros((4, 2)), r"actions \[H, 1\]"),
    (np.zeros((1, 4)), np.zeros((0, 1)), r"H >= 1"),
    (np.zeros(5), np.zeros((4, 1)), r"observations must be 2-D"),
    (np.zeros((5, 4)), np.zeros(4), r"actions must be 2-D"),
    (np.full((5, 4), np.nan), np.zeros((4, 1)), r"observations contains NaN or inf"),
    (np.zeros((5, 4)), np.full((4, 1), np.inf), r"actions contains NaN or inf"),
    (np.array([["a"] * 4] * 5), np.zeros((4, 1)), r"observations must be numeric"),
])
def test_add_trial_rejects_bad_input(obs, act, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Dataset(4, 1).add_trial(obs, act)


def test_other_validation_errors() -> None:
    ds = Dataset(2, 1)
    ds.add_trial(np.zeros((3, 2)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="trial 0 already exists"):
        ds.add_trial(np.zeros((3, 2)), np.zeros((2, 1)), trial_id=0)
    with pytest.raises(ValueError, match=r"times must have shape \(3,\)"):
        ds.add_trial(np.zeros((3, 2)), np.zeros((2, 1)), times=np.zeros(2))
    with pytest.raises(ValueError, match="trial_id must be an integer >= 0"):
        ds.append_transition(np.zeros(2), np.zeros(1), np.zeros(2), trial_id=-1)
    with pytest.raises(ValueError, match="trial_id must be an integer >= 0"):
        ds.append_transition(np.zeros(2), np.zeros(1), np.zeros(2), trial_id=1.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"need y_prev, y_next \[2\] and u \[1\]"):
        ds.append_transition(np.zeros(2), np.zeros(2), np.zeros(2), trial_id=0)
    with pytest.raises(ValueError, match="y_next contains NaN"):
        ds.append_transition(np.zeros(2), np.zeros(1), np.array([0.0, np.nan]), trial_id=0)
    with pytest.raises(ValueError, match="t must be finite"):
        ds.append_transition(np.zeros(2), np.zeros(1), np.zeros(2), trial_id=0, t=float("nan"))
    for bad in ((2,), (0, 0), (-1,)):
        with pytest.raises(ValueError, match="angle indices"):
            ds.training_data(bad)
    with pytest.raises(ValueError, match="dt must be"):
        Dataset(2, 1, dt=0.0)
    with pytest.raises(ValueError, match="state_dim and control_dim"):
        Dataset(0, 1)
    assert ds.n == 2  # failed calls recorded nothing


def test_gp_inputs_shape_errors() -> None:
    with pytest.raises(ValueError, match="must share n"):
        gp_inputs(np.zeros((3, 2)), np.zeros((2, 1)))

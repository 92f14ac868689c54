"""Tests of the A-PILCO variance tracker (thesis chapter 7, Table A-1, appendix B-2)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ros2_pilco.core.apilco.tracker import (
    TrackerConfig,
    VarianceTracker,
    chi2_bounds,
    estimate_sigma,
    false_trigger_rate,
    track,
)

TABLE = Path(__file__).parent / "data" / "chi2_table_a1.csv"
MISPRINT = (24, "0.01")  # Table A-1 prints 2.980 where chi2_{24} upper 1 % point is 42.980


def _table() -> tuple[list[str], dict[int, list[str]]]:
    with TABLE.open() as f:
        rows = list(csv.reader(f))
    return rows[0][1:], {int(r[0]): r[1:] for r in rows[1:]}


def _bound_for_column(df: int, p: float) -> float:
    """Table column p is an upper-tail probability; map it onto a two-sided interval bound."""
    if p > 0.5:  # lower bound of the (2p - 1) interval, e.g. 0.995 -> lower of 99 %
        return chi2_bounds(df, 2 * p - 1)[0]
    return chi2_bounds(df, 1 - 2 * p)[1]  # e.g. 0.005 -> upper of 99 %


def test_chi2_bounds_match_table_a1_to_printed_precision() -> None:
    cols, rows = _table()
    assert sorted(rows) == list(range(1, 31)) and len(cols) == 11
    checked, bad = 0, []
    for df, cells in rows.items():
        for col, cell in zip(cols, cells):
            if (df, col) == MISPRINT:
                continue
            decimals = len(cell.split(".")[1])
            value = _bound_for_column(df, float(col))
            if abs(value - float(cell)) > 0.5 * 10.0**-decimals + 1e-12:
                bad.append((df, col, cell, value))
            checked += 1
    assert checked == 30 * 11 - 1
    assert not bad


def test_table_a1_misprint_is_as_printed() -> None:
    cols, rows = _table()
    cell = rows[MISPRINT[0]][cols.index(MISPRINT[1])]
    assert cell == "2.980"
    assert round(chi2_bounds(24, 0.98)[1], 3) == 42.980


def test_99_percent_interval_uses_columns_0995_and_0005() -> None:
    cols, rows = _table()
    lo, hi = chi2_bounds(29, 0.99)  # N = 30 residuals -> 29 dof
    assert round(lo, 3) == float(rows[29][cols.index("0.995")])
    assert round(hi, 3) == float(rows[29][cols.index("0.005")])
    assert stats.chi2.cdf(hi, 29) - stats.chi2.cdf(lo, 29) == pytest.approx(0.99, abs=1e-12)


@pytest.mark.parametrize("dof,conf", [(0, 0.99), (2.5, 0.99), (True, 0.99), (5, 0.0), (5, 1.0),
                                      (5, float("nan"))])
def test_chi2_bounds_rejects_bad_input(dof: int, conf: float) -> None:
    with pytest.raises(ValueError):
        chi2_bounds(dof, conf)


def test_config_defaults_follow_the_thesis() -> None:
    cfg = TrackerConfig()
    assert (cfg.window, cfg.confidence, cfg.rule, cfg.consecutive) == (30, 0.99, "all", 1)
    assert cfg.decision_states == (0, 1, 3)  # thesis [1 2 4], theta_dot excluded
    assert cfg.dim == 4 and cfg.required_count == 3
    cfg2 = TrackerConfig.from_dict({"window": 20, "weights": [0.5, 0.5], "excluded_states": [],
                                    "rule": "k_of_n", "k": 1})
    assert cfg2.decision_states == (0, 1) and cfg2.required_count == 1


@pytest.mark.parametrize("kwargs", [
    {"window": 1}, {"window": 10.5}, {"confidence": 1.0}, {"confidence": -0.1},
    {"weights": (1.5, -0.5, 0.0, 0.0)}, {"weights": (0.0, 0.0, 0.0, 0.0)},
    {"weights": (0.25, 0.25, 0.25, 0.25)},  # nonzero weight on excluded state 2
    {"weights": (float("nan"), 0.5, 0.0, 0.5)}, {"weights": ()},
    {"decision_states": (0, 2)}, {"decision_states": (0, 7)}, {"decision_states": (0, 0)},
    {"decision_states": ()}, {"excluded_states": (4,)},
    {"rule": "most"}, {"rule": "k_of_n"}, {"rule": "k_of_n", "k": 4}, {"rule": "k_of_n", "k": 0},
    {"rule": "all", "k": 2}, {"consecutive": 0}, {"consecutive": 1.5},
])
def test_config_validation(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        TrackerConfig(**kwargs)


def test_weights_are_scaled_to_sum_one_in_the_config_and_the_estimate():
    """Eq. (7-5) is a weighted mean: w is used scaled to sum 1, wherever it comes from."""
    assert TrackerConfig(weights=(0.5, 0.5, 0.0, 0.5)).weights == pytest.approx((1 / 3, 1 / 3, 0.0, 1 / 3))
    r = np.random.default_rng(3).standard_normal((50, 4))
    assert estimate_sigma(r, (0.5,) * 4) == pytest.approx(estimate_sigma(r, (0.25,) * 4))


def test_config_from_dict_rejects_unknown_keys() -> None:
    with pytest.raises(ValueError, match="unknown"):
        TrackerConfig.from_dict({"windw": 30})


def _naive_status(accepted: np.ndarray, n: int, sigma: float, conf: float) -> tuple:
    """Window variance and chi2 from the last n accepted residuals, by a direct formula."""
    win = accepted[-n:]
    var = ((win - win.mean(axis=0)) ** 2).sum(axis=0) / (len(win) - 1)
    return var, (len(win) - 1) * var / sigma**2


def test_streaming_matches_naive_and_offline_track_with_rejections() -> None:
    rng = np.random.default_rng(1)
    cfg = TrackerConfig(window=10, rule="k_of_n", k=2, consecutive=2, confidence=0.6)
    res = rng.standard_normal((300, 4)) * 0.01
    res[rng.random(300) < 0.05, 1] = np.nan
    res[17, 3] = np.inf
    tr = VarianceTracker(cfg, 0.01)
    statuses = [tr.update(r) for r in res]
    ok = np.all(np.isfinite(res), axis=1)
    assert statuses[-1].rejected_count == int((~ok).sum())
    assert statuses[-1].sample_count == int(ok.sum())
    for t in (40, 150, 299):
        acc = res[: t + 1][ok[: t + 1]]
        var, chi2 = _naive_status(acc, cfg.window, 0.01, cfg.confidence)
        np.testing.assert_allclose(statuses[t].variance, var, rtol=1e-12)
        np.testing.assert_allclose(statuses[t].chi2, chi2, rtol=1e-12)
        assert statuses[t].sigma_hat == pytest.approx(math.sqrt(np.dot(cfg.weights, var)))
    hist = track(res, cfg, 0.01)
    for name in ("ready", "variance", "chi2", "lower", "upper", "out_of_bounds", "direction",
                 "sigma_hat", "triggered", "consecutive_count"):
        stream = np.array([getattr(s, name) for s in statuses])
        np.testing.assert_allclose(stream, getattr(hist, name), rtol=1e-12, equal_nan=True,
                                   err_msg=name)
    np.testing.assert_array_equal(hist.accepted, ok)
    assert hist.triggered.any()  # the comparison above covered some triggers


def test_nan_residuals_are_rejected_and_leave_the_window_untouched() -> None:
    rng = np.random.default_rng(2)
    clean = rng.standard_normal((50, 4)) * 0.01
    a, b = VarianceTracker(TrackerConfig(), 0.01), VarianceTracker(TrackerConfig(), 0.01)
    for i, r in enumerate(clean):
        a.update(r)
        if i % 7 == 0:
            before = b.status
            st = b.update(np.array([np.nan, 0.0, 0.0, 0.0]))
            assert st.rejected_count == before.rejected_count + 1
            assert st.sample_count == before.sample_count
        b.update(r)
    np.testing.assert_array_equal(a.status.chi2, b.status.chi2)
    assert b.status.rejected_count == 8 and b.status.sample_count == 50
    with pytest.raises(ValueError, match="shape"):
        b.update(np.zeros(3))


def test_warm_up_makes_no_decision_and_reset_restarts_it() -> None:
    cfg = TrackerConfig(rule="any")
    tr = VarianceTracker(cfg, 0.01)
    huge = np.random.default_rng(3).standard_normal((40, 4))  # 100x sigma_pi
    statuses = [tr.update(r) for r in huge]
    assert [s.ready for s in statuses] == [False] * 29 + [True] * 11
    assert not any(s.triggered for s in statuses[:29])
    assert all(s.triggered for s in statuses[29:])
    assert statuses[0].dof == 0 and np.all(np.isnan(statuses[0].chi2))
    assert statuses[29].dof == 29 and statuses[29].upper == chi2_bounds(29, 0.99)[1]
    tr.reset(sigma_pi=1.0)
    assert tr.status.sample_count == 0 and not tr.status.ready
    np.testing.assert_array_equal(tr.sigma_pi, np.ones(4))
    after = [tr.update(r) for r in huge[:30]]
    assert not any(s.ready for s in after[:29]) and after[29].ready
    assert json.loads(json.dumps(after[29].to_dict()))["dof"] == 29


def test_per_state_sigma_pi_scales_each_state() -> None:
    rng = np.random.default_rng(4)
    scale = np.array([0.01, 0.02, 0.5, 0.03])
    base = rng.standard_normal((60, 4))
    h_unit = track(base, TrackerConfig(), 1.0)
    h_scaled = track(base * scale, TrackerConfig(), scale)
    np.testing.assert_allclose(h_scaled.chi2, h_unit.chi2, rtol=1e-10, equal_nan=True)
    for bad in (0.0, -1.0, [0.01, 0.01], np.nan):
        with pytest.raises(ValueError):
            VarianceTracker(TrackerConfig(), bad)


def _independent_windows(cfg: TrackerConfig, n_windows: int, seed: int):
    """Track K*N iid N(0, 1) residuals; statuses at t = kN - 1 see disjoint windows."""
    res = np.random.default_rng(seed).standard_normal((n_windows * cfg.window, cfg.dim))
    hist = track(res, cfg, 1.0)
    return hist, np.arange(cfg.window - 1, n_windows * cfg.window, cfg.window)


def test_per_state_out_of_bounds_rate_is_nominal() -> None:
    cfg = TrackerConfig()
    hist, at = _independent_windows(cfg, 20000, seed=5)
    n = at.size * cfg.dim  # 80,000 independent windows x states
    for flags, p in ((hist.out_of_bounds[at], 0.01), (hist.direction[at] > 0, 0.005),
                     (hist.direction[at] < 0, 0.005)):
        rate = flags.mean()
        se = math.sqrt(p * (1 - p) / n)
        assert abs(rate - p) < 4 * se, (rate, p, se)


@pytest.mark.parametrize("rule,k,conf", [("any", None, 0.99), ("k_of_n", 2, 0.8),
                                          ("all", None, 0.5)])
def test_rule_trigger_probability_matches_closed_form(rule: str, k: int | None,
                                                      conf: float) -> None:
    cfg = TrackerConfig(rule=rule, k=k, confidence=conf)
    hist, at = _independent_windows(cfg, 10000, seed=6)
    q = (1 - conf) / 2  # per state and side
    need = cfg.required_count
    side = sum(math.comb(3, j) * q**j * (1 - q) ** (3 - j) for j in range(need, 4))
    both = (1 - (1 - 2 * q) ** 3) if need == 1 else 2 * side  # sides exclusive for need >= 2
    rate = hist.triggered[at].mean()
    se = math.sqrt(both * (1 - both) / at.size)
    assert abs(rate - both) < 4 * se, (rate, both, se)


def test_sigma_step_is_detected_within_about_n_samples() -> None:
    """0.01 -> 0.02 with sigma_pi = 0.01: ~99 % of runs trigger within N samples (median ~14)."""
    cfg = TrackerConfig()  # N = 30, rule "all", 99 %
    rng = np.random.default_rng(7)
    step, delays = 300, []
    for _ in range(200):
        sig = np.where(np.arange(400) < step, 0.01, 0.02)[:, None]
        hist = track(rng.standard_normal((400, 4)) * sig, cfg, 0.01)
        assert not hist.triggered[:step].any()
        hits = np.flatnonzero(hist.triggered)
        assert hits.size, "step never detected"
        delays.append(hits[0] - step + 1)  # samples of the new noise in the window
    delays_a = np.array(delays)
    assert delays_a.max() <= 2 * cfg.window
    assert np.mean(delays_a <= cfg.window) >= 0.97  # 200 runs at p ~ 0.992: 6 late ~ 1e-3
    assert 8 <= np.median(delays_a) <= 20


def test_reset_after_relearn_tracks_the_new_controller_sigma() -> None:
    rng = np.random.default_rng(13)
    tr = VarianceTracker(TrackerConfig(), 0.01)
    for r in rng.standard_normal((60, 4)) * 0.02:  # noise doubled: must trigger
        st = tr.update(r)
    assert st.triggered and np.all(st.direction[[0, 1, 3]] == 1)
    tr.reset(sigma_pi=0.02)  # relearned controller with sigma_pi = sigma
    after = [tr.update(r) for r in rng.standard_normal((300, 4)) * 0.02]
    assert not any(s.triggered for s in after)
    assert after[-1].sample_count == 300 and after[-1].rejected_count == 0
    np.testing.assert_array_equal(tr.sigma_pi, np.full(4, 0.02))


def test_consecutive_m_reduces_false_triggers_like_a_naive_run_count() -> None:
    res = np.random.default_rng(8).standard_normal((100000, 4)) * 0.01
    h1 = track(res, TrackerConfig(rule="any"), 0.01)
    h3 = track(res, TrackerConfig(rule="any", consecutive=3), 0.01)
    run, expected = 0, np.zeros(len(res), dtype=bool)
    for t, holds in enumerate(h1.triggered):  # M = 1: triggered == rule holds
        run = run + 1 if holds else 0
        expected[t] = run >= 3
    np.testing.assert_array_equal(h3.triggered, expected)
    assert h3.triggered.sum() < 0.8 * h1.triggered.sum()


def test_false_trigger_rate_is_nominal_with_batch_means_error() -> None:
    cfg = TrackerConfig(rule="any")
    rate = false_trigger_rate(cfg, 0.01, 200000, np.random.default_rng(9))
    res = np.random.default_rng(9).standard_normal((200000, 4)) * 0.01
    hist = track(res, cfg, 0.01)
    trig = hist.triggered[hist.ready]
    assert rate == trig.mean()  # same draw, same value
    batches = trig[: trig.size // 50 * 50].reshape(50, -1).mean(axis=1)
    se = batches.std(ddof=1) / math.sqrt(50)  # accounts for overlapping-window correlation
    expected = 1 - 0.99**3  # three independent decision states, either side
    assert abs(rate - expected) < 4 * se, (rate, expected, se)
    assert false_trigger_rate(TrackerConfig(), 0.01, 50000, np.random.default_rng(10)) < 1e-3
    with pytest.raises(ValueError):
        false_trigger_rate(cfg, 0.01, 10, np.random.default_rng(0))


def test_estimate_sigma_thesis_trial() -> None:
    rng = np.random.default_rng(11)
    res = rng.standard_normal((500, 4)) * 0.02  # 50 s at 10 Hz, thesis found 0.0203
    res[:, 2] = 5.0 + rng.standard_normal(500)  # excluded theta_dot: offset, large error
    w = TrackerConfig().weights
    est = estimate_sigma(res, w)
    assert abs(est - 0.02) < 0.05 * 0.02
    assert estimate_sigma(res + np.array([3.0, -1.0, 0.0, 0.5]), w) == pytest.approx(est, 1e-9)


def test_estimate_sigma_squared_is_unbiased() -> None:
    """Short trials (T = 20) so a ddof=0 bias of 5 % would be ~15 SE."""
    rng = np.random.default_rng(12)
    w = TrackerConfig().weights
    est2 = np.array([estimate_sigma(rng.standard_normal((20, 4)) * 0.02, w) ** 2
                     for _ in range(5000)])
    se = 0.02**2 * math.sqrt(2 / (3 * 19)) / math.sqrt(est2.size)  # 3 weighted chi2_19 / 19
    assert abs(est2.mean() - 0.02**2) < 4 * se


@pytest.mark.parametrize("res,w", [
    (np.zeros((1, 4)), (0.25,) * 4), (np.zeros((10, 3)), (0.25,) * 4),
    (np.full((10, 4), np.nan), (0.25,) * 4), (np.zeros((10, 4)), (0.0,) * 4),
])
def test_estimate_sigma_rejects_bad_input(res: np.ndarray, w: tuple) -> None:
    with pytest.raises(ValueError):
        estimate_sigma(res, w)


def test_a_variance_trial_within_the_tolerance_of_sigma_pi_is_a_false_alarm():
    from ros2_pilco.core.apilco.tracker import noise_changed

    assert not noise_changed(0.0108, 0.01, 0.2)  # model error fired the rule, the noise is as before
    assert not noise_changed(0.0085, 0.01, 0.2)
    assert noise_changed(0.0203, 0.01, 0.2) and noise_changed(0.0407, 0.01, 0.2)  # 0.01 -> 0.02, 0.04
    assert noise_changed(0.0075, 0.01, 0.2)  # a drop counts too
    assert noise_changed(0.01, 0.0, 0.2) and noise_changed(float("nan"), 0.01, 0.2)  # unknown: relearn

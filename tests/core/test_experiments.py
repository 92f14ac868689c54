"""Experiment helpers: the cubic timing model fit (Eq. 5-7)."""

import numpy as np
import pytest

from ros2_pilco.experiments.gp_scaling import fit_cubic


def test_cubic_fit_recovers_alpha_and_tau():
    n = np.array([10, 50, 100, 300, 1000])
    t = 1.0 + 5.2e-8 * n**3  # the thesis's fitted values (Section 5-1-1)
    alpha, tau = fit_cubic(n, t)
    assert abs(alpha - 1.0) < 1e-9 and abs(tau - 5.2e-8) < 1e-15


def test_keep_data_hands_relearning_a_copy_of_the_cached_session_data_or_says_why_it_cannot():
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.storage.dataset import Dataset
    from ros2_pilco.experiments.apilco_vs_pilco import kept_data
    from ros2_pilco.experiments.common import Learned

    scn = load_scenario("second_order")
    data = Dataset(2, 1, 0.1)
    data.add_trial(np.zeros((5, 2)), np.ones((4, 1)))
    base = Learned("base-seed1-x", None, None, None, [], np.zeros((1, 2)), fresh=False, dataset=data)
    assert kept_data(base, scn) is None  # keep_data off (the default)
    keep = scn.with_overrides({"apilco.keep_data": True})
    copy = kept_data(base, keep)
    assert copy is not data and copy.n == 4
    copy.add_trial(np.zeros((3, 2)), np.ones((2, 1)))
    assert data.n == 4  # relearning adds to the copy, not to the cached session's data
    with pytest.raises(ValueError, match="base-seed1-x has no dataset"):
        kept_data(Learned("base-seed1-x", None, None, None, [], np.zeros((1, 2)), fresh=False), keep)

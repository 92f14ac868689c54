"""Experiment helpers: the cubic timing model fit (Eq. 5-7)."""

import numpy as np

from ros2_pilco.experiments.gp_scaling import fit_cubic


def test_cubic_fit_recovers_alpha_and_tau():
    n = np.array([10, 50, 100, 300, 1000])
    t = 1.0 + 5.2e-8 * n**3  # the thesis's fitted values (Section 5-1-1)
    alpha, tau = fit_cubic(n, t)
    assert abs(alpha - 1.0) < 1e-9 and abs(tau - 5.2e-8) < 1e-15

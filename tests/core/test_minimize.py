"""The PILCO toolbox's optimiser (core/policy/minimize.py) against the toolbox's own minimize.m.

tests/core/data/minimize_octave/ holds the objectives (objtrace.m), the script that ran
minimize.m under Octave 7.3.0 (mkref.m) and every point it evaluated (trace.json). The port
must ask for the same points in the same order: the same line searches, extrapolations,
interpolations, bisections away from non-finite values and failures.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ros2_pilco.core.policy.minimize import _min_cubic, minimize

CASES = json.loads((Path(__file__).parent / "data" / "minimize_octave" / "trace.json").read_text())
KINK = np.array([0.3, -0.2, 0.1])


def objective(kind: int):
    """objtrace.m in NumPy; returns (fun, the points it was evaluated at)."""
    points = []

    def fun(x):
        points.append(np.array(x))
        if kind == 4:
            return float(np.abs(x - KINK).sum() + 0.05 * x @ x), np.sign(x - KINK) + 0.1 * x
        if kind == 3:
            A = np.diag([1.0, 3, 10, 30, 100])
            A[0, 1] = A[1, 0] = 0.5
            return float(0.5 * x @ A @ x - x.sum()), A @ x - 1
        f, g = 0.0, np.zeros_like(x)
        for i in range(0, x.size, 2):
            a, b = x[i], x[i + 1]
            f += 100 * (b - a * a) ** 2 + (1 - a) ** 2
            g[i] = -400 * a * (b - a * a) - 2 * (1 - a)
            g[i + 1] = 200 * (b - a * a)
        if kind == 2 and x[0] > 0.5:
            f = math.nan
        return f, g

    return fun, points


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"kind{c['kind']}")
def test_the_port_evaluates_where_the_toolboxs_minimize_does(case):
    fun, points = objective(case["kind"])
    x, f, searches = minimize(fun, np.array(case["x0"]), case["length"])
    ref = np.array(case["points"])
    assert searches == case["line_searches"]
    np.testing.assert_allclose(x, case["x"], rtol=1e-7, atol=1e-8)
    assert f == pytest.approx(case["f"], rel=1e-5, abs=1e-12)
    if case["kind"] == 4:
        # at the kink the line searches compare values 1e-16 apart, which the two implementations
        # compute in different orders: the sequences agree up to there and end at the same point
        n = 50
    else:
        assert len(points) == len(ref)
        n = len(ref)
    np.testing.assert_allclose(np.array(points[:n]), ref[:n], rtol=1e-7, atol=1e-8)


def test_the_cases_exercise_bisection_failure_and_the_length_limit():
    by = {c["kind"]: c for c in CASES}
    assert sum(p[0] > 0.5 for p in by[2]["points"]) > 10  # non-finite values bisected back
    assert by[4]["line_searches"] < by[4]["length"]  # two failed line searches in a row end it
    assert by[1]["line_searches"] == by[1]["length"]


def test_cubic_steps_stay_inside_their_safeguards():
    # extrapolation: at least 1.1x and at most 5x the last step, also for a cubic with no minimum
    for args in ((1.0, -1.0, -2.0, -1.5), (1.0, -0.1, -1.0, -0.99), (2.0, 5.0, -1.0, 3.0)):
        z = _min_cubic(*args, True)
        assert 1.1 * args[0] <= z <= 5.0 * args[0] + 1e-12
    # interpolation: inside [0.1, 0.9] of the bracket
    for args in ((1.0, 1.0, -1.0, 2.0), (1.0, -0.5, -1.0, 0.1), (1.0, 10.0, -1e-9, 100.0)):
        z = _min_cubic(*args, False)
        assert 0.1 - 1e-12 <= z <= 0.9 + 1e-12


def test_a_non_finite_start_is_refused():
    with pytest.raises(ValueError, match="not finite"):
        minimize(lambda x: (math.nan, np.zeros_like(x)), np.zeros(2), 5)

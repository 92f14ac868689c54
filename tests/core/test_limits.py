"""The hard actuator limit: clamping, policy admission and start-up tightening."""

from __future__ import annotations

import numpy as np
import pytest

from ros2_pilco.core.robot.limits import ActuatorLimit


def test_clamp_clips_each_control_to_its_own_limit_and_reports_it() -> None:
    lim = ActuatorLimit([10.0, 2.0])
    u, clipped = lim.clamp(np.array([3.0, -1.5]))
    np.testing.assert_array_equal(u, [3.0, -1.5])
    assert not clipped
    u, clipped = lim.clamp(np.array([1e6, -1e6]))
    np.testing.assert_array_equal(u, [10.0, -2.0])
    assert clipped
    for bad in ([np.nan, 0.0], [0.0], [np.inf, 0.0]):
        with pytest.raises(ValueError, match="command must be 2 finite numbers"):
            lim.clamp(np.array(bad))


def test_a_policy_may_saturate_at_the_limit_but_not_above_it() -> None:
    lim = ActuatorLimit([10.0])
    assert lim.admits([10.0]) is None and lim.admits([2.5]) is None
    assert lim.admits([10.0 * (1 + 1e-13)]) is None  # a float round trip, not a higher limit
    assert "u_max [1000000.0] exceeds the actuator limit max_effort [10.0] at control(s) [0]" in lim.admits([1e6])
    assert "exceeds" in lim.admits([float("inf")]) and "exceeds" in lim.admits([float("nan")])
    assert lim.admits([1.0, 1.0]) == "u_max has 2 entries for 1 controls"


def test_random_amplitude_never_exceeds_the_limit() -> None:
    lim = ActuatorLimit([10.0, 2.0])
    np.testing.assert_array_equal(lim.amplitude(1e6), [10.0, 2.0])
    np.testing.assert_array_equal(lim.amplitude(5.0), [5.0, 2.0])


def test_a_start_up_value_may_tighten_but_never_loosen_the_scenario_limit() -> None:
    assert ActuatorLimit.at_start_up([10.0], None).as_list() == [10.0]
    assert ActuatorLimit.at_start_up([10.0, 4.0], [5.0, 4.0]).as_list() == [5.0, 4.0]
    with pytest.raises(ValueError, match=r"above the scenario's plant.max_effort \[10.0\] at control\(s\) \[0\]: "
                                         r"a parameter may only tighten"):
        ActuatorLimit.at_start_up([10.0], [1e6])
    with pytest.raises(ValueError, match="must have 1 entries"):
        ActuatorLimit.at_start_up([10.0], [5.0, 5.0])
    for bad in ([], [0.0], [-1.0], [float("inf")], [float("nan")]):
        with pytest.raises(ValueError, match="max_effort must be one finite value > 0 per control"):
            ActuatorLimit(bad)


def test_the_limit_cannot_be_changed_after_construction() -> None:
    lim = ActuatorLimit([10.0])
    with pytest.raises(ValueError):
        lim.max_effort[0] = 1e6

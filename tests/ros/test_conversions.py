"""The wire contract without DDS: robot JointState extraction, joint maps from scenarios, reset
answers, and the size caps of incoming Policy / GPModel messages (checked before allocating)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ros2_pilco_msgs.msg import NamedArray
from ros2_pilco_msgs.srv import ResetEpisode
from sensor_msgs.msg import JointState

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.learning.session import initial_policy
from ros2_pilco.nodes import conversions as conv

CARTPOLE = load_scenario("cartpole")


def test_joint_map_comes_from_the_scenarios_joints_and_actuators() -> None:
    jm = conv.JointMap.for_scenario(CARTPOLE)
    assert jm.joint_names == ("cart_slider", "pole_hinge") and jm.position_idx == (0, 3)
    assert jm.velocity_idx == (1, 2) and jm.actuated == (0,) and (jm.state_dim, jm.control_dim) == (4, 1)
    first = conv.JointMap.for_scenario(load_scenario("first_order"))
    assert first.velocity_idx == (None,) and not first.has_velocity


def test_a_robot_joint_state_gives_the_plants_joints_by_name_and_ignores_the_rest() -> None:
    jm = conv.JointMap.for_scenario(CARTPOLE)
    msg = JointState(name=["gripper", "pole_hinge", "wrist", "cart_slider"], position=[9.0, 3.0, 8.0, 0.5],
                     velocity=[9.0, -1.0, 8.0, 0.2], effort=[1.0, 2.0])  # a driver's effort is not read
    np.testing.assert_array_equal(conv.state_from_robot(jm, msg), [0.5, 0.2, -1.0, 3.0])
    for bad, text in (
        (JointState(name=["cart_slider"], position=[0.0], velocity=[0.0]),
         r"lacks the plant's joint\(s\) \['pole_hinge'\]"),
        (JointState(name=["cart_slider", "pole_hinge", "cart_slider"], position=[0.0] * 3, velocity=[0.0] * 3),
         "joint 'cart_slider' given twice"),
        (JointState(name=["cart_slider", "pole_hinge"], position=[0.0], velocity=[0.0, 0.0]), "position has 1 entries"),
        (JointState(name=["cart_slider", "pole_hinge"], position=[0.0, 0.0]), "the plant needs velocities"),
        (JointState(name=["cart_slider", "pole_hinge"], position=[0.0, math.nan], velocity=[0.0, 0.0]), "NaN or inf"),
    ):
        with pytest.raises(conv.ConversionError, match=text):
            conv.state_from_robot(jm, bad)


def test_reset_answers_name_the_first_sample() -> None:
    resp = conv.fill_reset_response(ResetEpisode.Response(), 3, 120, 12_000_000_000, np.array([0.1, -0.2]), True, 1.5)
    assert resp.success and resp.episode == 3 and resp.first_sample == 120 and resp.initial_state_in_distribution
    assert conv.episode_from_response(resp, 100_000_000) == (3, 120, 12_000_000_000)
    assert resp.message == "episode 3 starts at sample 120 (12.000 s), y0=[ 0.1,-0.2]"
    with pytest.raises(conv.ConversionError, match="is not sample 120 x dt"):
        conv.episode_from_response(resp, 50_000_000)


def _policy_msg():
    return conv.policy_msg(initial_policy(CARTPOLE, np.random.default_rng(0)), session=1, trial=0)


def test_a_policy_within_the_caps_converts() -> None:
    info = conv.policy_from_msg(_policy_msg(), 4, 1, (3,))
    assert info.policy.u_max == (10.0,)


@pytest.mark.parametrize("mutate, text", [
    (lambda m: m.arrays.extend([NamedArray(name=f"x{i}", shape=[1], data=[0.0]) for i in range(20)]),
     "at most 16 are accepted"),
    (lambda m: m.arrays.append(NamedArray(name="big", shape=[conv.MAX_POLICY_VALUES + 1],
                                          data=np.zeros(conv.MAX_POLICY_VALUES + 1))),
     "more than 200000 numbers"),
    (lambda m: m.arrays.append(NamedArray(name="deep", shape=[1] * 5, data=[0.0])), "rank 5"),
    (lambda m: setattr(m.arrays[0], "shape", [conv.MAX_POLICY_BASIS + 1, 5]), "2001 basis functions"),
    (lambda m: setattr(m, "u_max", [10.0, 10.0]), "u_max has 2 entries for F=1"),
])
def test_policy_size_caps_reject_before_anything_is_converted(mutate, text) -> None:
    msg = _policy_msg()
    mutate(msg)
    with pytest.raises(conv.ConversionError, match=text):
        conv.policy_from_msg(msg, 4, 1, (3,))


def test_model_size_cap() -> None:
    from tests.ros.node_helpers import model_msg_for, second_order_gp

    msg = model_msg_for(second_order_gp(), 2, 1)
    assert conv.model_from_msg(msg, 2, 1).posterior.X.shape == (150, 3)
    msg.arrays[0].data = np.zeros(conv.MAX_MODEL_VALUES + 1)
    msg.arrays[0].shape = [conv.MAX_MODEL_VALUES + 1]
    with pytest.raises(conv.ConversionError, match="model: more than 2000000 numbers"):
        conv.model_from_msg(msg, 2, 1)

"""nodes/params.py on real rclpy nodes in this process (no DDS peers needed): declared types,
ranges and choices, integers read as doubles, read-only limits, run-time changes refused with
their reason and the node keeping its value."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.nodes.params import ParameterError, ParamSpec, ParamWatcher, declare, declare_max_effort

SPECS = [ParamSpec("period", 1.0, "seconds", 0.05, 60.0), ParamSpec("retries", 3, "count", 0, 10),
         ParamSpec("mode", "zero", "what", choices=("zero", "random")), ParamSpec("on", True, "flag"),
         ParamSpec("fixed", "a", "read-only", read_only=True)]


@pytest.fixture
def make_node():
    contexts, nodes = [], []

    def make(*overrides: str) -> Node:
        ctx = Context()
        rclpy.init(args=["--ros-args", *[a for o in overrides for a in ("-p", o)]], context=ctx)
        node = Node("params_test", context=ctx)
        contexts.append(ctx)
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.destroy_node()
    for ctx in contexts:
        rclpy.shutdown(context=ctx)


def test_defaults_and_start_up_values_are_declared_with_their_types(make_node):
    assert declare(make_node(), SPECS) == {"period": 1.0, "retries": 3, "mode": "zero", "on": True, "fixed": "a"}
    node = make_node("period:=2.5", "retries:=7", "mode:=random", "on:=false")
    assert declare(node, SPECS[:4]) == {"period": 2.5, "retries": 7, "mode": "random", "on": False}
    d = node.describe_parameter("period")
    assert d.floating_point_range[0].from_value == 0.05 and d.floating_point_range[0].to_value == 60.0


def test_an_integer_for_a_double_is_read_as_the_double_with_a_warning(make_node):
    assert declare(make_node("period:=30"), SPECS[:1]) == {"period": 30.0}


@pytest.mark.parametrize("override, words", [
    ("period:=100.0", "period"), ("retries:=11", "retries"), ("mode:=fast", "mode must be one of zero, random"),
    ("retries:=2.5", "retries must be of type integer"), ("on:=3", "on"),
])
def test_a_bad_start_up_value_is_a_parameter_error_naming_the_parameter(make_node, override, words):
    with pytest.raises(ParameterError, match=words):
        declare(make_node(override), SPECS)


def test_run_time_changes_are_checked_and_a_refused_one_keeps_the_value(make_node):
    node = make_node()
    values = declare(node, SPECS)
    applied = []
    watcher = ParamWatcher(node, SPECS, values, apply=lambda v, changed: applied.append(changed))
    assert node.set_parameters([Parameter("period", value=5.0)])[0].successful
    assert watcher.values["period"] == 5.0 and applied == [{"period"}]
    refused = node.set_parameters([Parameter("mode", value="fast")])[0]
    assert not refused.successful and "mode must be one of zero, random" in refused.reason
    assert not node.set_parameters([Parameter("period", value=1e3)])[0].successful
    assert not node.set_parameters([Parameter("fixed", value="b")])[0].successful  # read-only
    assert watcher.values == {**values, "period": 5.0} and applied == [{"period"}]


def test_the_actuator_limit_is_read_only_and_a_start_up_value_may_only_tighten_it(make_node):
    scn = load_scenario("cartpole")  # plant.max_effort [10.0]
    assert list(declare_max_effort(make_node(), scn).max_effort) == [10.0]
    assert list(declare_max_effort(make_node("max_effort:=[4.0]"), scn).max_effort) == [4.0]
    with pytest.raises(ParameterError, match="max_effort"):
        declare_max_effort(make_node("max_effort:=[1000000.0]"), scn)
    node = make_node()
    declare_max_effort(node, scn)
    assert not node.set_parameters([Parameter("max_effort", value=[1e6])])[0].successful

"""The learner's Relearn action over real DDS, driven by ``ros2-pilco relearn``: feedback while
the session runs, and a cancel that keeps the policy in operation and loses no sample."""

from __future__ import annotations

import re
import signal

import numpy as np
from ros2_pilco_msgs.msg import LearnerStatus
from ros2_pilco_msgs.msg import Policy as PolicyMsg

from ros2_pilco.core.storage.persistence import Journal
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, second_order_scenario, start_node


def _policy_arrays(msg: PolicyMsg) -> dict[str, list[float]]:
    return {a.name: list(a.data) for a in msg.arrays}


def test_relearn_shows_feedback_and_a_cancel_keeps_the_policy_and_every_sample(ros, tmp_path):
    scn = second_order_scenario(tmp_path, **{"learning.policy_iters": 20, "learning.gp_restarts": 0})
    data = tmp_path / "data"
    common = {"scenario": str(scn)}
    start_node(ros, "learner", params={**common, "data_dir": str(data), "max_trials": 1, "status_period": 0.1})
    start_node(ros, "controller", params=common)
    # paced at 10 steps per second, a 4 s trial takes 4 s: time to cancel during one
    start_node(ros, "plant", params={**common, "mode": "lockstep", "lockstep_max_rate": 10.0, "command_timeout": 2.0})
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    policies = ros.subscribe(PolicyMsg, f"{NS}/policy", conv.LATCHED_QOS)
    status.wait_for(1, timeout=240, where=lambda m: m.phase == "operating" and m.session == 1)
    operating = _policy_arrays(policies.last())

    # a relearning session starting with 2 warm-start trials, cancelled during them
    client = ros.start("relearn", "ros2-pilco", "relearn", "--sigma-pi", "0.02", "--warm-start", "2",
                       "--reason", "test")
    wait_until(lambda: re.search(r"session 2: warm start trial, policy trial 0/1, about .* left", client.output()),
               120, "feedback lines from ros2-pilco relearn")
    assert client.stop(signal.SIGINT, timeout=90) == 0, client.output()
    assert re.search(r"session 2: cancelled; trial costs \[[\d., ]*\]", client.output()), client.output()

    # the policy at hand operates again: the controller gets session 1's policy back
    done = status.wait_for(1, timeout=60, where=lambda m: m.phase == "operating" and m.session == 2)[-1]
    assert done.policy_trials == 0
    again = policies.wait_for(1, timeout=30, where=lambda m: m.session == 2)[-1]
    assert _policy_arrays(again) == operating
    ends = [r for r in Journal(data / "journal.jsonl").replay() if r["type"] == "session_end"]
    assert [(r["session"], r["reason"]) for r in ends][-1] == (2, "cancelled")
    # no sample lost: the journal's stamps run on without a gap through the session and its cancel
    stamps = np.array([r["stamp_ns"] for r in Journal(data / "journal.jsonl").replay() if r["type"] == "sample"])
    assert stamps.size > 100 and np.all(np.diff(stamps) == conv.dt_ns(0.1))

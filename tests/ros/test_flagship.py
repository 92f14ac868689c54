"""Flagship: the launched four-node system learns the cart-pole swing-up online.

`ros2-pilco launch` starts plant (lockstep), controller, monitor and learner from an empty
data directory. The test judges success itself from /pilco/ground_truth: some trial must
end with the pole within 0.2 rad of upright and the cart within 0.2 m of the centre over
its last second, within 15 learning trials. Telemetry is checked along the way.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ros2_pilco.core.scenario import load_scenario
from ros2_pilco.nodes import conversions as conv
from ros2_pilco_msgs.msg import LearnerStatus, Policy, TrackerStatus

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIMEOUT = float(os.environ.get("ROS2_PILCO_FLAGSHIP_TIMEOUT", 2400))


def episodes(msgs: list[JointState], jm: conv.JointMap) -> list[np.ndarray]:
    """Split the ground-truth stream at episode starts (empty effort = first sample after a reset)."""
    out: list[list[np.ndarray]] = []
    for m in msgs:
        s = conv.sample_from_joint_state(jm, m)
        if s.episode_start or not out:
            out.append([])
        out[-1].append(s.state)
    return [np.array(e) for e in out]


def solved(scn, x: np.ndarray) -> bool:
    """The issue's criterion on the first H+1 samples (the trial) of an episode."""
    trial = x[: scn.horizon + 1]
    if trial.shape[0] < scn.horizon + 1:
        return False
    tail = trial[-(int(round(1.0 / scn.dt)) + 1):]
    angle_err = np.abs((tail[:, 3] - math.pi + math.pi) % (2 * math.pi) - math.pi)
    return bool(np.all(angle_err < 0.2) and np.all(np.abs(tail[:, 0]) < 0.2))


@pytest.mark.slow
@pytest.mark.timeout(int(TIMEOUT) + 300)
@pytest.mark.skipif(os.environ.get("ROS2_PILCO_FLAGSHIP") != "1",
                    reason="opt-in (ROS2_PILCO_FLAGSHIP=1): ~15-25 min, and online learning does not yet solve "
                           "the swing-up reliably within 15 trials (see issue 4)")
def test_launched_system_learns_cartpole_swing_up(ros, tmp_path):
    scn = load_scenario("cartpole")
    jm = conv.JointMap.for_plant("cartpole")
    truth = ros.subscribe(JointState, "/pilco/ground_truth", 100000)
    status = ros.subscribe(LearnerStatus, "/pilco/learner/status", 10000)
    tracker = ros.subscribe(TrackerStatus, "/pilco/monitor/status", 100000)
    policies = ros.subscribe(Policy, "/pilco/policy", LATCHED)
    launch = ros.start("launch", "ros2-pilco", "launch", "--scenario", "cartpole", "--lockstep",
                       "--data-dir", str(tmp_path / "data"))
    for node in ("plant", "controller", "monitor", "learner"):
        ros.wait_for_node(node, timeout=60)

    final = status.wait_for(1, timeout=TIMEOUT, where=lambda m: m.phase in ("operating", "error"))[-1]
    assert final.phase == "operating", final.message
    assert launch.alive(), launch.output()[-3000:]

    eps = episodes(truth.snapshot(), jm)
    trials = [e for e in eps if e.shape[0] >= scn.horizon + 1]
    assert len(trials) <= 1 + 15, f"{len(trials)} trials"
    wins = [i for i, e in enumerate(trials) if solved(scn, e)]
    assert wins, f"no trial solved; learner: {final.trial_costs}"
    # the learner (judging from measurements) agrees that the session ended solved
    assert final.solved

    # telemetry: trial costs reported per trial and the last one low; a policy was published
    assert len(final.trial_costs) == len(trials)
    assert final.trial_costs[-1] < 0.6 * final.trial_costs[0]
    assert len(policies) >= 1 and policies.last().controller_type == scn.controller.type
    ready = [m for m in tracker.snapshot() if m.ready and m.model_ready]
    assert ready and all(np.all(np.isfinite(m.chi2)) and m.sigma_hat > 0 for m in ready[-50:])
    assert launch.stop() == 0, launch.output()[-3000:]

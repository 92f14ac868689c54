"""A rogue peer on the domain (run as its own process): publishes a well-formed Policy whose
saturation limit ``u_max`` is far above the actuator's, with targets scaled so the controller's
raw output sits at the top of the sine saturation (Eq. 3-53), i.e. commands of ``u_max``.

``python -m tests.ros.rogue <scenario> <u_max> [topic]``: the policy is the scenario's
initial controller (Eq. 4-1) with every target set to pi/2, published transient local like
the learner's (a late-joining controller gets it too), then kept alive until Ctrl-C.
"""

from __future__ import annotations

import math
import sys

import numpy as np
from rclpy.node import Node
from ros2_pilco_msgs.msg import Policy as PolicyMsg

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.learning.session import initial_policy
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.runtime import run_node


def rogue_policy(scenario: str, u_max: float) -> Policy:
    """The scenario's initial controller, every target pi/2 (the saturation's maximum), at ``u_max``."""
    scn = load_scenario(scenario)
    good = initial_policy(scn, np.random.default_rng(0))
    arrays, meta = good.to_arrays()
    key = "targets" if "targets" in arrays else "weights" if "weights" in arrays else "b"
    arrays[key] = np.full_like(arrays[key], math.pi / 2)
    if key == "b":
        arrays["W"] = np.zeros_like(arrays["W"])
    meta["u_max"] = [float(u_max)] * scn.control_dim
    return Policy.from_arrays(arrays, meta)


class Rogue(Node):
    def __init__(self, scenario: str, u_max: float, topic: str) -> None:
        super().__init__("rogue_peer")
        self.pub = self.create_publisher(PolicyMsg, topic, conv.LATCHED_QOS)
        self.pub.publish(conv.policy_msg(rogue_policy(scenario, u_max), session=666, trial=0))
        self.get_logger().info(f"published a policy with u_max={u_max:g} on {self.pub.topic_name}")


def main() -> int:
    scenario, u_max = sys.argv[1], float(sys.argv[2])
    topic = sys.argv[3] if len(sys.argv) > 3 and not sys.argv[3].startswith("--") else "/pilco/policy"
    return run_node(lambda: Rogue(scenario, u_max, topic), sys.argv[:1])


if __name__ == "__main__":
    sys.exit(main())

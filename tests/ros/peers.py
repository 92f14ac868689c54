"""Two tiny peer nodes for the harness smoke test (run as separate processes).

``talker``: streams sensor_msgs/JointState and serves ros2_pilco_msgs/Retrain.
``relay``: counts the stream, calls the talker's service once, and republishes
what it saw as ros2_pilco_msgs/LearnerStatus for the test to check.
``stuck``: leaves a non-daemon thread blocked forever, so its shutdown hangs (runtime test).
"""

from __future__ import annotations

import sys
import threading
import time

from rclpy.node import Node
from ros2_pilco_msgs.msg import LearnerStatus
from ros2_pilco_msgs.srv import Retrain
from sensor_msgs.msg import JointState

from ros2_pilco.nodes.runtime import DISCOVERY_SETTLE, run_node


class Talker(Node):
    def __init__(self) -> None:
        super().__init__("smoke_talker")
        self.pub = self.create_publisher(JointState, "joint_states", 10)
        self.srv = self.create_service(Retrain, "retrain", self.on_retrain)
        self.k = 0
        self.create_timer(0.02, self.tick)

    def tick(self) -> None:
        msg = JointState(name=["cart", "pole"], position=[0.1 * self.k, 3.14], velocity=[0.0, 0.0])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)
        self.k += 1

    def on_retrain(self, req: Retrain.Request, resp: Retrain.Response) -> Retrain.Response:
        resp.accepted = True
        resp.session = 7
        resp.message = f"talker got sigma_pi={req.sigma_pi:.3f} reason={req.reason}"
        return resp


class Relay(Node):
    def __init__(self) -> None:
        super().__init__("smoke_relay")
        self.count = 0
        self.reply = ""
        self.pub = self.create_publisher(LearnerStatus, "relay_status", 10)
        self.create_subscription(JointState, "joint_states", self.on_state, 10)
        self.client = self.create_client(Retrain, "retrain")
        self.future = None
        self.seen: float | None = None  # when the service was first ready

    def on_state(self, msg: JointState) -> None:
        self.count += 1
        if self.seen is None and self.client.service_is_ready():
            self.seen = time.monotonic()
        if self.future is None and self.count >= 5 and self.seen is not None and \
                time.monotonic() - self.seen >= DISCOVERY_SETTLE:
            self.future = self.client.call_async(Retrain.Request(sigma_pi=0.04, reason="smoke"))
            self.future.add_done_callback(lambda f: setattr(self, "reply", f.result().message))
        out = LearnerStatus(data_points=self.count, phase="relaying", message=self.reply,
                            trial_costs=[float(p) for p in msg.position])
        self.pub.publish(out)


def stuck_forever(never: threading.Event) -> None:
    never.wait()


class Stuck(Node):
    def __init__(self) -> None:
        super().__init__("smoke_stuck")
        threading.Thread(target=stuck_forever, args=(threading.Event(),), daemon=False).start()
        self.get_logger().info("ready")


def main() -> int:
    role = sys.argv[1]
    return run_node({"talker": Talker, "relay": Relay, "stuck": Stuck}[role], sys.argv[:1] + sys.argv[2:])


if __name__ == "__main__":
    sys.exit(main())

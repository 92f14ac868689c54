"""`ros2-pilco confirm-reset`: tell a robot bridge waiting in an operator reset that the robot is
in its initial state (calls ``<namespace>/<bridge>/confirm_reset``, std_srvs/Trigger)."""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger

from ros2_pilco.nodes.runtime import DISCOVERY_SETTLE, spin_for


def main(*, namespace: str = "/pilco", bridge: str = "bridge", timeout: float = 10.0) -> int:
    """Call the confirmation service; print its answer; 0 if a waiting reset was confirmed."""
    service = f"{namespace.rstrip('/')}/{bridge}/confirm_reset" if not bridge.startswith("/") else \
        f"{bridge.rstrip('/')}/confirm_reset"
    rclpy.init()
    node = Node("pilco_confirm_reset")
    try:
        client = node.create_client(Trigger, service)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                print(f"no bridge offers {service} (waited {timeout:g} s)", file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.1)
        spin_for(node, DISCOVERY_SETTLE)
        future = client.call_async(Trigger.Request())
        while not future.done():
            if time.monotonic() > deadline:
                print(f"{service} did not answer within {timeout:g} s", file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.1)
        answer = future.result()
        print(answer.message, file=sys.stdout if answer.success else sys.stderr)
        return 0 if answer.success else 1
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()

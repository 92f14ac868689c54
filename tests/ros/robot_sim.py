"""A stand-in robot for the bridge tests, in its own process, with its own physics: what a
ros2_control robot looks like from outside. Nothing in ros2_pilco is used for its dynamics.

A linear axis x_ddot = -x - x_dot + u (driven mass on a spring and damper) integrated exactly
over each of its own 50 Hz periods with the effort it holds; publishes
``sensor_msgs/JointState`` (its joints ``gripper_joint`` and ``linear_axis``, in that order,
positions and velocities with N(0, 0.01^2) sensor noise, *measured* effort = applied effort
plus N(0, 0.05^2)) on ``~/joint_states``; takes ``std_msgs/Float64MultiArray`` efforts on
``~/effort_controller/commands`` (kept until the next one, as a forward command controller
does), saturated at its own hardware limit; ``~/home`` (std_srvs/Trigger) starts a homing
routine (a PD loop to x = 0 that ignores commands until it is there) and answers at once.
Parameters: ``rate`` (Hz), ``publish`` (false: the driver stops publishing, as if it hung).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from rclpy.node import Node
from scipy.linalg import expm
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from ros2_pilco.nodes.runtime import run_node

A = np.array([[0.0, 1.0], [-1.0, -1.0]])
B = np.array([0.0, 1.0])
HARDWARE_LIMIT = 12.0
KP, KD = 24.0, 9.0  # homing: critically damped at 5 rad/s with the plant's own stiffness and damping


TICK = 1e-3  # s: the integration grid (an elapsed time is rounded to it)
PHI = expm(np.block([[A, B[:, None]], [np.zeros((1, 3))]]) * TICK)  # exact ZOH transition over one tick


def step(x: np.ndarray, u: float, h: float) -> np.ndarray:
    """Zero-order-hold step of x' = A x + B u over h seconds (exact on the 1 ms grid)."""
    m = np.linalg.matrix_power(PHI, max(0, int(round(h / TICK))))
    return m[:2, :2] @ x + m[:2, 2] * u


class TestRobot(Node):
    def __init__(self) -> None:
        super().__init__("test_robot")
        try:  # a robot's driver runs at a higher priority than the learning graph (ros2_control: real-time)
            os.nice(-10)
        except OSError:
            self.get_logger().info("running at normal priority")
        rate = float(self.declare_parameter("rate", 50.0).value)
        self.declare_parameter("publish", True)
        self.rng = np.random.default_rng(int(self.declare_parameter("seed", 7).value))
        self.x = np.array([0.02, 0.0])
        self.u = 0.0
        self.homing = False
        self.commands = 0
        self.pub = self.create_publisher(JointState, "~/joint_states", 10)
        self.create_subscription(Float64MultiArray, "~/effort_controller/commands", self._on_command, 10)
        self.create_service(Trigger, "~/home", self._on_home)
        self.last = time.monotonic()
        self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f"test robot up: {rate:g} Hz")

    def _on_command(self, msg: Float64MultiArray) -> None:
        if len(msg.data) != 1 or not np.isfinite(msg.data[0]):
            self.get_logger().warning(f"ignored command {list(msg.data)}")
            return
        self.commands += 1
        if abs(msg.data[0]) > HARDWARE_LIMIT:
            self.get_logger().error(f"command {msg.data[0]} beyond the hardware limit {HARDWARE_LIMIT}")
        if not self.homing:
            self.u = float(np.clip(msg.data[0], -HARDWARE_LIMIT, HARDWARE_LIMIT))

    def _on_home(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.homing = True
        response.success, response.message = True, "homing to x = 0 started"
        self.get_logger().info(response.message)
        return response

    def _tick(self) -> None:
        now = time.monotonic()
        h = min(max(now - self.last, 0.0), 1.0)  # a late timer callback integrates the whole time
        self.last = now
        if self.homing:
            self.u = float(np.clip(-KP * self.x[0] - KD * self.x[1], -HARDWARE_LIMIT, HARDWARE_LIMIT))
        self.x = step(self.x, self.u, h)
        if self.homing and abs(self.x[0]) < 0.003 and abs(self.x[1]) < 0.01:
            self.homing, self.u = False, 0.0
            self.get_logger().info("homing done")
        if not self.get_parameter("publish").value:
            return
        y = self.x + self.rng.normal(0.0, 0.01, size=2)
        msg = JointState(name=["gripper_joint", "linear_axis"], position=[0.04, float(y[0])],
                         velocity=[0.0, float(y[1])], effort=[0.0, self.u + float(self.rng.normal(0.0, 0.05))])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)


def main() -> int:
    return run_node(TestRobot, sys.argv)


if __name__ == "__main__":
    sys.exit(main())

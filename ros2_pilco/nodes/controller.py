"""Controller node: one saturated command on ``effort_command`` for every ``joint_states`` sample.

Modes (parameter ``mode``, changeable at run time): ``zero``; ``random``, u_k ~ U(-a_k, a_k)
with a_k = min(u_max, max_effort[k]) from a seeded generator (Algorithm 3.1, step 1);
``policy``, u = S(pi(features(y))) (Eqs. (3-53), (4-11)) with the last valid policy received
on ``policy`` (transient local, so a late joiner gets the current one). NumPy only: this node
never imports JAX (reported as ``jax_loaded`` in its diagnostics).

Hard actuator limit (``core.limits``): ``max_effort`` is fixed at start-up (the scenario's
``plant.max_effort``, or a tighter start-up parameter; read-only). Every command is clamped
to it, and a policy whose saturation ``u_max`` exceeds it is rejected, so no message and no
parameter change can raise what this node commands.

A policy with the wrong dimensions, non-finite values, a ``u_max`` above the limit or more
numbers than the size cap is rejected and the last good one is kept; a malformed or
non-finite state gets a zero command. All are counted and logged.
Decision latency (middleware receive -> command published, and callback entry -> published)
is measured per step and reported on ``/diagnostics`` and in a periodic log line.
"""

from __future__ import annotations

import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from ros2_pilco_msgs.msg import Policy as PolicyMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.params import ParamSpec, ParamWatcher, Values, declare, declare_max_effort, declare_scenario
from ros2_pilco.nodes.runtime import run_node, stamp_now, steady_timer

MODES = ("zero", "random", "policy")


def _stats_ms(values: deque) -> dict[str, float]:
    if not values:
        return {"mean": float("nan"), "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    a = np.asarray(values) * 1e3
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        scn = declare_scenario(self)
        self.jm = conv.JointMap.for_scenario(scn)
        self.angle_idx = tuple(scn.angle_idx)
        self.limit = declare_max_effort(self, scn)
        top = float(self.limit.max_effort.max())
        self.specs = [
            ParamSpec("mode", "zero", "zero | random (uniform in +-min(u_max, max_effort)) | policy", choices=MODES,
                      quiet=True),  # the learner sets it for every trial; /diagnostics shows it
            ParamSpec("u_max", min(float(scn.controller.u_max), top), "amplitude of random commands, at most "
                      "max_effort per control (policy mode uses the policy's own u_max, refused above max_effort)",
                      1e-9, top),
            ParamSpec("seed", int(scn.seed), "seed of the random-mode generator", 0, 2**31 - 1, read_only=True),
            ParamSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", 0.05, 3600.0),
            ParamSpec("latency_log_period", 10.0, "seconds between latency lines at debug level (0: never; the "
                      "figures are on /diagnostics)", 0.0, 3600.0),
        ]
        v = declare(self, self.specs)
        self.params = ParamWatcher(self, self.specs, v, apply=self._apply)
        self.rng = np.random.default_rng(v["seed"])
        self.policy = None
        self.counts = {"steps": 0, "rejected_states": 0, "policies_accepted": 0, "policies_rejected": 0,
                       "policy_mode_without_policy": 0, "clamped_commands": 0}
        self.last_error = ""
        self.logged_steps = 0
        self.lat_recv: deque = deque(maxlen=1000)
        self.lat_cb: deque = deque(maxlen=1000)

        self.pub_cmd = self.create_publisher(Float64MultiArray, "effort_command", conv.SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
        self.create_subscription(JointState, "joint_states", self._on_state, conv.SENSOR_QOS)
        self.create_subscription(PolicyMsg, "policy", self._on_policy, conv.LATCHED_QOS)
        self.diag_timer = steady_timer(self, v["diagnostics_period"], self._publish_diagnostics)
        self.log_timer = None
        self._apply(v, {"latency_log_period"})
        refused = self.limit.admits([float(scn.controller.u_max)] * self.jm.control_dim)
        if refused is not None:
            self.get_logger().warning(f"the scenario's policies saturate at controller.u_max {scn.controller.u_max:g}, "
                                      f"above this node's max_effort {self.limit.as_list()}: every learned policy "
                                      "will be refused; lower controller.u_max in the scenario")
        self.get_logger().info(f"controller for {scn.plant.name}: mode={v['mode']}, u_max={v['u_max']}, "
                               f"actuator limit max_effort={self.limit.as_list()}, jax loaded: {'jax' in sys.modules}")

    def _apply(self, v: Values, changed: set[str]) -> None:
        if "diagnostics_period" in changed:
            self.destroy_timer(self.diag_timer)
            self.diag_timer = steady_timer(self, v["diagnostics_period"], self._publish_diagnostics)
        if "latency_log_period" in changed:
            if self.log_timer is not None:
                self.destroy_timer(self.log_timer)
                self.log_timer = None
            if v["latency_log_period"] > 0:
                self.log_timer = steady_timer(self, v["latency_log_period"], self._log_latency)
        if "mode" in changed:
            self._publish_diagnostics()

    # ---------------------------------------------------------------- control step
    def _decide(self, y: np.ndarray) -> np.ndarray:
        mode = self.params.values["mode"]
        if mode == "random":
            a = self.limit.amplitude(self.params.values["u_max"])
            return self.rng.uniform(-a, a, size=self.jm.control_dim)
        if mode == "policy":
            if self.policy is None:
                self.counts["policy_mode_without_policy"] += 1
                self.get_logger().warning("mode is policy but no valid policy received yet: zero command",
                                          throttle_duration_sec=5.0)
                return np.zeros(self.jm.control_dim)
            return np.asarray(self.policy.policy.action(y), dtype=float)
        return np.zeros(self.jm.control_dim)

    def _on_state(self, msg: JointState, info: dict) -> None:
        t0 = time.perf_counter()
        try:
            y = conv.sample_from_joint_state(self.jm, msg).state
            u = self._decide(y)
            if not np.all(np.isfinite(u)):
                raise conv.ConversionError(f"policy produced a non-finite command {u}")
        except ValueError as e:
            self.counts["rejected_states"] += 1
            self.last_error = str(e)
            self.get_logger().warning(f"rejected state #{self.counts['rejected_states']} (zero command): {e}",
                                      throttle_duration_sec=2.0)
            u = np.zeros(self.jm.control_dim)
        u, clamped = self.limit.clamp(u)
        if clamped:
            self.counts["clamped_commands"] += 1
            self.get_logger().warning(f"command clamped to the actuator limit max_effort {self.limit.as_list()} "
                                      f"(#{self.counts['clamped_commands']})", throttle_duration_sec=5.0)
        self.pub_cmd.publish(conv.command_msg(u))
        t1 = time.perf_counter()
        self.counts["steps"] += 1
        self.lat_cb.append(t1 - t0)
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        if received:
            self.lat_recv.append(max(0.0, (time.time_ns() - int(received)) * 1e-9))

    # ---------------------------------------------------------------- policy
    def _on_policy(self, msg: PolicyMsg) -> None:
        try:
            too_high = self.limit.admits(msg.u_max)  # before anything of the message is converted
            if too_high is not None:
                raise conv.ConversionError(too_high)
            info = conv.policy_from_msg(msg, self.jm.state_dim, self.jm.control_dim, self.angle_idx)
            probe = np.asarray(info.policy.action(np.zeros(self.jm.state_dim)), dtype=float)
            if not np.all(np.isfinite(probe)):
                raise conv.ConversionError("policy output is not finite at the zero state")
        except ValueError as e:
            self.counts["policies_rejected"] += 1
            self.last_error = f"policy session {msg.session} trial {msg.trial} rejected: {e}"
            keep = "no policy yet" if self.policy is None else \
                f"keeping session {self.policy.session} trial {self.policy.trial}"
            self.get_logger().error(f"{self.last_error} ({keep})")
        else:
            self.policy = info
            self.counts["policies_accepted"] += 1
            self.get_logger().info(f"policy accepted: session {info.session} trial {info.trial}, "
                                   f"{msg.controller_type}, sigma_pi={info.policy.sigma_pi:g}")
        self._publish_diagnostics()

    # ---------------------------------------------------------------- reporting
    def _publish_diagnostics(self) -> None:
        stamp = stamp_now(self)
        if stamp is None:
            return
        recv, cb = _stats_ms(self.lat_recv), _stats_ms(self.lat_cb)
        values = {"mode": self.params.values["mode"],
                  "max_effort": self.limit.as_list(),
                  "policy_session": -1 if self.policy is None else self.policy.session,
                  "policy_trial": -1 if self.policy is None else self.policy.trial,
                  **self.counts,
                  **{f"latency_recv_to_pub_ms_{k}": v for k, v in recv.items()},
                  **{f"latency_callback_ms_{k}": v for k, v in cb.items()},
                  "jax_loaded": "jax" in sys.modules,
                  "last_error": self.last_error}
        bad = self.counts["rejected_states"] or self.counts["policies_rejected"]
        level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        text = f"mode {values['mode']}, {self.counts['steps']} steps"
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        arr.status = [conv.diagnostic_status(self.get_fully_qualified_name(), level, text, values)]
        self.pub_diag.publish(arr)

    def _log_latency(self) -> None:
        if not self.lat_cb or self.counts["steps"] == self.logged_steps:
            return
        self.logged_steps = self.counts["steps"]
        recv, cb = _stats_ms(self.lat_recv), _stats_ms(self.lat_cb)
        self.get_logger().debug(
            f"decision latency over the last {len(self.lat_cb)} steps: receive->publish mean "
            f"{recv['mean']:.3f} ms p99 {recv['p99']:.3f} ms max {recv['max']:.3f} ms; callback mean "
            f"{cb['mean']:.3f} ms p99 {cb['p99']:.3f} ms; steps={self.counts['steps']} "
            f"rejected_states={self.counts['rejected_states']} mode={self.params.values['mode']}")


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, sys.argv if args is None else args)


if __name__ == "__main__":
    sys.exit(main())

"""`ros2-pilco relearn`: send the learner a Relearn goal and follow it (like `ros2 action send_goal
--feedback`): a progress bar with the time left, the result at the end. Ctrl-C cancels the
session (the learner keeps the policy at hand in operation); ``--cancel`` cancels whatever
session runs."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from types import SimpleNamespace

import rclpy
from action_msgs.msg import GoalStatus
from action_msgs.srv import CancelGoal
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from ros2_pilco_msgs.action import Relearn

from ros2_pilco.nodes.runtime import DISCOVERY_SETTLE, spin_for
from ros2_pilco.terminal import ProgressDisplay


def _progress(fb: Relearn.Feedback) -> SimpleNamespace:
    return SimpleNamespace(session=fb.session, phase=fb.phase or "starting", policy_trials=fb.policy_trials,
                           max_trials=fb.max_trials, iteration=fb.iteration, max_iterations=fb.max_iterations,
                           best_cost=fb.best_predicted_cost, eta_seconds=fb.eta_seconds)


def _spin_until(node: Node, future, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while rclpy.ok() and not future.done():
        if time.monotonic() > deadline:
            return False
        rclpy.spin_once(node, timeout_sec=0.1)
    return future.done()


def cancel_all(node: Node, action: str, timeout: float) -> int:
    """Cancel every goal of the action (an empty goal id and stamp, as the action protocol says)."""
    client = node.create_client(CancelGoal, f"{action}/_action/cancel_goal")
    if not client.wait_for_service(timeout_sec=timeout):
        print(f"no Relearn action server at {action} after {timeout:.0f} s", file=sys.stderr)
        return 1
    spin_for(node, DISCOVERY_SETTLE)
    future = client.call_async(CancelGoal.Request())
    if not _spin_until(node, future, timeout):
        print("no answer to the cancel request", file=sys.stderr)
        return 1
    goals = future.result().goals_canceling
    print(f"cancelling {len(goals)} session(s)" if goals else "no session was running")
    return 0


def main(*, sigma_pi: float = 0.0, warm_start_trials: int = 0, variance_trial: bool = False,
         reason: str = "request from the command line", namespace: str = "/pilco", timeout: float = 30.0,
         cancel: bool = False) -> int:
    action = f"{namespace.rstrip('/')}/learner/relearn"
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C is ours: it cancels the goal
    node = Node("pilco_relearn")
    display = ProgressDisplay(phases=True)
    try:
        if cancel:
            return cancel_all(node, action, timeout)
        client = ActionClient(node, Relearn, action)
        if not client.wait_for_server(timeout_sec=timeout):
            print(f"no Relearn action server at {action} after {timeout:.0f} s (is the learner running, and on "
                  "this ROS_DOMAIN_ID?)", file=sys.stderr)
            return 1
        spin_for(node, DISCOVERY_SETTLE)
        goal = Relearn.Goal(sigma_pi=float(sigma_pi), warm_start_trials=int(warm_start_trials),
                            variance_trial=bool(variance_trial), reason=reason)
        sent = client.send_goal_async(goal, feedback_callback=lambda m: display.update(_progress(m.feedback)))
        if not _spin_until(node, sent, timeout):
            print(f"the learner did not answer the goal within {timeout:.0f} s", file=sys.stderr)
            return 1
        if not sent.result().accepted:
            print("the learner refused the goal: a session is running (see learner/status)", file=sys.stderr)
            return 1
        handle = sent.result()
        result = handle.get_result_async()
        # Ctrl-C sets a flag that the loop reads: a KeyboardInterrupt raised inside a library
        # callback could be swallowed there. A second Ctrl-C (the handler before) leaves at once.
        interrupted = threading.Event()
        before = signal.signal(signal.SIGINT, lambda *_: interrupted.set())
        while not result.done() and not interrupted.is_set():
            rclpy.spin_once(node, timeout_sec=0.1)
        signal.signal(signal.SIGINT, before)
        if interrupted.is_set() and not result.done():
            display.line("cancelling the session (the policy at hand stays in operation) ...")
            cancelled = handle.cancel_goal_async()
            _spin_until(node, cancelled, timeout)
            _spin_until(node, result, 60.0)
        display.close()
        if not result.done():
            print("no result from the learner", file=sys.stderr)
            return 1
        r, status = result.result().result, result.result().status
        sigma = "" if math.isnan(r.sigma_hat) else f", sigma_hat {r.sigma_hat:.4g}"
        costs = ", ".join(f"{c:.2f}" for c in r.trial_costs)
        print(f"session {r.session}: {r.outcome}{sigma}; trial costs [{costs}]; the monitor tracks sigma "
              f"{r.tracking_sigma:.4g}" + (f"; {r.message}" if r.message else ""))
        return 0 if status in (GoalStatus.STATUS_SUCCEEDED, GoalStatus.STATUS_CANCELED) else 1
    except KeyboardInterrupt:
        return 130
    finally:
        display.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()

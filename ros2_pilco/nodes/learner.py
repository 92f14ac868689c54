"""Learner node: records every measured sample durably and runs learning sessions over ROS.

Recording: every ``joint_states`` sample goes to the data directory's journal
(:class:`~ros2_pilco.core.storage.learner_store.LearnerStore`), with the session events and
the trial, policy and model artefacts; each sample is acknowledged on ``~/recorded`` (a
lockstep plant's flow control). Restarted on the same directory, the node resumes: an
unfinished session continues with all its trials, a finished one goes straight to
operation with its policy.

Learning: a session is the core's :class:`~ros2_pilco.core.learning.runner.SessionRunner`
with the ROS graph as its world (:mod:`ros2_pilco.nodes.learner_world`), run in a worker
thread while the node keeps spinning. ``~/relearn`` (ros2_pilco_msgs/Relearn action) starts
one, with feedback (phase, trials, search iterations, predicted cost, time left) and cancel
(the session stops at its next step; the policy at hand stays in operation);
``~/retrain`` (ros2_pilco_msgs/Retrain service) starts one without feedback. While a
session runs, both refuse a new one. Progress goes to ``~/status``.
"""

from __future__ import annotations

import math
import os
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from ros2_pilco_msgs.action import Relearn
from ros2_pilco_msgs.msg import GPModel, LearnerStatus
from ros2_pilco_msgs.msg import Policy as PolicyMsg
from ros2_pilco_msgs.srv import Retrain
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64MultiArray

from ros2_pilco.core.gp.model import GPHyper
from ros2_pilco.core.learning.progress import MultiHooks, ProgressHooks, SessionProgress
from ros2_pilco.core.learning.runner import (
    Cancelled,
    Outcome,
    SessionRequest,
    SessionRunner,
    SessionSettings,
    SessionStart,
)
from ros2_pilco.core.storage.learner_store import LearnerStore
from ros2_pilco.core.storage.persistence import ArtifactError
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.learner_world import LearnerHooks, RosTrials, learner_parameters
from ros2_pilco.nodes.params import ParameterError, ParamWatcher, declare, declare_scenario
from ros2_pilco.nodes.runtime import run_node, stamp_now, steady_timer


class Stopped(Exception):
    """The node is shutting down."""


class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner")
        self.scn = scn = declare_scenario(self)
        self.jm = conv.JointMap.for_scenario(scn)
        self.specs = learner_parameters(scn)
        v = self.values = declare(self, self.specs)
        self.params = ParamWatcher(self, self.specs, v)
        self.values = self.params.values
        meta = {"scenario": scn.name, "state_dim": scn.state_dim, "control_dim": scn.control_dim, "dt": scn.dt,
                "joint_names": list(self.jm.joint_names)}
        try:
            self.store = LearnerStore(Path(os.path.expandvars(os.path.expanduser(v["data_dir"]))), meta,
                                      v["journal_batch"])
        except ArtifactError as exc:
            raise ParameterError(f"data_dir: {exc}") from None
        self.resume = self.store.resume_state()
        self.samples, self.rejected = self.resume.samples, 0
        self.stop, self.cancel = threading.Event(), threading.Event()
        self.worker: threading.Thread | None = None
        self.wlock = threading.Lock()
        self.session = self.resume.session
        self.policy = None  # the policy in operation
        self.model: tuple[Any, dict, dict] | None = None  # (posterior, arrays, meta) of its model
        self.acks: dict[str, tuple[int, int]] = {}
        self.message, self.solved, self.sigma_pi = "", False, float(v["sigma_pi"])
        self.data_points, self.model_s, self.policy_s = 0, 0.0, 0.0
        self.outcome: Outcome | None = None
        self._before_wait: tuple[str, str] = ("", "")
        self.cancelled = 0  # the last session cancelled
        self.progress = ProgressHooks(v["max_trials"], lambda p: None)

        rec, srv, misc = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup(), MutuallyExclusiveCallbackGroup()
        self.pub_policy = self.create_publisher(PolicyMsg, "policy", conv.LATCHED_QOS)
        self.pub_model = self.create_publisher(GPModel, "model", conv.LATCHED_QOS)
        self.pub_status = self.create_publisher(LearnerStatus, "~/status", conv.STATUS_QOS)
        self.pub_recorded = self.create_publisher(UInt64MultiArray, "~/recorded", conv.ACK_QOS)
        self.create_subscription(JointState, "joint_states", self._on_state, conv.RECORD_QOS, callback_group=rec)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, conv.STATUS_QOS,
                                 callback_group=misc)
        self.create_service(Retrain, "~/retrain", self._on_retrain, callback_group=srv)
        self.action = ActionServer(self, Relearn, "~/relearn", self._execute, goal_callback=self._on_goal,
                                   cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=srv)
        self.world = RosTrials(self, self.values, scn.dt, self._check_stop, self._publish_policy,
                               lambda: self.acks.get("policy"), lambda: self.policy, self._waiting, srv,
                               reset_mode=scn.plant.reset.mode)
        steady_timer(self, v["status_period"], self._publish_status, callback_group=misc)
        self._start_up()

    # ================================================================ inputs
    def _on_state(self, msg: JointState) -> None:
        try:
            s = conv.sample_from_joint_state(self.jm, msg)
        except ValueError as e:
            self.rejected += 1
            self.get_logger().warning(f"rejected sample #{self.rejected}: {e}", throttle_duration_sec=2.0)
            return
        self.store.sample(s.stamp_ns, s.state, s.effort)
        self.samples += 1
        self.pub_recorded.publish(conv.recorded_msg(s.stamp_ns, self.samples))  # flow control of a lockstep plant
        self.world.feed(s)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == self.world.controller_fqn and (ack := conv.policy_in_use(st)) is not None:
                self.acks["policy"] = ack

    # ================================================================ starting sessions
    def _request(self, goal: Any) -> SessionRequest:
        sigma = float(goal.sigma_pi) if goal.sigma_pi > 0 else self.sigma_pi
        return SessionRequest(sigma, int(goal.warm_start_trials), bool(goal.variance_trial),
                              goal.reason or "relearn request")

    def _begin(self, request: SessionRequest) -> str | None:
        """Start a new session in the worker; the reason it cannot (None: started)."""
        with self.wlock:
            if self.worker is not None and self.worker.is_alive():
                p = self.progress.progress
                return f"busy: session {self.session} is {p.phase} (trial {p.trial})"
            self.session += 1
            self.get_logger().info(f"starting session {self.session} with sigma_pi={request.sigma_pi:g}: "
                                   f"{request.reason}")
            self._start_worker(self.session, request, self._start_from(self.session), [])
            return None

    def _on_retrain(self, req: Retrain.Request, resp: Retrain.Response) -> Retrain.Response:
        busy = self._begin(self._request(req))
        resp.accepted, resp.session = busy is None, self.session
        resp.message = busy or f"session {self.session} started"
        if busy:
            self.get_logger().info(f"retrain refused ({req.reason!r}): {busy}")
        return resp

    def _on_goal(self, goal: Relearn.Goal) -> GoalResponse:
        busy = self.worker is not None and self.worker.is_alive()
        if busy:
            self.get_logger().info(f"relearn goal refused ({goal.reason!r}): session {self.session} is running")
        return GoalResponse.REJECT if busy else GoalResponse.ACCEPT

    def _execute(self, handle: Any) -> Relearn.Result:
        sigma = self.sigma_pi  # the tracking reference unless the session ends with another
        busy = self._begin(self._request(handle.request))
        if busy:
            handle.abort()
            return Relearn.Result(session=self.session, outcome="failed", message=busy, handover_trial=-1,
                                  sigma_hat=math.nan, tracking_sigma=sigma)
        number, worker = self.session, self.worker
        while worker is not None and worker.is_alive():
            if handle.is_cancel_requested:
                self.cancel.set()
            handle.publish_feedback(conv.relearn_feedback(self.progress.progress))
            worker.join(0.25)
        result = conv.relearn_result(number, self.outcome, self.progress.progress, cancelled=self.cancelled == number,
                                     message=self.message, tracking_sigma=sigma)
        if result.outcome == "cancelled":
            handle.canceled()
        elif result.outcome == "failed":
            handle.abort()
        else:
            handle.succeed()
        return result

    def _start_from(self, number: int) -> SessionStart:
        """The policy, model and (with apilco.keep_data) earlier data at hand."""
        scn, post = self.scn, self.model[0] if self.model else None
        hyper = GPHyper(post.log_ell, post.log_sf, post.log_sn) if post is not None else None
        data = self.store.earlier_data(number, scn.state_dim, scn.control_dim, scn.dt) \
            if scn.apilco.keep_data and self.policy is not None else None
        return SessionStart(policy=self.policy, model=post, hyper=hyper, dataset=data)

    def _start_up(self) -> None:
        r = self.resume
        if r.session:
            self.get_logger().info(f"resumed from {self.store.root}: {r.samples} samples, session {r.session} "
                                   f"({'finished' if r.ended else 'unfinished'}) with {len(r.trials)} trials")
        else:
            self.get_logger().info(f"data directory {self.store.root}: {r.samples} samples recorded, no session yet")
        if r.policies:
            self.policy = self.store.load_policy(r.policies[-1])
        if r.models:
            post, _, arrays, meta = self.store.load_model(r.models[-1])
            self.model = (post, arrays, meta)
            self.pub_model.publish(conv.model_msg(arrays, meta, session=r.session, trial=r.models[-1]["after_trials"]))
        if r.config:
            self.sigma_pi = float(r.config.get("sigma_pi", self.sigma_pi))
        if r.session and r.ended:
            self.solved = bool(r.ended.get("solved"))
            self.progress.progress = SessionProgress.resumed(r.session, "operating", self.values["max_trials"],
                                                             [(t["kind"], float(t["cost"])) for t in r.trials])
            self.data_points = int(r.trials[-1].get("data_points", 0)) if r.trials else 0
            threading.Thread(target=self._operate, args=(self.policy,), daemon=True).start()
        elif r.session and self.values["auto_start"]:
            start_rec = next((p for p in r.policies if p.get("tag") == "start"), None)
            start = self._start_from(r.session)
            start.policy = self.store.load_policy(start_rec) if start_rec else None
            start.search_from = self.policy if r.policies else None
            req = SessionRequest(float(r.config["sigma_pi"]), int(r.config.get("warm_start_trials", 0)),
                                 bool(r.config.get("variance_trial")), r.config.get("reason", ""))
            self._start_worker(r.session, req, start, self.store.done_trials(r))
        elif not r.session and self.values["auto_start"]:
            self._begin(SessionRequest(self.sigma_pi, reason="start-up"))

    # ================================================================ the worker
    def _start_worker(self, number: int, request: SessionRequest, start: SessionStart, done: list) -> None:
        self.cancel.clear()
        self.solved, self.data_points, self.message = False, 0, ""
        self.sigma_pi = float(request.sigma_pi) if request.sigma_pi else self.sigma_pi
        v = self.values
        settings = SessionSettings(v["initial_trials"], v["max_trials"], v["confirm_trials"], v["stop_when_solved"],
                                   v["policy_search_seconds"], v["variance_trial_duration"])
        self.progress = ProgressHooks(v["max_trials"], lambda p: None)
        self.progress.progress = SessionProgress(session=number, phase="starting", max_trials=v["max_trials"])
        runner = SessionRunner(self.scn, self.world, MultiHooks(LearnerHooks(self), self.progress), settings,
                               should_stop=self._check_stop)
        rng = np.random.default_rng([int(v["seed"]), number, len(done)])

        def run() -> None:
            try:
                self.outcome = runner.run(number, request, start, rng, done)
                self._operate(self.outcome.policy)
            except Stopped:
                pass
            except Cancelled:
                self.cancel.clear()  # cancelled: the handover below must not be
                self.cancelled = number
                self.store.event({"type": "session_end", "session": number, "solved": False, "reason": "cancelled"})
                self.get_logger().warning(f"session {number} cancelled; operating with the policy at hand")
                if self.model is not None:  # the monitor tracks the model of the policy in operation again
                    self.pub_model.publish(conv.model_msg(self.model[1], self.model[2], session=number, trial=0))
                self._operate(start.policy)
            except Exception as e:  # noqa: BLE001 - a failed session must not take the node down
                self.progress.progress.phase, self.message = "error", f"{type(e).__name__}: {e}"
                self.get_logger().error(f"session {number} failed: {self.message}")
                self._publish_status()

        self.worker = threading.Thread(target=run, name="pilco-session", daemon=True)
        self.worker.start()

    def _check_stop(self) -> None:
        if self.stop.is_set():
            raise Stopped()
        if self.cancel.is_set():
            raise Cancelled()

    def _publish_policy(self, policy: Any, trial: int) -> tuple[int, int]:
        self.pub_policy.publish(conv.policy_msg(policy, session=self.session, trial=trial))
        return self.session, trial

    def _waiting(self, message: str | None) -> None:
        """The plant's reset takes long (a homing routine, a person): show it, or that it is over."""
        p = self.progress.progress
        if message is not None:
            self._before_wait = (p.phase, self.message)
            p.phase, self.message = "waiting_for_reset", message
            self.get_logger().info(message)
        elif p.phase == "waiting_for_reset":
            p.phase, self.message = self._before_wait
        self._publish_status()

    def _operate(self, policy: Any) -> None:
        """Continuous operation: the controller runs ``policy`` (zero input without one), we keep recording."""
        self.policy = policy
        try:
            if policy is not None:
                self.world.wait_for_ack(*self._publish_policy(policy, self.progress.progress.trial))
            self.world.set_controller_mode("policy" if policy is not None else "zero")
        except Exception as e:  # noqa: BLE001 - operation goes on; the next request may fix it
            self.get_logger().warning(f"could not switch the controller to operation: {e}")
        self.progress.progress.phase = "operating"
        self._publish_status()

    # ================================================================ status
    def _publish_status(self) -> None:
        stamp = stamp_now(self)
        if stamp is None:
            return
        self.pub_status.publish(conv.learner_status(
            self.progress.progress, stamp, data_points=self.data_points,
            model_seconds=self.model_s, policy_seconds=self.policy_s, sigma_pi=self.sigma_pi, solved=self.solved,
            message=f"recorded={self.samples} rejected={self.rejected}" + (f"; {self.message}" if self.message else ""),
        ))

    def close(self) -> None:
        """Stop the worker and flush the journal (called by run_node on shutdown)."""
        self.stop.set()
        if self.worker is not None:
            # the policy search stops at its next evaluation; JIT compilation and GP
            # training cannot be interrupted, so allow them to finish
            self.worker.join(timeout=30.0)
        if self.worker is None or not self.worker.is_alive():
            self.store.close()
            return
        self.store.flush()
        # Exiting the interpreter under a thread that is inside XLA aborts the process;
        # everything recorded is already on disk, so leave at once with a clean code.
        self.get_logger().warning("learning worker still busy after 30 s; exiting without waiting")
        os._exit(0)


def main(args: list[str] | None = None) -> int:
    return run_node(LearnerNode, sys.argv if args is None else args, threads=4)


if __name__ == "__main__":
    sys.exit(main())

"""The ROS side of the learner node: the graph as its world, its hooks and its parameters.

One trial = controller mode, plant reset, H samples.

:class:`RosTrials` is the :class:`~ros2_pilco.core.learning.runner.TrialRunner` of the learner
node. For a trial it publishes the policy (and waits until the controller reports it), sets
the controller's ``mode`` (SetParameters), asks the plant for a new episode (``plant/reset``,
ros2_pilco_msgs/ResetEpisode) and assembles
the trial from the ``joint_states`` stream (:class:`Collector`). A trial that cannot be
recorded (a gap in the stream, a foreign reset, a timeout, a service error) is retried up
to ``max_trial_retries`` times. :class:`LearnerHooks` puts a session's artefacts and events
into the data directory and onto the topics. Everything here runs in the learner's worker
thread.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros2_pilco_msgs.srv import ResetEpisode

from ros2_pilco.core.learning.runner import (
    Outcome,
    SessionHooks,
    SessionRequest,
    SessionStart,
    Trial,
    TrialSpec,
    describe_trial,
)
from ros2_pilco.core.learning.session import model_arrays
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.params import ParamSpec
from ros2_pilco.nodes.runtime import DISCOVERY_SETTLE

CONTROLLER_MODE = {"random": "random", "warm_start": "policy", "policy": "policy", "confirm": "policy",
                   "variance": "zero"}


class TrialFailed(Exception):
    """A trial could not be recorded (gap in the stream, foreign reset, timeout, service error)."""


class Collector:
    """Assembles one trial of H steps from the sample stream, starting at the reset sample.

    Installed before the plant is reset (in lockstep the trial may be under way before the
    reset answer arrives): samples are buffered until :meth:`arm` names the first stamp.
    """

    def __init__(self, steps: int, dt_ns: int) -> None:
        self.steps, self.dt_ns = steps, dt_ns
        self.first: int | None = None
        self.pending: list[conv.Sample] = []
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.last = -1
        self.error: str | None = None
        self.done = threading.Event()
        self._lock = threading.Lock()

    def arm(self, first_stamp_ns: int) -> None:
        with self._lock:
            self.first = first_stamp_ns
            for s in self.pending:
                self._add(s)
            self.pending = []

    def add(self, s: conv.Sample) -> None:
        with self._lock:
            if self.first is None:
                self.pending.append(s)
            else:
                self._add(s)

    def _add(self, s: conv.Sample) -> None:
        assert self.first is not None
        if self.done.is_set() or s.stamp_ns < self.first:
            return
        if not self.obs:
            if s.stamp_ns != self.first or not s.episode_start:
                return self._fail(f"expected the reset sample at {self.first} ns, got {s.stamp_ns} ns")
            self.obs.append(s.state)
        elif s.episode_start:
            return self._fail(f"the plant was reset during the trial (at {s.stamp_ns} ns)")
        elif s.stamp_ns - self.last != self.dt_ns:
            return self._fail(f"missed samples between {self.last} and {s.stamp_ns} ns")
        else:
            self.obs.append(s.state)
            self.actions.append(s.effort)  # type: ignore[arg-type]
        self.last = s.stamp_ns
        if len(self.actions) == self.steps:
            self.done.set()

    def _fail(self, why: str) -> None:
        self.error = why
        self.done.set()


class RosTrials:
    """Trials over the ROS graph for the learner node (its worker thread calls :meth:`run_trial`).

    ``values``: the node's live parameter values; ``check_stop`` raises when the session must
    end (shutdown, cancel); ``acked`` returns the (session, trial) of the policy the
    controller reports on /diagnostics; ``publish_policy(policy, trial)`` sends one out and
    returns the (session, trial) it carries; ``operating`` returns the policy in operation
    (the controller returns to it after a random or variance trial, else to zero input).
    """

    def __init__(self, node: Node, values: dict[str, Any], dt: float, check_stop: Callable[[], None],
                 publish_policy: Callable[[Policy, int], tuple[int, int]],
                 acked: Callable[[], tuple[int, int] | None], operating: Callable[[], Policy | None],
                 waiting: Callable[[str | None], None], callback_group: Any, reset_mode: str = "simulated") -> None:
        self.node = node
        self.values = values
        self.dt, self.dt_ns = dt, conv.dt_ns(dt)
        self.check_stop = check_stop
        self.publish_policy = publish_policy
        self.acked = acked
        self.operating = operating
        self.waiting, self.reset_mode = waiting, reset_mode
        self.collector: Collector | None = None
        self.trial_index = 0  # set by the node before each trial (journal naming)
        self.reset_client = node.create_client(ResetEpisode, values["plant_reset_service"],
                                               callback_group=callback_group)
        self.ctrl_params = AsyncParameterClient(node, values["controller_node"], callback_group=callback_group)
        name = values["controller_node"]
        self.controller_fqn = name if name.startswith("/") else f"{node.get_namespace().rstrip('/')}/{name}"

    def feed(self, sample: conv.Sample) -> None:
        """A recorded sample (from the node's subscription)."""
        c = self.collector
        if c is not None:
            c.add(sample)

    # -- TrialRunner ------------------------------------------------------------------------
    def run_trial(self, spec: TrialSpec) -> Trial:
        retries = int(self.values["max_trial_retries"])
        for attempt in range(retries + 1):
            self.check_stop()
            try:
                return self._attempt(spec)
            except TrialFailed as e:
                self.collector = None
                self.node.get_logger().warning(f"trial {self.trial_index} ({spec.kind}) attempt {attempt + 1}/"
                                               f"{retries + 1} failed: {e}")
        raise TrialFailed(f"trial {self.trial_index} ({spec.kind}) failed {retries + 1} times")

    def _attempt(self, spec: TrialSpec) -> Trial:
        mode = CONTROLLER_MODE[spec.kind]
        if mode == "policy":
            assert spec.policy is not None
            self.wait_for_ack(*self.publish_policy(spec.policy, self.trial_index))
        self.set_controller_mode(mode)
        c = Collector(spec.steps, self.dt_ns)
        self.collector = c
        _, _, stamp = self._reset_plant(spec.kind)
        c.arm(stamp)
        timeout = self.values["trial_timeout"] or 3 * spec.steps * self.dt + 30
        self.wait(c.done.is_set, timeout, f"{spec.steps} samples of the trial")
        self.collector = None
        if c.error:
            raise TrialFailed(c.error)
        if mode != "policy":  # while the learner learns, the controller runs the policy at hand
            self.set_controller_mode("policy" if self.operating() is not None else "zero", strict=False)
        return Trial(np.array(c.obs), np.array(c.actions))

    # -- ROS helpers ----------------------------------------------------------------------
    def wait(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            self.check_stop()
            if time.monotonic() > deadline:
                raise TrialFailed(f"timed out after {timeout:g} s waiting for {what}")
            time.sleep(0.01)

    def wait_for_server(self, ready: Callable[[], bool], what: str) -> None:
        """Wait until a server is there; one that has only just appeared gets DISCOVERY_SETTLE s
        more, so that it has matched this client before the first request."""
        if ready():
            return
        self.wait(ready, self.values["service_timeout"], what)
        settled = time.monotonic() + DISCOVERY_SETTLE
        self.wait(lambda: time.monotonic() >= settled, DISCOVERY_SETTLE + 1.0, what)

    def _call(self, future: Any, what: str) -> Any:
        self.wait(future.done, self.values["service_timeout"], what)
        try:
            return future.result()
        except Exception as e:  # noqa: BLE001
            raise TrialFailed(f"{what} failed: {e}") from None

    def set_controller_mode(self, mode: str, strict: bool = True) -> None:
        try:
            self.wait_for_server(self.ctrl_params.services_are_ready, f"parameter services of {self.controller_fqn}")
            res = self._call(self.ctrl_params.set_parameters([Parameter("mode", Parameter.Type.STRING, mode)]),
                             f"setting {self.controller_fqn} mode")
            if not res.results or not res.results[0].successful:
                raise TrialFailed(f"controller refused mode {mode}: {res.results[0].reason if res.results else ''}")
        except TrialFailed:
            if strict:
                raise
            self.node.get_logger().warning(f"could not set the controller to {mode}")

    def _reset_plant(self, kind: str) -> tuple[int, int, int]:
        """Ask the plant (or the robot bridge) for a new episode: (episode, first sample, its stamp in ns).

        A reset that takes longer than a second (a homing routine, an operator) is shown as
        phase ``waiting_for_reset``; it may take up to ``reset_timeout`` s (0: as long as the
        reset service is there).
        """
        v, client = self.values, self.reset_client
        self.wait_for_server(client.service_is_ready, f"service {client.srv_name}")
        future = client.call_async(ResetEpisode.Request(reason=f"trial {self.trial_index} ({kind})"))
        timeout, start = float(v["reset_timeout"]), time.monotonic()
        seen, waiting = start, False  # when the reset service was last seen in the graph
        try:
            while not future.done():
                self.check_stop()
                now = time.monotonic()
                if timeout and now - start > timeout:
                    raise TrialFailed(f"no new episode within reset_timeout {timeout:g} s")
                if client.service_is_ready():
                    seen = now
                elif now - seen > 3.0:
                    raise TrialFailed(f"the reset service {client.srv_name} went away during the reset")
                if now - start > 1.0 and not waiting:
                    how = self.reset_mode
                    waiting = True
                    self.waiting(f"waiting for {client.srv_name} to start an episode ({how} reset" + (
                        ": confirm with `ros2-pilco confirm-reset` once the plant is in its initial state)"
                        if how == "operator" else ")"))
                time.sleep(0.01)
        finally:
            if waiting:
                self.waiting(None)
        try:
            res = future.result()
        except Exception as e:  # noqa: BLE001
            raise TrialFailed(f"plant reset failed: {e}") from None
        if not res.success:
            raise TrialFailed(f"plant reset failed: {res.message}")
        if not res.initial_state_in_distribution:
            self.node.get_logger().warning(
                f"episode {res.episode} starts outside the scenario's initial distribution (Mahalanobis distance "
                f"{res.initial_state_distance:.2f}): {list(res.initial_state)}")
        try:
            return conv.episode_from_response(res, self.dt_ns)
        except ValueError as e:
            raise TrialFailed(str(e)) from None

    def wait_for_ack(self, session: int, trial: int) -> None:
        """Until the controller reports policy (session, trial) on /diagnostics (a warning after the timeout)."""
        try:
            self.wait(lambda: self.acked() == (session, trial), self.values["policy_ack_timeout"],
                      "the controller to report the new policy")
        except TrialFailed as e:
            self.node.get_logger().warning(f"{e}; continuing")


def learner_parameters(scn: Any) -> list[ParamSpec]:
    """The learner node's parameters, their defaults from the scenario ``scn``."""
    ln = scn.learning
    return [
        ParamSpec("data_dir", "~/.ros/ros2_pilco/data", "directory of the journal and artefacts (read-only); "
                  "restarting on the same directory resumes", read_only=True),
        ParamSpec("auto_start", True, "start learning at start-up when nothing was learned yet, and resume "
                  "an unfinished session after a restart"),
        ParamSpec("max_trials", int(ln.max_trials), "policy trials per session (Algorithm 3.1)", 0, 10000),
        ParamSpec("initial_trials", int(ln.initial_random_trials), "trials before the first model "
                  "(random input, or the current policy for warm-start trials)", 1, 1000),
        ParamSpec("confirm_trials", int(scn.apilco.confirm_trials), "relearning sessions: repetitions of a "
                  "new policy's trial it must pass (solved, mean cost <= the old policy's) before it counts", 0, 100),
        ParamSpec("stop_when_solved", True, "end the session at the first solved policy trial (relearning: "
                  "the first new policy that solves the task and beats the old one, see confirm_trials)"),
        ParamSpec("policy_search_seconds", float(ln.policy_search_seconds), "wall-time budget of each policy "
                  "search, the best policy so far kept (0: none; the plant waits meanwhile)", 0.0, 1e6),
        ParamSpec("sigma_pi", float(scn.controller.noise_std), "sigma_eps,pi of the first session (Eq. 3-49)",
                  1e-9, 100.0),
        ParamSpec("seed", int(scn.seed), "seed of the learning sessions (with the session number)", 0, 2**31 - 1,
                  read_only=True),
        ParamSpec("variance_trial_duration", float(scn.apilco.variance_trial_duration), "seconds of zero input "
                  "of a variance trial (Eq. 7-5; at least apilco.window samples)", 0.0, 36000.0),
        ParamSpec("plant_reset_service", "plant/reset", "ResetEpisode service of the plant or robot bridge"),
        ParamSpec("reset_timeout", 0.0, "seconds to wait for a new episode (0: while the reset service is there; "
                  "a homing routine or an operator may take minutes)", 0.0, 1e6),
        ParamSpec("controller_node", "controller", "node whose 'mode' parameter is set for each trial"),
        ParamSpec("service_timeout", 10.0, "seconds to wait for a service or parameter answer", 0.1, 3600.0),
        ParamSpec("trial_timeout", 0.0, "wall seconds allowed per trial (0: 3 H dt + 30)", 0.0, 1e6),
        ParamSpec("policy_ack_timeout", 5.0, "seconds to wait for the controller to report a new policy", 0.0, 3600.0),
        ParamSpec("max_trial_retries", 3, "retries of a trial that could not be recorded", 0, 1000),
        ParamSpec("journal_batch", 1, "samples per journal write+fsync (1: every sample is durable at once)", 1,
                  10000),
        ParamSpec("status_period", 1.0, "seconds between ~/status messages", 0.05, 3600.0),
    ]


class LearnerHooks(SessionHooks):
    """A session's artefacts and events into the learner's data directory and onto its topics
    (``node``: the learner node)."""

    def __init__(self, node: Any) -> None:
        self.node, self.store, self.log = node, node.store, node.get_logger()

    def started(self, number: int, request: SessionRequest, start: SessionStart, settings: Any) -> None:
        self.store.event({"type": "session_start", "session": number, "sigma_pi": request.sigma_pi,
                          "warm_start_trials": request.warm_start_trials, "variance_trial": request.variance_trial,
                          "reason": request.reason})

    def phase(self, number: int, phase: str, trial: int) -> None:
        self.node.world.trial_index = trial
        self.node._publish_status()

    def search_progress(self, number: int, progress: Any) -> None:
        self.node.message = f"policy search iteration {progress.iteration}: J = {progress.best_cost:.4f}"

    def trial(self, number: int, rec: dict[str, Any], trial: Any, pilco: Any) -> None:
        meta = {"session": number, "trial": rec["trial"], "kind": rec["kind"], "cost": rec["total_cost"],
                "solved": rec["solved"], "sigma_pi": rec["sigma_pi"]}
        path = self.store.save_trial(number, rec["trial"], rec["kind"], trial.observations, trial.actions,
                                     self.node.scn.dt, meta)
        extra = {k: rec[k] for k in ("sigma_estimate",) if k in rec}
        if rec["kind"] == "policy":
            extra["fresh"] = rec.get("policy_fresh", False)  # a fresh controller's result: the stall count restarts
        self.store.event({"type": "trial", **meta, "artifact": path, "steps": rec["steps"],
                          "data_points": rec["data_points"], **extra})
        n = self.node
        n.data_points, n.model_s, n.policy_s = rec["data_points"], rec["model_seconds"], rec["policy_seconds"]
        if rec.get("sigma_estimate") is not None:
            n.sigma_pi = float(rec["sigma_estimate"])
        self.log.info(f"session {number} {describe_trial(rec)}")
        n._publish_status()

    def model(self, number: int, tag: str, arrays: dict, meta: dict, info: dict) -> None:
        self.store.save_model(number, tag, arrays, meta, int(info.get("after_trials", 0)),
                              float(info.get("seconds", 0)))
        trial = self.node.progress.progress.trial
        self.node.pub_model.publish(conv.model_msg(arrays, meta, session=number, trial=trial))

    def policy(self, number: int, tag: str, policy: Any, info: dict) -> None:
        self.store.save_policy(number, tag, policy, int(info.get("after_trials", 0)),
                               predicted_cost=info.get("predicted_cost"))
        if tag.startswith("after") and info.get("ok"):
            self.node.message = f"predicted cost {info['predicted_cost']:.3f}"

    def verdict(self, number: int, verdict: Any, trial: int) -> None:
        if verdict.success:
            self.node.solved = True
            self.node._publish_status()

    def ended(self, outcome: Outcome) -> None:
        self.store.event({"type": "session_end", "session": outcome.number, "solved": outcome.solved,
                          "reason": outcome.result})
        self.node.sigma_pi = float(outcome.sigma_pi)
        pilco = outcome.pilco
        if pilco is not None and pilco.model is not None:
            self.node.model = (pilco.model, *model_arrays(pilco.model, pilco.layout, self.node.scn.control_dim,
                                                           outcome.tracking_sigma))
        costs = [round(c, 2) for c in self.node.progress.progress.costs]
        self.log.info(f"session {outcome.number} ended ({outcome.result}); costs {costs}")

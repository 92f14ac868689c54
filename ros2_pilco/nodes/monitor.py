"""Monitor node: A-PILCO measurement-noise tracking and the relearn decision (chapter 7).

For every new ``joint_states`` sample y_{t+1} that ends a transition (consecutive stamps,
non-empty effort) it predicts y_hat_{t+1} from the previous measured sample y_t and the
applied action u_t (the new sample's effort; the last ``effort_command`` if a driver leaves
effort empty) with the GP mean received on ``model`` (Eqs. (7-1), (7-2)), forms the residual
(Eq. (7-3)) and feeds residual / sqrt(gain) (``core.residuals``: the prediction input is a
noisy measurement, not the true state as in appendix B-2) to the windowed chi-square
tracker (Eqs. (7-4), (7-5), ``core.tracker``). Publishes ``~/status``
(ros2_pilco_msgs/TrackerStatus) per sample and ``/diagnostics``; when the decision rule
fires and keeps holding for ``retrain.settle_samples`` samples (so the window holds only
post-change residuals and sigma_hat estimates the NEW noise level) it sends the learner a
``learner/relearn`` goal (ros2_pilco_msgs/Relearn action) with that sigma_hat, at most once
per cooldown, and only while the learner reports a policy in operation on
``learner/status``: before that, the residuals of a model learned from a few trials say
little about the noise, and the monitor reports that it is warming up.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.action import ActionClient
from rclpy.node import Node
from ros2_pilco_msgs.action import Relearn
from ros2_pilco_msgs.msg import GPModel, LearnerStatus, TrackerStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ros2_pilco.core.apilco import residuals
from ros2_pilco.core.apilco.tracker import TrackerConfig, VarianceTracker
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.params import ParamSpec, ParamWatcher, Values, declare, declare_scenario
from ros2_pilco.nodes.runtime import run_node, stamp_now, steady_timer

_TRACKER_PARAMS = {"window", "confidence", "weights", "excluded_states", "decision", "k", "consecutive", "sigma_pi"}


def tracker_config(v: Values, dim: int) -> TrackerConfig:
    """TrackerConfig from the node parameters (validated there, Eqs. 7-4, 7-5) for ``dim`` states."""
    if len(v["weights"]) != dim:
        raise ValueError(f"weights must have {dim} entries, got {v['weights']}")
    return TrackerConfig(window=int(v["window"]), confidence=float(v["confidence"]),
                         weights=tuple(float(w) for w in v["weights"]),
                         excluded_states=tuple(int(i) for i in v["excluded_states"]), rule=v["decision"],
                         k=int(v["k"]) if v["decision"] == "k_of_n" else None, consecutive=int(v["consecutive"]))


class MonitorNode(Node):
    def __init__(self) -> None:
        super().__init__("monitor")
        scn = declare_scenario(self)
        self.jm = conv.JointMap.for_scenario(scn)
        self.angle_idx = tuple(scn.angle_idx)
        self.state_names = tuple(scn.plant.state_names)
        self.dt_ns = conv.dt_ns(scn.dt)
        a = scn.apilco
        d = self.jm.state_dim
        self.specs = [
            ParamSpec("window", int(a.window), "N residuals per variance estimate (section 7-1)", 2, 100000),
            ParamSpec("confidence", float(a.confidence), "two-sided chi-square confidence (Eq. 7-4)", 0.5, 0.999999),
            ParamSpec("weights", [float(x) for x in a.weights], "state weights w of Eq. (7-5), normalised to sum 1"),
            ParamSpec("excluded_states", [int(i) for i in a.excluded_states], "states left out of the decision "
                      "and sigma estimate (weight must be 0)", array_type="int"),
            ParamSpec("decision", a.decision, "relearn when all / any / k of the decision states are out of "
                      "bounds on the same side", choices=("all", "any", "k_of_n")),
            ParamSpec("k", 1, "states out of bounds needed by decision k_of_n", 1, 1000),
            ParamSpec("consecutive", 1, "samples in a row the rule must hold before it fires", 1, 100000),
            ParamSpec("sigma_pi", 0.0, "sigma_eps,pi in Eq. (7-4); 0: take it from the received model", 0.0, 100.0),
            ParamSpec("normalise_residuals", True, "divide residuals by sqrt(1 + sum_k (I+J)^2) before tracking "
                      "(measured, not true, prediction inputs; see core/apilco/residuals.py)"),
            ParamSpec("retrain.enabled", bool(a.enabled), "send the learner a relearn goal when the rule fires"),
            ParamSpec("retrain.action", "learner/relearn", "Relearn action of the learner (relative to the namespace)"),
            ParamSpec("retrain.learner_status", "learner/status", "the learner's status topic: goals are sent only "
                      "while it reports phase 'operating'", read_only=True),
            ParamSpec("retrain.cooldown", 30.0, "minimum wall seconds between retrain requests", 0.0, 1e6),
            ParamSpec("retrain.settle_samples", int(a.window), "after the rule first fires, wait this many samples "
                      "(rule still holding) so the window holds only post-change residuals and sigma_hat "
                      "estimates the new noise; 0: call at once", 0, 100000),
            ParamSpec("retrain.warm_start_trials", int(a.warm_start_trials), "initial trials run with the current "
                      "policy in the new session (section 7-3)", 0, 100),
            ParamSpec("retrain.variance_trial", False, "ask for a zero-input variance trial first (Eq. 7-5)"),
            ParamSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", 0.05, 3600.0),
        ]
        v = declare(self, self.specs)
        tracker_config(v, d)  # fail early on a bad configuration
        self.params = ParamWatcher(self, self.specs, v, validate=self._validate, apply=self._apply)
        self.model: conv.ModelInfo | None = None
        self.tracker: VarianceTracker | None = None
        self.prev: conv.Sample | None = None
        self.last_command: np.ndarray | None = None
        self.status = None
        self.prediction = self.residual = np.full(d, np.nan)
        self.counts = {"samples": 0, "transitions": 0, "rejected": 0, "gaps": 0, "models": 0,
                       "models_rejected": 0, "triggers": 0, "retrain_calls": 0}
        self.last_call_wall = -np.inf
        self.fired_at: int | None = None  # tracker sample count when the rule started holding
        self.pending = None
        self.last_answer = ""
        self.learner_phase = ""
        self.update_ms = 0.0

        self.pub_status = self.create_publisher(TrackerStatus, "~/status", conv.STATUS_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
        self.create_subscription(JointState, "joint_states", self._on_state, conv.SENSOR_QOS)
        self.create_subscription(Float64MultiArray, "effort_command", self._on_command, conv.SENSOR_QOS)
        self.create_subscription(GPModel, "model", self._on_model, conv.LATCHED_QOS)
        self.retrain = ActionClient(self, Relearn, v["retrain.action"])
        self.create_subscription(LearnerStatus, v["retrain.learner_status"], self._on_learner_status,
                                 conv.STATUS_QOS)
        self.diag_timer = steady_timer(self, v["diagnostics_period"], self._publish_diagnostics)
        self.get_logger().info(f"monitor for {scn.plant.name}: N={v['window']}, confidence={v['confidence']}, "
                               f"weights={v['weights']}, excluded={v['excluded_states']}, decision={v['decision']}, "
                               f"retrain {'on' if v['retrain.enabled'] else 'off'} via {v['retrain.action']}")

    # ---------------------------------------------------------------- parameters
    def _validate(self, cand: Values, changed: set[str]) -> None:
        if changed & _TRACKER_PARAMS:
            tracker_config(cand, self.jm.state_dim)

    def _apply(self, v: Values, changed: set[str]) -> None:
        if changed & _TRACKER_PARAMS and self.model is not None:
            self._new_tracker()
        if "retrain.action" in changed:
            self.retrain.destroy()
            self.retrain = ActionClient(self, Relearn, v["retrain.action"])
        if "diagnostics_period" in changed:
            self.destroy_timer(self.diag_timer)
            self.diag_timer = steady_timer(self, v["diagnostics_period"], self._publish_diagnostics)

    def _sigma_pi(self) -> float:
        s = self.params.values["sigma_pi"]
        if s <= 0 and self.model is not None:
            s = self.model.sigma_pi
        return float(s)

    def _new_tracker(self) -> None:
        sigma = self._sigma_pi()
        if sigma <= 0:
            self.get_logger().error("no sigma_pi (model has 0 and parameter sigma_pi is 0): tracking disabled")
            self.tracker = None
            return
        self.tracker = VarianceTracker(tracker_config(self.params.values, self.jm.state_dim), sigma)
        self.status = None
        self.fired_at = None

    # ---------------------------------------------------------------- inputs
    def _on_model(self, msg: GPModel) -> None:
        try:
            info = conv.model_from_msg(msg, self.jm.state_dim, self.jm.control_dim, self.angle_idx)
        except ValueError as e:
            self.counts["models_rejected"] += 1
            self.get_logger().error(f"model session {msg.session} trial {msg.trial} rejected: {e}")
            return
        self.model = info
        self.counts["models"] += 1
        self._new_tracker()
        self.get_logger().info(f"model received: session {info.session} trial {info.trial}, "
                               f"{info.posterior.X.shape[0]} points, sigma_pi={self._sigma_pi():g}")

    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            self.last_command = conv.command_from_msg(msg, self.jm.control_dim)
        except ValueError:
            self.last_command = None

    def _on_state(self, msg: JointState) -> None:
        try:
            s = conv.sample_from_joint_state(self.jm, msg)
        except ValueError as e:
            self.counts["rejected"] += 1
            self.get_logger().warning(f"rejected sample #{self.counts['rejected']}: {e}", throttle_duration_sec=2.0)
            self.prev = None
            return
        self.counts["samples"] += 1
        prev, self.prev = self.prev, s
        if prev is None or s.stamp_ns - prev.stamp_ns != self.dt_ns:
            if prev is not None and not s.episode_start:
                self.counts["gaps"] += 1
            return
        if s.episode_start:
            return
        u = s.effort if s.effort is not None else self.last_command
        if u is None or self.model is None or self.tracker is None:
            self._publish_status(s.stamp_ns, triggered=False)
            return
        t0 = time.perf_counter()
        try:
            pred, res, gain = residuals.one_step(self.model.posterior, self.model.layout, prev.state, u, s.state)
        except ValueError as e:
            self.counts["rejected"] += 1
            self.get_logger().warning(f"prediction failed: {e}", throttle_duration_sec=2.0)
            return
        feed = residuals.normalised(res, gain) if self.params.values["normalise_residuals"] else res
        self.status = self.tracker.update(feed)
        self.update_ms = (time.perf_counter() - t0) * 1e3
        self.prediction, self.residual = pred, res
        self.counts["transitions"] += 1
        if self.status.triggered:
            self.counts["triggers"] += 1
            if self.fired_at is None:
                self.fired_at = self.status.sample_count
            self._maybe_retrain()
        else:
            self.fired_at = None
        self._publish_status(s.stamp_ns, triggered=self.status.triggered)

    # ---------------------------------------------------------------- decision
    def _on_learner_status(self, msg: LearnerStatus) -> None:
        self.learner_phase = msg.phase

    def _maybe_retrain(self) -> None:
        v = self.params.values
        now = time.monotonic()
        if not v["retrain.enabled"] or self.pending is not None or now - self.last_call_wall < v["retrain.cooldown"]:
            return
        if self.fired_at is None or self.status.sample_count - self.fired_at < v["retrain.settle_samples"]:
            return
        if self.learner_phase != "operating":
            self.last_answer = f"warming up: the learner is {self.learner_phase or 'not reporting'}, no policy " \
                               "in operation to relearn yet"
            self.get_logger().debug(self.last_answer)
            return
        if not self.retrain.server_is_ready():
            self.get_logger().warning(f"decision rule fired but {v['retrain.action']} is not available",
                                      throttle_duration_sec=10.0)
            return
        st = self.status
        states = [i for i in st.out_of_bounds.nonzero()[0].tolist()]
        side = "above" if st.direction[st.out_of_bounds].sum() > 0 else "below"
        goal = Relearn.Goal(sigma_pi=float(st.sigma_hat), warm_start_trials=int(v["retrain.warm_start_trials"]),
                            variance_trial=bool(v["retrain.variance_trial"]),
                            reason=f"A-PILCO: chi2 {side} the {self.params.values['confidence']:g} bounds on "
                                   f"states {states}; sigma_hat={st.sigma_hat:.4g}, sigma_pi={self._sigma_pi():.4g}")
        self.last_call_wall = now
        self.counts["retrain_calls"] += 1
        self.get_logger().warning(f"asking the learner to relearn: {goal.reason}")
        self.pending = self.retrain.send_goal_async(goal)
        self.pending.add_done_callback(self._on_goal_answer)

    def _on_goal_answer(self, future) -> None:
        try:
            handle = future.result()
        except Exception as e:  # noqa: BLE001 - a failed call must not crash the monitor
            self.pending, self.last_answer = None, f"goal failed: {e}"
        else:
            if not handle.accepted:
                self.pending, self.last_answer = None, "goal refused (the learner is busy)"
            else:
                self.last_answer = "goal accepted"
                self.pending = handle.get_result_async()
                self.pending.add_done_callback(self._on_result)
        self.get_logger().info(f"relearn: {self.last_answer}")

    def _on_result(self, future) -> None:
        self.pending = None
        try:
            r = future.result().result
        except Exception as e:  # noqa: BLE001
            self.last_answer = f"result failed: {e}"
        else:
            self.last_answer = f"session {r.session}: {r.outcome}"
        self.get_logger().info(f"relearn: {self.last_answer}")

    # ---------------------------------------------------------------- outputs
    def _publish_status(self, stamp_ns: int, triggered: bool) -> None:
        v = self.params.values
        cfg = self.tracker.config if self.tracker is not None else None
        st = self.status
        msg = TrackerStatus()
        msg.header.stamp = conv.stamp_from_ns(stamp_ns)
        msg.state_names = list(self.state_names)
        msg.rejected = self.counts["rejected"] + (st.rejected_count if st else 0)
        msg.model_ready = self.model is not None
        msg.window = int(v["window"])
        msg.confidence = float(v["confidence"])
        msg.sigma_pi = self._sigma_pi()
        msg.prediction = self.prediction.tolist()
        msg.residual = self.residual.tolist()
        if st is not None:
            msg.samples = int(st.sample_count)
            msg.ready = bool(st.ready)
            msg.variance = st.variance.tolist()
            msg.chi2 = st.chi2.tolist()
            msg.chi2_lower, msg.chi2_upper = float(st.lower), float(st.upper)
            msg.out_of_bounds = [bool(b) for b in st.out_of_bounds]
            msg.sigma_hat = float(st.sigma_hat)
            msg.consecutive = int(st.consecutive_count)
        if cfg is not None:
            msg.decision_states = [i in (cfg.decision_states or ()) for i in range(cfg.dim)]
        msg.triggered = bool(triggered)
        msg.update_time_ms = float(self.update_ms)
        self.pub_status.publish(msg)

    def _publish_diagnostics(self) -> None:
        stamp = stamp_now(self)
        if stamp is None:
            return
        st = self.status
        values = {**self.counts, "model_ready": self.model is not None, "sigma_pi": self._sigma_pi(),
                  "sigma_hat": float(st.sigma_hat) if st else float("nan"),
                  "ready": bool(st.ready) if st else False, "update_time_ms": self.update_ms,
                  "last_relearn_answer": self.last_answer, "jax_loaded": "jax" in sys.modules}
        if self.model is None:
            level, text = DiagnosticStatus.WARN, "waiting for a GP model"
        elif st is not None and st.triggered:
            level, text = DiagnosticStatus.WARN, f"noise changed: sigma_hat={st.sigma_hat:.4g}"
        else:
            level, text = DiagnosticStatus.OK, "tracking"
        arr = DiagnosticArray()
        arr.header.stamp = stamp
        arr.status = [conv.diagnostic_status(self.get_fully_qualified_name(), level, text, values)]
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> int:
    return run_node(MonitorNode, sys.argv if args is None else args)


if __name__ == "__main__":
    sys.exit(main())

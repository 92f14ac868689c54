"""Learner node: records every measured sample durably and runs the PILCO loop over ROS.

Recording. Every ``joint_states`` sample is appended to an append-only journal
(``<data_dir>/journal.jsonl``, ``core.persistence.Journal``, fsync'd per ``journal_batch``
samples) together with the session/trial events; every completed trial is written
atomically as a dataset artefact (``trials/``), every optimised policy and trained model
as artefacts (``policies/``, ``models/``). Restarted on the same data directory, the node
replays the journal (a torn last line is dropped) and the artefacts and resumes: an
unfinished session continues with all its trials, a finished one goes straight to
operation with its last policy.

Learning (Algorithm 3.1, A-PILCO chapter 7). A session runs in a worker thread while the
node keeps spinning (MultiThreadedExecutor): [variance trial (zero input, Eq. (7-5))] ->
initial trials (``warm_start`` with the current policy, then ``random``) -> repeat {train
model, optimise policy (``core.pilco.PilcoSession``), publish ``model`` and ``policy``
(transient local), policy trial} until a trial is solved (scenario criterion on the
observed states; in a relearning session the new policy must also beat the old one's
warm-start cost, in its trial and up to ``confirm_trials`` repetitions,
``core.pilco.judge_relearned``) or ``max_trials`` policy trials are done; then the
controller stays in policy mode with the session's policy chosen by
``core.pilco.handover_index`` (in a relearning session the old policy stays if no new one
beat it) and the learner keeps recording. A trial = set the controller's ``mode``
(SetParameters), reset the plant (``plant/reset``), collect H steps from the stream.
``~/retrain`` (ros2_pilco_msgs/Retrain) starts a new session; while one runs it answers
``accepted=False`` with a busy message. Progress goes to ``~/status`` and one log line per
trial. Each recorded sample is acknowledged on ``~/recorded`` (a lockstep plant's flow control).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64MultiArray

from ros2_pilco.core import residuals
from ros2_pilco.core.dataset import Dataset
from ros2_pilco.core.features import StateLayout
from ros2_pilco.core.gp import GPPosterior
from ros2_pilco.core.persistence import (ArtifactError, DirectoryLock, Journal, load_artifact, load_dataset,
                                         save_artifact, save_dataset)
from ros2_pilco.core.pilco import (PilcoSession, Verdict, fresh_starts_note, handover_index, judge_relearned,
                                    model_arrays, with_sigma_pi)
from ros2_pilco.core.policy import Policy
from ros2_pilco.core.scenario import Scenario
from ros2_pilco.core.tracker import estimate_sigma, noise_changed
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.params import ParameterError, ParamSpec, ParamWatcher, declare, declare_scenario
from ros2_pilco.nodes.runtime import run_node
from ros2_pilco_msgs.msg import GPModel, LearnerStatus
from ros2_pilco_msgs.msg import Policy as PolicyMsg
from ros2_pilco_msgs.srv import ResetEpisode, Retrain

EARLIER = "earlier"  # kind of the earlier sessions' trials in a keep_data session (data only)
CONTROLLER_MODE = {"random": "random", "warm_start": "policy", "policy": "policy", "confirm": "policy",
                   "variance": "zero"}


class Stopped(Exception):
    """The node is shutting down."""


class TrialFailed(Exception):
    """A trial could not be recorded (gap in the stream, foreign reset, timeout, service error)."""


# ------------------------------------------------------------------------------ storage
def save_trial(path: Path, obs: np.ndarray, actions: np.ndarray, dt: float, meta: dict[str, Any]) -> None:
    """One trial (observations [H+1, D], actions [H, F]) as an atomic dataset artefact."""
    ds = Dataset(obs.shape[1], actions.shape[1], dt)
    ds.add_trial(obs, actions)
    save_dataset(path, ds, meta)


def load_trial(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    ds, meta = load_dataset(path)
    if ds.num_trials != 1:
        raise ArtifactError(f"{path}: a trial file holds one trial, this one {ds.num_trials}")
    return (*ds.trial_observations(ds.trial_ids[0]), meta)


@dataclass
class ResumeState:
    """What the journal says about the latest session."""

    samples: int = 0
    session: int = 0
    config: dict[str, Any] = field(default_factory=dict)
    trials: list[dict[str, Any]] = field(default_factory=list)
    policies: list[dict[str, Any]] = field(default_factory=list)
    models: list[dict[str, Any]] = field(default_factory=list)
    ended: dict[str, Any] | None = None


def replay(records: list[dict[str, Any]]) -> ResumeState:
    st = ResumeState()
    for r in records:
        t = r.get("type")
        if t == "sample":
            st.samples += 1
        elif t == "session_start":
            st = ResumeState(samples=st.samples, session=int(r["session"]), config=r)
        elif t in ("trial", "policy", "model") and r.get("session") == st.session:
            {"trial": st.trials, "policy": st.policies, "model": st.models}[t].append(r)
        elif t == "session_end" and r.get("session") == st.session:
            st.ended = r
    return st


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


# ------------------------------------------------------------------------------ node
class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner")
        self.scn: Scenario = declare_scenario(self)
        scn = self.scn
        self.jm = conv.JointMap.for_scenario(scn)
        self.dt_ns = conv.dt_ns(scn.dt)
        ln = scn.learning
        self.specs = [
            ParamSpec("data_dir", "~/.ros/ros2_pilco/data", "directory of the journal and artefacts (read-only); "
                      "restarting on the same directory resumes", read_only=True),
            ParamSpec("auto_start", True, "start learning at start-up when nothing was learned yet, and resume "
                      "an unfinished session after a restart"),
            ParamSpec("max_trials", int(ln.max_trials), "policy trials per session (Algorithm 3.1)", 0, 10000),
            ParamSpec("initial_trials", int(ln.initial_random_trials), "trials before the first model "
                      "(random input, or the current policy for warm-start trials)", 1, 1000),
            ParamSpec("confirm_trials", int(scn.apilco.confirm_trials), "relearning sessions: repetitions of a "
                      "new policy's trial it must pass (solved, mean cost <= the old policy's) before it counts",
                      0, 100),
            ParamSpec("stop_when_solved", True, "end the session at the first solved policy trial (relearning: "
                      "the first new policy that solves the task and beats the old one, see confirm_trials)"),
            ParamSpec("policy_search_seconds", float(ln.policy_search_seconds), "wall-time budget of each "
                      "policy search, the best policy so far kept (0: none; the plant waits meanwhile)",
                      0.0, 1e6),
            ParamSpec("sigma_pi", float(scn.controller.noise_std), "sigma_eps,pi of the first session (Eq. 3-49)",
                      1e-9, 100.0),
            ParamSpec("seed", int(scn.seed), "seed of the learning sessions (with the session number)", 0,
                      2**31 - 1, read_only=True),
            ParamSpec("variance_trial_duration", float(scn.apilco.variance_trial_duration), "seconds of zero "
                      "input of a variance trial (Eq. 7-5)", 0.0, 36000.0),
            ParamSpec("plant_reset_service", "plant/reset", "ResetEpisode service of the plant or robot bridge"),
            ParamSpec("reset_timeout", 0.0, "seconds to wait for a new episode (0: while the reset service is "
                      "there; a homing routine or an operator may take minutes)", 0.0, 1e6),
            ParamSpec("controller_node", "controller", "node whose 'mode' parameter is set for each trial"),
            ParamSpec("service_timeout", 10.0, "seconds to wait for a service or parameter answer", 0.1, 3600.0),
            ParamSpec("trial_timeout", 0.0, "wall seconds allowed per trial (0: 3 H dt + 30)", 0.0, 1e6),
            ParamSpec("policy_ack_timeout", 5.0, "seconds to wait for the controller to report a new policy",
                      0.0, 3600.0),
            ParamSpec("max_trial_retries", 3, "retries of a trial that could not be recorded", 0, 1000),
            ParamSpec("journal_batch", 1, "samples per journal write+fsync (1: every sample is durable at once)",
                      1, 10000),
            ParamSpec("status_period", 1.0, "seconds between ~/status messages", 0.05, 3600.0),
        ]
        v = declare(self, self.specs)
        self.params = ParamWatcher(self, self.specs, v)
        self.data_dir = Path(os.path.expandvars(os.path.expanduser(v["data_dir"])))
        try:
            self.dir_lock = DirectoryLock(self.data_dir)  # one learner per data_dir
        except ArtifactError as exc:
            raise ParameterError(f"data_dir: {exc}") from None
        for sub in ("trials", "policies", "models"):
            (self.data_dir / sub).mkdir(parents=True, exist_ok=True)
        meta = {"scenario": scn.name, "state_dim": scn.state_dim, "control_dim": scn.control_dim, "dt": scn.dt,
                "joint_names": list(self.jm.joint_names)}
        self.journal = Journal(self.data_dir / "journal.jsonl", meta)
        old = self.journal.header.get("meta", {})
        if any(old.get(k) != meta[k] for k in ("state_dim", "control_dim", "dt")):
            raise ParameterError(f"data_dir: {self.data_dir} holds data of another system ({old}); use another one")
        self.resume = replay(self.journal.replay())
        self.samples = self.resume.samples
        self.jlock = threading.Lock()
        self.batch: list[dict[str, Any]] = []

        self.stop = threading.Event()
        self.worker: threading.Thread | None = None
        self.collector: Collector | None = None
        self.session = self.resume.session
        self.phase = "idle"
        self.trial = 0
        self.costs: list[float] = []
        self.solved = False
        self.sigma_pi = float(v["sigma_pi"])
        self.model_s = self.policy_s = 0.0
        self.message = ""
        self.policy: Policy | None = None
        self.model: tuple[GPPosterior, StateLayout] | None = None
        self.acks: dict[str, tuple[int, int]] = {}
        self.rejected = 0
        self.data_points = 0  # transitions in the current session's dataset
        self._last_sigma: float | None = None
        self.wlock = threading.Lock()

        rec, srv, misc = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup(), MutuallyExclusiveCallbackGroup()
        self.pub_policy = self.create_publisher(PolicyMsg, "policy", conv.LATCHED_QOS)
        self.pub_model = self.create_publisher(GPModel, "model", conv.LATCHED_QOS)
        self.pub_status = self.create_publisher(LearnerStatus, "~/status", conv.STATUS_QOS)
        self.pub_recorded = self.create_publisher(UInt64MultiArray, "~/recorded", conv.ACK_QOS)
        self.create_subscription(JointState, "joint_states", self._on_state, conv.RECORD_QOS, callback_group=rec)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, conv.STATUS_QOS,
                                 callback_group=misc)
        self.create_service(Retrain, "~/retrain", self._on_retrain, callback_group=srv)
        self.reset_client = self.create_client(ResetEpisode, v["plant_reset_service"], callback_group=srv)
        self.ctrl_params = AsyncParameterClient(self, v["controller_node"], callback_group=srv)
        name = v["controller_node"]
        self.controller_fqn = name if name.startswith("/") else \
            f"{self.get_namespace().rstrip('/')}/{name}"
        self.create_timer(v["status_period"], self._publish_status, callback_group=misc)
        self._log_resume()
        self._start_up()

    # ================================================================ recording
    def _on_state(self, msg: JointState) -> None:
        try:
            s = conv.sample_from_joint_state(self.jm, msg)
        except ValueError as e:
            self.rejected += 1
            self.get_logger().warning(f"rejected sample #{self.rejected}: {e}", throttle_duration_sec=2.0)
            return
        rec = {"type": "sample", "stamp_ns": s.stamp_ns, "y": s.state,
               "u": [] if s.effort is None else s.effort}
        with self.jlock:
            self.batch.append(rec)
            if len(self.batch) >= self.params.values["journal_batch"]:
                self._flush()
            self.samples += 1
            n = self.samples
        self.pub_recorded.publish(conv.recorded_msg(s.stamp_ns, n))  # flow control of a lockstep plant
        c = self.collector
        if c is not None:
            c.add(s)

    def _flush(self) -> None:
        if self.batch:
            self.journal.append_many(self.batch)
            self.batch = []

    def _event(self, record: dict[str, Any]) -> None:
        with self.jlock:
            self._flush()
            self.journal.append(dict(record, wall_time=time.time()))

    # ================================================================ services / inputs
    def _on_retrain(self, req: Retrain.Request, resp: Retrain.Response) -> Retrain.Response:
        with self.wlock:
            return self._retrain(req, resp)

    def _retrain(self, req: Retrain.Request, resp: Retrain.Response) -> Retrain.Response:
        if self.worker is not None and self.worker.is_alive():
            resp.accepted = False
            resp.session = self.session
            resp.message = f"busy: session {self.session} is {self.phase} (trial {self.trial})"
            self.get_logger().warning(f"retrain refused ({req.reason!r}): {resp.message}")
            return resp
        cfg = {"sigma_pi": float(req.sigma_pi) if req.sigma_pi > 0 else self.sigma_pi,
               "warm_start_trials": int(req.warm_start_trials), "variance_trial": bool(req.variance_trial),
               "reason": req.reason or "retrain request"}
        self.session += 1
        # the status shows the new session at once (no stale "operating" of the previous one)
        first = "variance" if cfg["variance_trial"] else \
            "warm_start" if cfg["warm_start_trials"] > 0 and self.policy is not None else "random"
        self.phase, self.trial, self.costs, self.solved, self.data_points = f"{first}_trial", 0, [], False, 0
        self.sigma_pi = cfg["sigma_pi"]
        resp.accepted, resp.session = True, self.session
        resp.message = f"starting session {self.session} with sigma_pi={cfg['sigma_pi']:g}: {cfg['reason']}"
        self.get_logger().info(resp.message)
        self._start_worker(self._new_session, self.session, cfg)
        return resp

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == self.controller_fqn:
                v = conv.diagnostic_values(st)
                try:
                    self.acks["policy"] = (int(v["policy_session"]), int(v["policy_trial"]))
                except (KeyError, ValueError):
                    pass

    # ================================================================ start-up / resume
    def _log_resume(self) -> None:
        r = self.resume
        if r.session == 0:
            self.get_logger().info(f"data directory {self.data_dir}: {r.samples} samples recorded, no session yet")
            return
        state = "finished" if r.ended else "unfinished"
        self.get_logger().info(f"resumed from {self.data_dir}: {r.samples} samples, session {r.session} "
                               f"({state}) with {len(r.trials)} trials and {len(r.policies)} policies")

    def _start_up(self) -> None:
        r = self.resume
        if r.policies:
            self.policy = self._load_policy(r.policies[-1])
        if r.models:
            self.model = self._load_model(r.models[-1])
        self.costs = [float(t["cost"]) for t in r.trials if t.get("kind") != "variance"]
        self.data_points = sum(int(t["steps"]) for t in r.trials if t.get("kind") != "variance")
        self.trial = len(r.trials)
        if r.config:
            self.sigma_pi = float(r.config.get("sigma_pi", self.sigma_pi))
        if r.session and r.ended:
            self.solved = bool(r.ended.get("solved"))
            self._start_worker(self._operate)
        elif r.session and self.params.values["auto_start"]:
            self._start_worker(self._resume_session, r)
        elif not r.session and self.params.values["auto_start"]:
            self.session = 1
            cfg = {"sigma_pi": self.sigma_pi, "warm_start_trials": 0, "variance_trial": False, "reason": "start-up"}
            self._start_worker(self._new_session, 1, cfg)

    def _start_worker(self, fn: Callable[..., None], *args: Any) -> None:
        def run() -> None:
            try:
                fn(*args)
            except Stopped:
                pass
            except Exception as e:  # noqa: BLE001 - a failed session must not take the node down
                self.phase, self.message = "error", f"{type(e).__name__}: {e}"
                self.get_logger().error(f"session {self.session} failed: {self.message}")
                self._publish_status()

        self.worker = threading.Thread(target=run, name="pilco-session", daemon=True)
        self.worker.start()

    # ================================================================ sessions
    def _new_session(self, session: int, cfg: dict[str, Any]) -> None:
        start_policy = self.policy
        self._event({"type": "session_start", "session": session, **cfg})
        if start_policy is not None:
            self._save_policy(start_policy, session, "start", 0)
        self._run_session(session, cfg, start_policy, [])

    def _resume_session(self, r: ResumeState) -> None:
        start = next((p for p in r.policies if p.get("tag") == "start"), None)
        start_policy = self._load_policy(start) if start else None
        done = [(*load_trial(self.data_dir / t["artifact"])[:2], t) for t in r.trials]
        self._run_session(r.session, r.config, start_policy, done, latest=self.policy if r.policies else None)

    def _earlier_trials(self, session: int) -> list[tuple[np.ndarray, np.ndarray, dict[str, Any]]]:
        """The trials (no variance trials) that sessions before ``session`` recorded, in order."""
        records = self.journal.replay()  # complete lines only: the recorder may be appending
        return [load_trial(self.data_dir / r["artifact"]) for r in records if r.get("type") == "trial"
                and int(r.get("session", session)) < session and r.get("kind") != "variance"]

    def _run_session(self, session: int, cfg: dict[str, Any], start_policy: Policy | None,
                     done: list[tuple[np.ndarray, np.ndarray, dict[str, Any]]], latest: Policy | None = None) -> None:
        v = self.params.values
        self.session, self.solved, self.costs = session, False, []
        self.sigma_pi = float(cfg["sigma_pi"])
        rng = np.random.default_rng([int(v["seed"]), session, len(done)])
        sess = PilcoSession(self.scn, rng=rng, sigma_pi=self.sigma_pi, policy=latest or start_policy)
        if self.scn.apilco.keep_data and start_policy is not None:
            earlier = self._earlier_trials(session)
            for obs, act, _ in earlier:
                sess.add_trial(obs, act, EARLIER)
            self.get_logger().info(f"session {session}: the model keeps {len(earlier)} trials of earlier sessions "
                                   f"({sess.dataset.n} data points; apilco.keep_data)")
        kinds = []
        for obs, act, t in done:
            kinds.append(t["kind"])
            if t["kind"] != "variance":
                sess.add_trial(obs, act, t["kind"], fresh=t.get("fresh", False))
                self.costs.append(float(t["cost"]))
            elif "sigma_estimate" in t:
                self.sigma_pi = float(t["sigma_estimate"])
                sess.policy = with_sigma_pi(sess.policy, self.sigma_pi)
        self.trial = len(kinds)
        self.data_points = sess.dataset.n
        if cfg.get("variance_trial") and "variance" not in kinds:
            sigma = self._variance_trial(session, sess)
            if sigma is not None and start_policy is not None and not noise_changed(
                    sigma, start_policy.sigma_pi, self.scn.apilco.false_alarm_tolerance):
                self._false_alarm(session, sigma, start_policy, float(cfg["sigma_pi"]))
                return
            if sigma is not None:
                self.sigma_pi = sigma
                sess.policy = with_sigma_pi(sess.policy, sigma)
        warm = int(cfg.get("warm_start_trials", 0)) if start_policy is not None else 0
        n_init = max(int(v["initial_trials"]), warm)
        plan = ["warm_start"] * warm + ["random"] * (n_init - warm)
        n_done = sum(k in ("warm_start", "random") for k in kinds)
        for kind in plan[n_done:]:
            self._trial(session, sess, kind, start_policy if kind == "warm_start" else None)
        # The old policy's measured cost under the current noise (its warm-start trials): a
        # relearned policy must beat it (judge_relearned) to replace the old policy.
        old_costs = [c for k, c in zip(self._kinds(sess), self.costs) if k == "warm_start"]
        # New policies tried by this process: (verdict, trial id, policy) -> handover_index.
        candidates: list[tuple[Verdict, int, Policy]] = []
        confirm = int(v["confirm_trials"])
        while sum(k == "policy" for k in self._kinds(sess)) < int(v["max_trials"]):
            self._learn(session, sess, relearning=bool(old_costs))
            tid, results = self.trial, []

            def run_trial(kind: str) -> tuple[bool, float]:
                results.append((self._trial(session, sess, kind, sess.policy), self.costs[-1]))
                return results[-1]

            verdict = judge_relearned(run_trial, old_costs, confirm)
            if old_costs:
                said = "solves the task and beats" if verdict.success else \
                    "beats (without solving the task)" if verdict.eligible else "does not beat"
                self.get_logger().info(
                    f"session {session} trial {tid}: the new policy {said} the old one ({len(results)} trial(s), "
                    f"solved {[r[0] for r in results]}, mean cost {verdict.cost:.3f}; old policy "
                    f"{np.mean(old_costs):.3f} under this noise){'' if verdict.success else '; learning on'}")
            candidates.append((verdict, tid, sess.policy))
            if verdict.success:  # solved, and in a relearning session confirmed against the old policy
                self.solved = True
                self._publish_status()
            if verdict.success and v["stop_when_solved"]:
                break
        reason = "solved" if self.solved else "out of trials"
        final = sess.policy
        pick = handover_index([c[0] for c in candidates], relearning=bool(old_costs))
        if pick is None and candidates and start_policy is not None and old_costs:
            # no new policy beat the old one under the new noise: keep it (the monitor
            # follows this session's model, hence the new sigma_pi)
            final, reason = start_policy, "no new policy beat the old one"
            self.get_logger().warning(f"session {session}: no new policy beat the old one (best mean cost "
                                      f"{min(c[0].cost for c in candidates):.3f}, old policy "
                                      f"{np.mean(old_costs):.3f}); operating with the old policy")
        elif pick is not None and candidates[pick][2] is not sess.policy:
            verdict, tid, final = candidates[pick]
            why = "solved" if verdict.success else "last eligible" if old_costs else "lowest cost"
            self.get_logger().info(f"session {session}: operating with the policy of trial {tid} "
                                   f"({why}, {verdict.cost:.3f}), not the last one")
        self._save_policy(final, session, "final", sess.dataset.num_trials)
        self._event({"type": "session_end", "session": session, "solved": self.solved, "reason": reason})
        self.get_logger().info(f"session {session} ended ({reason}) after {self.trial} trials, "
                               f"costs {[round(c, 2) for c in self.costs]}")
        self.policy = final
        self._operate()

    def _false_alarm(self, session: int, sigma: float, policy: Policy, observed: float) -> None:
        """The variance trial found the noise the policy was learned for: no relearning.

        The residuals of the current model were at ``observed`` (the monitor's σ̂ in the
        request), above what the noise explains: model error. The model goes out again with
        that level as its tracking reference (``GPModel.sigma_pi``, never below the policy's
        σ_ε,π), so the monitor stops firing on the same error and still sees a real step.
        """
        self.get_logger().warning(
            f"session {session}: the variance trial measured sigma {sigma:.4g}, within "
            f"{self.scn.apilco.false_alarm_tolerance:.0%} of the policy's sigma_pi {policy.sigma_pi:.4g}: the "
            "trigger was a false alarm (model error, not noise); operating on with the same policy")
        self.sigma_pi = policy.sigma_pi
        if self.model is not None:
            reference = max(float(observed), float(policy.sigma_pi))
            post, lay = self.model
            self._store_model(model_arrays(post, lay, self.scn.control_dim, reference), session, "false_alarm", 0,
                              trial=self.trial)
            self.get_logger().info(f"model republished with tracking reference sigma {reference:.4g}")
        self._event({"type": "session_end", "session": session, "solved": False, "reason": "false alarm"})
        self.policy = policy
        self._operate()

    def _store_model(self, model: tuple[dict[str, np.ndarray], dict[str, Any]], session: int, tag: str,
                     after: int, *, seconds: float = 0.0, trial: int | None = None) -> None:
        """Save a model's (arrays, meta) as an artefact, journal it and publish it on ``model``."""
        arrays, meta = model
        path = f"models/s{session:03d}_{tag}.npz"
        save_artifact(self.data_dir / path, "gp_model", arrays, dict(meta, session=session, after_trials=after))
        self._event({"type": "model", "session": session, "after_trials": after, "artifact": path,
                     "seconds": seconds, "points": int(arrays["X"].shape[0])})
        self.pub_model.publish(conv.model_msg(arrays, meta, session=session, trial=after if trial is None else trial))

    @staticmethod
    def _kinds(sess: PilcoSession) -> list[str]:
        """Kinds of this session's trials (not the earlier sessions' ones kept by keep_data),
        in the order of ``self.costs``."""
        return [t["kind"] for t in sess.trials if t["kind"] != EARLIER]

    def _learn(self, session: int, sess: PilcoSession, relearning: bool = False) -> None:
        """Train the model and optimise the policy (Algorithm 3.1 steps 2, 3), then publish both.

        ``relearning``: a session judged against the old policy's warm-start trials.
        """
        self._check_stop()
        self._set_phase("training_model")
        info = sess.train_model()
        self.model_s = float(info["seconds"])
        n = sess.dataset.num_trials
        self.model = (sess.model, sess.layout)  # type: ignore[assignment]
        self._store_model(sess.model_arrays(), session, f"after{n:03d}", n, seconds=self.model_s)
        self._check_stop()
        self._set_phase("optimising_policy")

        def progress(text: str) -> None:
            self._check_stop()
            self.message = text

        res = sess.optimise_policy(progress=progress, should_stop=self._check_stop,
                                   max_seconds=float(self.params.values["policy_search_seconds"]),
                                   relearning=relearning)
        self.policy_s = float(res["seconds"])
        if res.get("ok"):
            self.get_logger().info(f"policy search: {res['iterations']} iterations, {res['evaluations']} "
                                   f"evaluations, {res['seconds']:.1f} s, predicted cost {res['initial_cost']:.3f} "
                                   f"-> {res['predicted_cost']:.3f} ({res['message']})")
        self._save_policy(sess.policy, session, f"after{n:03d}", n, predicted_cost=res.get("predicted_cost"))
        self.policy = sess.policy
        restarted = f" after {res['restarts']} restart(s) from a fresh controller" if res.get("restarts") else ""
        restarted += ", exploring with it (learning stalled)" if res.get("explored") else ""
        restarted += fresh_starts_note(res.get("fresh_starts", 0), res.get("fresh", False))
        self.message = f"predicted cost {res.get('predicted_cost', float('nan')):.3f}{restarted}"

    # ================================================================ trials
    def _trial(self, session: int, sess: PilcoSession, kind: str, policy: Policy | None,
               steps: int | None = None) -> bool:
        """Run and record one trial; returns whether it was solved."""
        steps = int(self.scn.horizon if steps is None else steps)
        tid = self.trial
        obs, act = self._collect(kind, policy, steps, session, tid)
        cost = sess.trial_cost(obs)
        solved = kind != "variance" and sess.is_solved(obs)
        path = f"trials/s{session:03d}_t{tid:03d}_{kind}.npz"
        meta = {"session": session, "trial": tid, "kind": kind, "cost": cost, "solved": solved,
                "sigma_pi": self.sigma_pi}
        save_trial(self.data_dir / path, obs, act, self.scn.dt, meta)
        extra: dict[str, Any] = {}
        if kind == "variance":
            sigma = self._estimate_sigma(obs, act)
            if sigma is not None:
                extra["sigma_estimate"] = sigma
        else:
            sess.add_trial(obs, act, kind)
            if kind == "policy":
                extra["fresh"] = sess.trials[-1]["fresh"]  # a fresh controller's result: the stall count restarts
            self.data_points = sess.dataset.n
            self.costs.append(cost)
        self._event({"type": "trial", **meta, "artifact": path, "steps": steps, **extra})
        self.trial = tid + 1
        ms = self.model_s if kind == "policy" else 0.0
        ps = self.policy_s if kind == "policy" else 0.0
        self.get_logger().info(f"session {session} trial {tid} ({kind}): data points {sess.dataset.n}, "
                               f"model {ms:.1f} s, policy {ps:.1f} s, trial cost {cost:.3f}, solved {solved}")
        self._publish_status()
        if kind == "variance":
            return False
        return solved

    def _collect(self, kind: str, policy: Policy | None, steps: int, session: int, tid: int) -> tuple[np.ndarray, np.ndarray]:
        v = self.params.values
        retries = int(v["max_trial_retries"])
        for attempt in range(retries + 1):
            self._check_stop()
            self._set_phase(f"{kind}_trial")
            try:
                mode = CONTROLLER_MODE[kind] if (CONTROLLER_MODE[kind] != "policy" or policy) else "random"
                if mode == "policy":
                    self._publish_policy(policy, session, tid)  # type: ignore[arg-type]
                self._set_controller_mode(mode)
                c = Collector(steps, self.dt_ns)
                self.collector = c
                _, _, stamp = self._reset_plant()
                c.arm(stamp)
                timeout = v["trial_timeout"] or 3 * steps * self.scn.dt + 30
                self._wait(c.done.is_set, timeout, f"{steps} samples of the trial")
                self.collector = None
                if c.error:
                    raise TrialFailed(c.error)
                if kind in ("random", "variance"):
                    self._set_controller_mode("policy" if self.policy else "zero", strict=False)
                return np.array(c.obs), np.array(c.actions)
            except TrialFailed as e:
                self.collector = None
                self.get_logger().warning(f"trial {tid} ({kind}) attempt {attempt + 1}/{retries + 1} failed: {e}")
        raise TrialFailed(f"trial {tid} ({kind}) failed {retries + 1} times")

    def _variance_trial(self, session: int, sess: PilcoSession) -> float | None:
        steps = max(2, int(round(self.params.values["variance_trial_duration"] / self.scn.dt)))
        self._trial(session, sess, "variance", None, steps=steps)
        sigma = self._last_sigma
        if sigma is not None:
            self.get_logger().info(f"variance trial: sigma estimate {sigma:.5g} (Eq. 7-5)")
        return sigma

    def _estimate_sigma(self, obs: np.ndarray, act: np.ndarray) -> float | None:
        """Eq. (7-5) from a zero-input trial: normalised one-step residuals of the last model."""
        self._last_sigma = None
        if self.model is None:
            self.get_logger().warning("variance trial without a model: no sigma estimate")
            return None
        post, lay = self.model
        _, res, gain = residuals.one_step(post, lay, obs[:-1], act, obs[1:])
        self._last_sigma = estimate_sigma(residuals.normalised(res, gain), self.scn.apilco.weights)
        return self._last_sigma

    # ================================================================ operation
    def _operate(self) -> None:
        """Hand over to continuous operation: the controller runs the policy, we keep recording."""
        if self.policy is not None:
            self._publish_policy(self.policy, self.session, self.trial)
            try:
                self._set_controller_mode("policy")
            except TrialFailed as e:
                self.get_logger().warning(f"could not switch the controller to policy mode: {e}")
        self._set_phase("operating")

    # ================================================================ ROS helpers (worker thread)
    def _check_stop(self) -> None:
        if self.stop.is_set():
            raise Stopped()

    def _wait(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            self._check_stop()
            if time.monotonic() > deadline:
                raise TrialFailed(f"timed out after {timeout:g} s waiting for {what}")
            self.stop.wait(0.01)

    def _call(self, future: Any, what: str) -> Any:
        self._wait(future.done, self.params.values["service_timeout"], what)
        try:
            return future.result()
        except Exception as e:  # noqa: BLE001
            raise TrialFailed(f"{what} failed: {e}") from None

    def _set_controller_mode(self, mode: str, strict: bool = True) -> None:
        try:
            self._wait(self.ctrl_params.services_are_ready, self.params.values["service_timeout"],
                       f"parameter services of {self.controller_fqn}")
            res = self._call(self.ctrl_params.set_parameters([Parameter("mode", Parameter.Type.STRING, mode)]),
                             f"setting {self.controller_fqn} mode")
            if not res.results or not res.results[0].successful:
                raise TrialFailed(f"controller refused mode {mode}: {res.results[0].reason if res.results else ''}")
        except TrialFailed:
            if strict:
                raise
            self.get_logger().warning(f"could not set the controller to {mode}")

    def _reset_plant(self) -> tuple[int, int, int]:
        """Ask the plant (or the robot bridge) for a new episode: (episode, first sample, its stamp in ns).

        A reset that takes longer than a second (a homing routine, an operator) shows as phase
        ``waiting_for_reset``; it may take up to ``reset_timeout`` s (0: as long as the reset
        service is there).
        """
        v = self.params.values
        client = self.reset_client
        self._wait(client.service_is_ready, v["service_timeout"], f"service {client.srv_name}")
        reason = f"session {self.session} trial {self.trial} ({self.phase})"
        future = client.call_async(ResetEpisode.Request(reason=reason))
        timeout = float(v["reset_timeout"])
        start, phase, message = time.monotonic(), self.phase, self.message
        seen = start  # the reset service was last seen in the graph
        try:
            while not future.done():
                self._check_stop()
                now = time.monotonic()
                waited = now - start
                if timeout and waited > timeout:
                    raise TrialFailed(f"no new episode within reset_timeout {timeout:g} s")
                if client.service_is_ready():
                    seen = now
                elif now - seen > 3.0:
                    raise TrialFailed(f"the reset service {client.srv_name} went away during the reset")
                if waited > 1.0 and self.phase != "waiting_for_reset":
                    how = self.scn.plant.reset.mode
                    self.message = f"waiting for {client.srv_name} to start an episode ({how} reset" + (
                        ": confirm with `ros2-pilco confirm-reset` once the plant is in its initial state)"
                        if how == "operator" else ")")
                    self._set_phase("waiting_for_reset")
                    self.get_logger().info(self.message)
                self.stop.wait(0.01)
        finally:
            if self.phase == "waiting_for_reset":
                self.message = message
                self._set_phase(phase)
        try:
            res = future.result()
        except Exception as e:  # noqa: BLE001
            raise TrialFailed(f"plant reset failed: {e}") from None
        if not res.success:
            raise TrialFailed(f"plant reset failed: {res.message}")
        if not res.initial_state_in_distribution:
            self.get_logger().warning(f"episode {res.episode} starts outside the scenario's initial distribution "
                                      f"(Mahalanobis distance {res.initial_state_distance:.2f}): "
                                      f"{list(res.initial_state)}")
        try:
            return conv.episode_from_response(res, self.dt_ns)
        except ValueError as e:
            raise TrialFailed(str(e)) from None

    def _publish_policy(self, policy: Policy, session: int, trial: int) -> None:
        self.pub_policy.publish(conv.policy_msg(policy, session=session, trial=trial))
        try:
            self._wait(lambda: self.acks.get("policy") == (session, trial), self.params.values["policy_ack_timeout"],
                       "the controller to report the new policy")
        except TrialFailed as e:
            self.get_logger().warning(f"{e}; continuing")

    def _save_policy(self, policy: Policy, session: int, tag: str, after: int, **extra: Any) -> None:
        arrays, meta = policy.to_arrays()
        path = f"policies/s{session:03d}_{tag}.npz"
        save_artifact(self.data_dir / path, "policy", arrays, dict(meta, session=session, after_trials=after))
        self._event({"type": "policy", "session": session, "tag": tag, "after_trials": after,
                     "artifact": path, **{k: v for k, v in extra.items() if v is None or math.isfinite(v)}})

    def _load_policy(self, rec: dict[str, Any]) -> Policy:
        arrays, meta = load_artifact(self.data_dir / rec["artifact"], "policy")
        return Policy.from_arrays(arrays, meta)

    def _load_model(self, rec: dict[str, Any]) -> tuple[GPPosterior, StateLayout]:
        a, meta = load_artifact(self.data_dir / rec["artifact"], "gp_model")
        post = GPPosterior(a["X"], a["beta"], a.get("iK"), a["log_ell"], a["log_sf"], a["log_sn"])
        self.pub_model.publish(conv.model_msg(a, meta, session=rec["session"], trial=rec["after_trials"]))
        return post, StateLayout(int(meta["state_dim"]), tuple(meta["angle_idx"]))

    # ================================================================ status
    def _set_phase(self, phase: str) -> None:
        self.phase = phase
        self._publish_status()

    def _publish_status(self) -> None:
        msg = LearnerStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.session, msg.trial, msg.phase = int(self.session), int(self.trial), self.phase
        msg.data_points = int(self.data_points)
        msg.trial_costs = [float(c) for c in self.costs]
        msg.last_model_seconds, msg.last_policy_seconds = float(self.model_s), float(self.policy_s)
        msg.sigma_pi, msg.solved = float(self.sigma_pi), bool(self.solved)
        msg.message = f"recorded={self.samples} rejected={self.rejected}" + (f"; {self.message}" if self.message else "")
        self.pub_status.publish(msg)

    def close(self) -> None:
        """Stop the worker and flush the journal (called by run_node on shutdown)."""
        self.stop.set()
        if self.worker is not None:
            # the policy search stops at its next evaluation; JIT compilation and GP
            # training cannot be interrupted, so allow them to finish
            self.worker.join(timeout=30.0)
        with self.jlock:
            self._flush()
        if self.worker is None or not self.worker.is_alive():
            self.dir_lock.release()
        if self.worker is not None and self.worker.is_alive():
            # Exiting the interpreter under a thread that is inside XLA aborts the process;
            # everything recorded is already on disk, so leave at once with a clean code.
            self.get_logger().warning("learning worker still busy after 30 s; exiting without waiting")
            os._exit(0)


def main(args: list[str] | None = None) -> int:
    return run_node(LearnerNode, sys.argv if args is None else args, threads=4)


if __name__ == "__main__":
    sys.exit(main())

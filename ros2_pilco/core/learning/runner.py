"""One learning session for every front end: Algorithm 3.1 and the A-PILCO relearning session.

A session (Section 3-1, Algorithm 3.1; Section 7-3 for relearning) runs, in this order:

1. optionally a zero-input *variance trial* whose one-step residuals under the model at
   hand give σ̂ (Eq. (7-5)); if σ̂ is within ``apilco.false_alarm_tolerance`` of the σ_ε,π
   the policy at hand was learned for, the trigger was a *false alarm* and the session ends;
2. initial trials: *warm-start* trials with the policy at hand, then *random* trials
   (u ~ U(-u_max, u_max), Algorithm 3.1 step 1), ``max(initial_trials, warm_start)`` in all;
3. learning iterations until ``max_trials`` policy trials are done: train the GP model
   (step 2), search the policy (step 3, with restarts, fresh starts and stall handling in
   :meth:`PilcoSession.optimise_policy`), run the new policy (step 4) and judge it
   (:func:`~ros2_pilco.core.learning.rules.judge_relearned`: confirmation trials in a
   relearning session); with ``stop_when_solved`` the first success ends the loop;
4. the *handover*: :func:`~ros2_pilco.core.learning.rules.handover_index` picks the
   policy to operate with; a relearning session where no new policy beat the old one
   keeps the old one.

:class:`SessionRunner` is that sequence and nothing else. It meets the world through two
small interfaces: a :class:`TrialRunner` runs one trial and returns its observations (the
simulator offline, the ROS graph in the learner node), and :class:`SessionHooks` receives
progress, events and the artefacts to persist (a run directory offline, the learner's
journal and topics online). ``ros2-pilco learn``, ``adapt``, the thesis studies and the
learner node all drive this one runner.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from ros2_pilco.core.apilco.residuals import normalised, one_step
from ros2_pilco.core.apilco.tracker import estimate_sigma, noise_changed
from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.gp.model import GPHyper, GPPosterior
from ros2_pilco.core.learning.rules import Verdict, handover_index, judge_relearned
from ros2_pilco.core.learning.session import PilcoSession, model_arrays, score_trial, state_layout
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.policy.search import SearchProgress
from ros2_pilco.core.storage.dataset import Dataset

log = logging.getLogger(__name__)

TRIAL_KINDS = ("random", "warm_start", "policy", "confirm", "variance")
INITIAL_KINDS = ("warm_start", "random")


# ------------------------------------------------------------------ what the runner exchanges
@dataclass(frozen=True)
class TrialSpec:
    """One trial to run: its kind, length and controller.

    ``warm_start``, ``policy`` and ``confirm`` trials run ``policy``; ``random`` trials draw
    u ~ U(-u_max, u_max) (``random_action`` draws from the session's generator; a ROS world
    lets the controller node draw instead); ``variance`` trials apply zero input.
    """

    kind: str
    steps: int
    policy: Policy | None = None
    random_action: Callable[[], np.ndarray] | None = None


@dataclass
class Trial:
    """What a trial gave: measured states [T+1, D] and applied actions [T, F].

    ``truth``: the true states [T+1, D] where the world knows them (a simulator); trial
    costs and the success criterion then use them, else the measurements. ``info``: extra
    fields for the trial's record (e.g. its start time on the simulated clock).
    """

    observations: np.ndarray
    actions: np.ndarray
    truth: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


def variance_spec(scn: Scenario, seconds: float) -> TrialSpec:
    """The zero-input variance trial of ``seconds`` (at least one tracker window, Section 7-1)."""
    return TrialSpec("variance", max(scn.apilco.window, int(round(seconds / scn.dt))))


def measured_sigma(scn: Scenario, model: GPPosterior, trial: Trial) -> tuple[float, float]:
    """σ̂ of a variance trial by Eq. (7-5): the weighted variance of the one-step residuals
    under ``model`` (normalised by the model's gain); and the σ the raw fluctuation of the
    measurements alone would give (what a model-free estimate would say)."""
    y, u = trial.observations, trial.actions
    _, res, gain = one_step(model, state_layout(scn), y[:-1], u, y[1:])
    w = scn.apilco.weights
    return float(estimate_sigma(normalised(res, gain), w)), float(estimate_sigma(y - y.mean(0), w))


class TrialRunner(Protocol):
    def run_trial(self, spec: TrialSpec) -> Trial: ...


class SessionHooks:
    """What a front end does with a session's progress. Every method may be left as it is.

    Persisting hooks (:meth:`trial`, :meth:`model`, :meth:`policy`) are called before the
    session goes on, so what they write is on disk before anything depends on it.
    """

    def started(self, number: int, request: SessionRequest, start: SessionStart, settings: SessionSettings) -> None:
        """A new session begins (not called when one is resumed)."""

    def continued(self, number: int, done: Sequence[DoneTrial], settings: SessionSettings) -> None:
        """Session ``number`` goes on after a restart with its trials ``done``."""

    def phase(self, number: int, phase: str, trial: int) -> None:
        """The session enters ``phase`` (``<kind>_trial``, ``training_model``, ``optimising_policy``)."""

    def search_progress(self, number: int, progress: SearchProgress) -> None:
        """An iteration of the policy search is done."""

    def trial(self, number: int, record: dict[str, Any], trial: Trial, pilco: PilcoSession | None) -> None:
        """A trial is done; ``record`` as :func:`trial_record` describes it."""

    def model(self, number: int, tag: str, arrays: dict[str, np.ndarray], meta: dict[str, Any],
              info: dict[str, Any]) -> None:
        """A GP model to persist and publish (``meta['sigma_pi']``: the monitor's tracking reference)."""

    def policy(self, number: int, tag: str, policy: Policy, info: dict[str, Any]) -> None:
        """A policy to persist (``tag``: ``start``, ``after<n>`` or ``final``)."""

    def verdict(self, number: int, verdict: Verdict, trial: int) -> None:
        """A new policy, first run in session trial ``trial``, was judged (:func:`judge_relearned`)."""

    def ended(self, outcome: Outcome) -> None:
        """The session is over; ``outcome.policy`` is the one to operate with."""


@dataclass(frozen=True)
class SessionRequest:
    """Why and how a session starts (the learner's Relearn goal, ``adapt``'s trigger).

    ``sigma_pi``: σ_ε,π of the session's policies (None: the scenario's, or the policy at
    hand's). With ``variance_trial`` the σ̂ it measures replaces it, and ``sigma_pi`` is the
    residual level the requester observed: on a false alarm it becomes the monitor's
    tracking reference.
    """

    sigma_pi: float | None = None
    warm_start_trials: int = 0
    variance_trial: bool = False
    reason: str = ""


@dataclass(frozen=True)
class SessionSettings:
    """How long a session runs and how it judges (scenario values, node parameters)."""

    initial_trials: int
    max_trials: int
    confirm_trials: int
    stop_when_solved: bool
    policy_search_seconds: float
    variance_trial_seconds: float

    @classmethod
    def from_scenario(cls, scn: Scenario, **overrides: Any) -> SessionSettings:
        values = {"initial_trials": scn.learning.initial_random_trials, "max_trials": scn.learning.max_trials,
                  "confirm_trials": scn.apilco.confirm_trials, "stop_when_solved": scn.learning.stop_when_solved,
                  "policy_search_seconds": scn.learning.policy_search_seconds,
                  "variance_trial_seconds": scn.apilco.variance_trial_duration}
        values.update(overrides)
        return cls(**values)


@dataclass
class SessionStart:
    """What a session starts from.

    ``policy``: the policy at hand as it was learned (warm-start trials run it; a relearning
    session keeps it when no new policy beats it). ``model``/``hyper``: its GP model (the
    variance trial's residuals) and hyper-parameters (the warm start of the first training).
    ``dataset``: earlier sessions' trials the new model also learns from (``apilco.keep_data``).
    ``search_from``: the controller the first policy search starts from (default: the policy
    at hand, else a fresh controller, Eq. (4-1)); on resume, the last policy searched.
    """

    policy: Policy | None = None
    model: GPPosterior | None = None
    hyper: GPHyper | None = None
    dataset: Dataset | None = None
    search_from: Policy | None = None


@dataclass(frozen=True)
class DoneTrial:
    """A trial of this session recorded before a restart, replayed on resume."""

    kind: str
    observations: np.ndarray
    actions: np.ndarray
    cost: float
    solved: bool
    fresh: bool = False
    sigma_estimate: float | None = None


@dataclass
class Outcome:
    """How a session ended and what operates next.

    ``result``: ``solved``, ``out of trials``, ``kept`` (relearning: no new policy beat the
    old one) or ``false alarm``. ``sigma_pi``: the σ_ε,π the session learned for (a false
    alarm: the policy at hand's). ``tracking_sigma``: the σ the monitor tracks against from
    now on. ``handover_trial``: the session trial of the policy handed over (None: none).
    """

    number: int
    result: str
    policy: Policy | None
    pilco: PilcoSession | None
    solved: bool
    sigma_hat: float | None
    sigma_pi: float
    tracking_sigma: float
    handover_trial: int | None = None
    candidates: list[tuple[Verdict, int]] = field(default_factory=list)


class Cancelled(Exception):
    """The session was asked to stop; the policy at hand stays in operation."""


# ------------------------------------------------------------------ trial records
def trial_record(scn: Scenario, spec: TrialSpec, trial: Trial, index: int, sigma_pi: float, data_points: int,
                 search: dict[str, Any] | None = None, training: dict[str, Any] | None = None) -> dict[str, Any]:
    """The record of one trial: kind, data points, learning seconds, total cost and success
    (on the true states where known), σ_ε,π, and for a policy trial what its search found (the
    seconds, iterations and evaluations of every search it ran: restarts and fresh starts too)."""
    states = trial.truth if trial.truth is not None else trial.observations
    cost, solved = score_trial(scn, states)
    rec: dict[str, Any] = {"trial": index, "kind": spec.kind, "steps": int(np.shape(trial.actions)[0]),
                           "data_points": int(data_points), "model_seconds": (training or {}).get("seconds", 0.0),
                           "policy_seconds": (search or {}).get("seconds", 0.0), "total_cost": cost,
                           "solved": solved and spec.kind != "variance", "sigma_pi": float(sigma_pi), **trial.info}
    if search is not None:
        rec.update(predicted_cost=search["predicted_cost"], policy_iterations=search.get("iterations"),
                   policy_evaluations=search.get("evaluations"), policy_searches=search.get("searches", 1),
                   policy_restarts=search.get("restarts", 0), policy_explored=search.get("explored", False),
                   policy_fresh_starts=search.get("fresh_starts", 0), policy_fresh=search.get("fresh", False))
    if training is not None:
        rec.update(gp_points=training["points"])
    return rec


def describe_trial(rec: dict[str, Any]) -> str:
    """One line for a person: kind, data, learning seconds, cost, prediction, solved."""
    pred = f"  predicted {rec['predicted_cost']:7.3f}" if rec.get("predicted_cost") is not None else ""
    if rec.get("policy_fresh_starts"):
        pred += (f" (best of the policy at hand and {rec['policy_fresh_starts']} fresh controller(s): "
                 f"{'a fresh one' if rec.get('policy_fresh') else 'the policy at hand'})")
    if rec.get("policy_restarts"):
        pred += f" (after {rec['policy_restarts']} restart(s){', exploring' if rec.get('policy_explored') else ''})"
    sigma = f"  sigma_hat {rec['sigma_estimate']:.4f}" if rec.get("sigma_estimate") is not None else ""
    return (f"trial {rec['trial']:2d} [{rec['kind']:10s}] data {rec['data_points']:4d}  "
            f"model {rec['model_seconds']:6.1f} s  policy {rec['policy_seconds']:6.1f} s  "
            f"cost {rec['total_cost']:7.3f}{pred}{sigma}  solved {'yes' if rec['solved'] else 'no'}")


# ------------------------------------------------------------------ the runner
class SessionRunner:
    """Runs learning sessions of one scenario against one world.

    ``should_stop`` is called at every step and inside the policy search; an exception it
    raises (e.g. :class:`Cancelled`, or a node shutting down) ends the session there.
    """

    def __init__(self, scenario: Scenario, world: TrialRunner, hooks: SessionHooks | None = None,
                 settings: SessionSettings | None = None,
                 should_stop: Callable[[], None] | None = None) -> None:
        self.scn = scenario
        self.world = world
        self.hooks = hooks or SessionHooks()
        self.settings = settings or SessionSettings.from_scenario(scenario)
        self._should_stop = should_stop or (lambda: None)

    # -- public ---------------------------------------------------------------------------
    def run(self, number: int, request: SessionRequest, start: SessionStart, rng: np.random.Generator,
            done: Sequence[DoneTrial] = ()) -> Outcome:
        """Run session ``number`` to its end; ``done``: its trials recorded before a restart."""
        s = _State(number, list(done))
        if not done:
            self.hooks.started(number, request, start, self.settings)
            if start.policy is not None:
                self.hooks.policy(number, "start", start.policy, {"after_trials": 0})
        else:
            self.hooks.continued(number, done, self.settings)
        sigma_pi = request.sigma_pi
        sigma_hat = None
        if request.variance_trial:
            sigma_hat = self._variance(s, start)
            if sigma_hat is not None and start.policy is not None and not noise_changed(
                    sigma_hat, start.policy.sigma_pi, self.scn.apilco.false_alarm_tolerance):
                return self._false_alarm(s, start, sigma_hat, request)
            if sigma_hat is not None:
                sigma_pi = sigma_hat
        pilco = PilcoSession(self.scn, rng=rng, sigma_pi=sigma_pi, policy=start.search_from or start.policy,
                             dataset=start.dataset)
        pilco.hyper = start.hyper
        for d in s.replay:
            if d.kind != "variance":
                pilco.add_trial(d.observations, d.actions, d.kind, fresh=d.fresh)
        self._initial_trials(s, pilco, request, start)
        old_costs = [c for k, c in s.costs if k == "warm_start"]
        candidates = self._learn(s, pilco, old_costs)
        return self._handover(s, pilco, start, candidates, old_costs, sigma_hat)

    # -- steps ----------------------------------------------------------------------------
    def _trial(self, s: _State, pilco: PilcoSession, spec: TrialSpec, search: dict | None = None,
               training: dict | None = None) -> dict[str, Any]:
        """Run one trial, add it to the session's data, record and report it."""
        self._should_stop()
        self.hooks.phase(s.number, f"{spec.kind}_trial", s.index)
        trial = self.world.run_trial(spec)
        self._should_stop()
        pilco.add_trial(trial.observations, trial.actions, spec.kind)
        rec = trial_record(self.scn, spec, trial, s.index, pilco.sigma_pi, pilco.dataset.n, search, training)
        if spec.kind == "policy":
            rec["policy_fresh"] = pilco.trials[-1]["fresh"]  # as the session counts it (stalled())
        s.index += 1
        s.costs.append((spec.kind, rec["total_cost"]))
        self.hooks.trial(s.number, rec, trial, pilco)
        return rec

    def _variance(self, s: _State, start: SessionStart) -> float | None:
        """The variance trial (zero input) and its σ̂ by Eq. (7-5) under the model at hand."""
        replayed = next((d for d in s.replay if d.kind == "variance"), None)
        if replayed is not None:
            return replayed.sigma_estimate
        spec = variance_spec(self.scn, self.settings.variance_trial_seconds)
        self._should_stop()
        self.hooks.phase(s.number, "variance_trial", s.index)
        trial = self.world.run_trial(spec)
        sigma = raw = None
        if start.model is None:
            log.warning("variance trial without a model at hand: no sigma estimate")
        else:
            sigma, raw = measured_sigma(self.scn, start.model, trial)
        sigma_pi = float("nan") if start.policy is None else start.policy.sigma_pi
        rec = trial_record(self.scn, spec, trial, s.index, sigma_pi, 0)
        if sigma is not None:
            rec.update(sigma_estimate=float(sigma), sigma_hat_raw_fluctuation=float(raw))
        s.index += 1
        self.hooks.trial(s.number, rec, trial, None)
        return sigma

    def _false_alarm(self, s: _State, start: SessionStart, sigma_hat: float, request: SessionRequest) -> Outcome:
        """σ̂ is the noise the policy was learned for: the residuals that fired were model error.

        The model at hand goes out again with the residual level the requester observed as
        its tracking reference (never below the policy's σ_ε,π), so the monitor stops firing
        on the same model error and still sees a real step.
        """
        policy = start.policy
        assert policy is not None
        observed = float(request.sigma_pi) if request.sigma_pi else float(policy.sigma_pi)
        reference = max(observed, float(policy.sigma_pi))
        log.warning("session %d: the variance trial measured sigma %.4g, within %.0f %% of the policy's "
                    "sigma_pi %.4g: a false alarm (model error, not noise); operating on with the same policy",
                    s.number, sigma_hat, 100 * self.scn.apilco.false_alarm_tolerance, policy.sigma_pi)
        if start.model is not None:
            arrays, meta = model_arrays(start.model, state_layout(self.scn), self.scn.control_dim, reference)
            self.hooks.model(s.number, "false_alarm", arrays, meta, {"after_trials": 0, "seconds": 0.0})
        out = Outcome(s.number, "false alarm", policy, None, False, sigma_hat, policy.sigma_pi, reference)
        self.hooks.ended(out)
        return out

    def _initial_trials(self, s: _State, pilco: PilcoSession, request: SessionRequest, start: SessionStart) -> None:
        warm = int(request.warm_start_trials) if start.policy is not None else 0
        plan = ["warm_start"] * warm + ["random"] * (max(self.settings.initial_trials, warm) - warm)
        n_done = sum(d.kind in INITIAL_KINDS for d in s.replay)
        if any(d.kind == "policy" for d in s.replay):
            plan = []  # learning had begun: no more initial trials
        for kind in plan[n_done:]:
            spec = TrialSpec(kind, self.scn.horizon, policy=start.policy if kind == "warm_start" else None,
                             random_action=pilco.random_action)
            self._trial(s, pilco, spec)

    def _learn(self, s: _State, pilco: PilcoSession, old_costs: list[float]) -> list[tuple[Verdict, int, Policy]]:
        """Learning iterations (Algorithm 3.1 steps 2-4); each new policy with its verdict."""
        st = self.settings
        candidates: list[tuple[Verdict, int, Policy]] = []
        policy_trials = sum(d.kind == "policy" for d in s.replay)
        if st.stop_when_solved and not old_costs and any(d.kind == "policy" and d.solved for d in s.replay):
            return candidates  # a resumed session that had solved
        while policy_trials < st.max_trials:
            training = self._train(s, pilco)
            search = self._search(s, pilco, relearning=bool(old_costs))
            first = s.index

            def run_trial(kind: str) -> tuple[bool, float]:
                timing = (search, training) if kind == "policy" else (None, None)  # learning time: policy trial
                rec = self._trial(s, pilco, TrialSpec(kind, self.scn.horizon, policy=pilco.policy), *timing)
                return bool(rec["solved"]), float(rec["total_cost"])

            verdict = judge_relearned(run_trial, old_costs, st.confirm_trials)
            policy_trials += 1
            if old_costs:
                said = "solves the task and beats" if verdict.success else \
                    "beats (without solving the task)" if verdict.eligible else "does not beat"
                log.info("session %d trial %d: the new policy %s the old one (mean cost %.3f over %d trial(s); "
                         "old policy %.3f under this noise)", s.number, first, said, verdict.cost, s.index - first,
                         float(np.mean(old_costs)))
            candidates.append((verdict, first, pilco.policy))
            self.hooks.verdict(s.number, verdict, first)
            if verdict.success and st.stop_when_solved:
                break
        return candidates

    def _train(self, s: _State, pilco: PilcoSession) -> dict[str, Any]:
        self._should_stop()
        self.hooks.phase(s.number, "training_model", s.index)
        info = pilco.train_model()
        n = pilco.dataset.num_trials
        arrays, meta = pilco.model_arrays()
        self.hooks.model(s.number, f"after{n:03d}", arrays, meta, {"after_trials": n, **info})
        return info

    def _search(self, s: _State, pilco: PilcoSession, relearning: bool) -> dict[str, Any]:
        self._should_stop()
        self.hooks.phase(s.number, "optimising_policy", s.index)
        res = pilco.optimise_policy(progress=lambda p: self.hooks.search_progress(s.number, p),
                                    should_stop=self._should_stop,
                                    max_seconds=self.settings.policy_search_seconds, relearning=relearning)
        n = pilco.dataset.num_trials
        if res.get("ok"):
            many = f" in {res['searches']} searches" if res.get("searches", 1) > 1 else ""
            log.info("policy search: %s iterations, %s evaluations%s, %.1f s, predicted cost %.3f -> %.3f (%s)",
                     res["iterations"], res["evaluations"], many, res["seconds"], res["initial_cost"],
                     res["predicted_cost"], res["message"])
        self.hooks.policy(s.number, f"after{n:03d}", pilco.policy, {"after_trials": n, **res})
        return res

    def _handover(self, s: _State, pilco: PilcoSession, start: SessionStart,
                  candidates: list[tuple[Verdict, int, Policy]], old_costs: list[float],
                  sigma_hat: float | None) -> Outcome:
        relearning = bool(old_costs)
        solved = any(v.success for v, _, _ in candidates)
        result = "solved" if solved else "out of trials"
        final, trial_of = pilco.policy, candidates[-1][1] if candidates else None
        pick = handover_index([c[0] for c in candidates], relearning=relearning)
        if pick is None and candidates and start.policy is not None and relearning:
            final, trial_of, result = start.policy, None, "kept"
            log.warning("session %d: no new policy beat the old one (best mean cost %.3f, old policy %.3f); "
                        "operating with the old policy", s.number, min(c[0].cost for c in candidates),
                        float(np.mean(old_costs)))
        elif pick is not None:
            verdict, trial_of, final = candidates[pick]
            if final is not pilco.policy:
                why = "solved" if verdict.success else "last eligible" if relearning else "lowest cost"
                log.info("session %d: operating with the policy of trial %d (%s, %.3f), not the last one",
                         s.number, trial_of, why, verdict.cost)
        tracking = pilco.sigma_pi  # the session's models carry it, also when the old policy stays
        pilco.policy = final
        self.hooks.policy(s.number, "final", final, {"after_trials": pilco.dataset.num_trials})
        out = Outcome(s.number, result, final, pilco, solved, sigma_hat, tracking, tracking, trial_of,
                      [(v, t) for v, t, _ in candidates])
        self.hooks.ended(out)
        return out


@dataclass
class _State:
    """Book-keeping of one running session."""

    number: int
    replay: list[DoneTrial]
    index: int = 0  # the next trial's number within the session
    costs: list[tuple[str, float]] = field(default_factory=list)  # (kind, cost) of its non-variance trials

    def __post_init__(self) -> None:
        self.index = len(self.replay)
        self.costs = [(d.kind, float(d.cost)) for d in self.replay if d.kind != "variance"]



"""A-PILCO offline (Chapter 7, Appendix B-2): learn, operate, detect a noise change, relearn.

Phases on one simulated clock:

1. *learn* a policy with PILCO at the scenario's noise (σ_ε,π = controller noise);
2. *operate*: consecutive trials with the policy; every measured transition gives a
   one-step GP residual (Eqs. (7-1)-(7-3)) that feeds the χ² variance tracker
   (Eqs. (7-4), (7-5));
3. on a trigger: a relearning session (:class:`~ros2_pilco.core.learning.runner.SessionRunner`,
   the one the learner node runs): a zero-input *variance trial* whose residuals estimate
   the new σ (Eq. (7-5)) and, unless that was a false alarm, learning with σ_ε,π = σ̂ from
   the policy at hand (``warm_start_trials`` trials with it instead of random input,
   Section 7-3);
4. operate again with the policy the session hands over, the tracker reset to the σ the
   session's model is tracked against.

The σ schedule's times are seconds from the start of the operation phase.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ros2_pilco.core.apilco.residuals import normalised, one_step
from ros2_pilco.core.apilco.tracker import VarianceTracker
from ros2_pilco.core.apilco.validation import residual_report
from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.learning.offline import TrialLog
from ros2_pilco.core.learning.progress import MultiHooks
from ros2_pilco.core.learning.runner import (
    Outcome,
    SessionHooks,
    SessionRequest,
    SessionRunner,
    SessionSettings,
    SessionStart,
)
from ros2_pilco.core.learning.session import PilcoSession, initial_policy
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.sim.noise import NoiseSchedule
from ros2_pilco.core.sim.system import SimulatedSystem
from ros2_pilco.core.storage.provenance import versions


def trial_residuals(session: PilcoSession, traj: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(predictions [H, D], raw residuals [H, D], gain-normalised residuals [H, D]) of one trial."""
    y = traj["observations"]
    pred, res, gain = one_step(session.model, session.layout, y[:-1], traj["actions"], y[1:])
    return pred, res, normalised(res, gain)


def evaluate(policy_fn: Callable[[np.ndarray], np.ndarray], session: PilcoSession, scn: Scenario, sigma: float,
             trials: int, seed: int) -> list[float]:
    """Total true-state cost of ``trials`` trials at constant noise σ (same draws for every policy)."""
    system = SimulatedSystem(scn, np.random.default_rng(seed), schedule=NoiseSchedule.constant(sigma))
    return [session.trial_cost(system.run(lambda y, t: policy_fn(y))["states_true"]) for _ in range(trials)]


SERIES = ("t", "true_sigma", "sigma_pi", "sigma_hat", "chi2", "lower", "upper", "triggered")


class _Adaptation:
    """One A-PILCO run on one simulated clock: its learning sessions, the tracker over the
    operation trials, the time series and events of the summary."""

    def __init__(self, scn: Scenario, seed: int, log_: TrialLog, hooks: SessionHooks | None) -> None:
        self.scn, self.log = scn, log_
        self.hooks = MultiHooks(log_, hooks) if hooks else log_
        self.rng = np.random.default_rng(seed)
        self.start = SessionStart(search_from=initial_policy(scn, self.rng))  # Eq. (4-1), before the plant's seed
        self.system = SimulatedSystem(scn, np.random.default_rng(self.rng.integers(2**63)))
        self.series: dict[str, list] = {k: [] for k in SERIES}
        self.events: list[dict[str, Any]] = []
        self.validation: list[tuple[np.ndarray, np.ndarray, float]] = []
        self.t_op = 0.0
        self.number = 0

    def session(self, request: SessionRequest, start: SessionStart, trials: int) -> Outcome:
        self.number += 1
        settings = SessionSettings.from_scenario(self.scn, max_trials=trials, stop_when_solved=False)
        return SessionRunner(self.scn, self.system, self.hooks, settings).run(self.number, request, start, self.rng)

    def begin_operation(self, schedule: str) -> None:
        """Operation starts now; the σ schedule's times count from here."""
        self.t_op = self.system.clock
        base = NoiseSchedule.parse(schedule)
        self.system.schedule = NoiseSchedule(tuple(t + self.t_op for t in base.times), base.sigmas)

    def operate(self, pilco: PilcoSession, tracker: VarianceTracker, validate: bool) -> tuple[float, float] | None:
        """One operation trial with the tracker on every transition; (time, σ̂) of its first trigger."""
        traj = self.system.run(lambda y, t: pilco.policy.action(y))
        self.log.operation(pilco, traj, operate_time=float(traj["times"][0]) - self.t_op)
        _, res, r = trial_residuals(pilco, traj)
        if validate:
            self.validation.append((traj["observations"][1:], traj["observations"][1:] - res,
                                    float(traj["noise_sigma"][-1, 0])))
        fired = None
        for k in range(r.shape[0]):
            st = tracker.update(r[k])
            t_k = float(traj["times"][k + 1]) - self.t_op
            ready = st.ready
            for key, value in (("t", t_k), ("true_sigma", float(traj["noise_sigma"][k + 1, 0])),
                               ("sigma_pi", float(np.mean(tracker.sigma_pi))),  # the reference the tracker uses
                               ("sigma_hat", float(st.sigma_hat) if ready else None),
                               ("chi2", [float(v) for v in st.chi2] if ready else None),
                               ("lower", float(st.lower) if ready else None),
                               ("upper", float(st.upper) if ready else None), ("triggered", bool(st.triggered))):
                self.series[key].append(value)
            if st.triggered and fired is None:
                fired = (t_k, float(st.sigma_hat))
        return fired

    def relearn(self, pilco: PilcoSession, observed: float, warm: int, trials: int) -> Outcome:
        """The relearning session a trigger starts, and its events."""
        scn, n_before = self.scn, len(self.log.records)
        kept = pilco.dataset.select_trials(pilco.dataset.trial_ids) if scn.apilco.keep_data else None
        request = SessionRequest(sigma_pi=observed, warm_start_trials=warm, variance_trial=True, reason="trigger")
        outcome = self.session(request, SessionStart(policy=pilco.policy, model=pilco.model, hyper=pilco.hyper,
                                                     dataset=kept), trials)
        records = self.log.records[n_before:]
        vt = next(r for r in records if r["kind"] == "variance")
        self.events.append({"event": "variance_trial", "t": vt["time"] - self.t_op, "sigma_hat": outcome.sigma_hat,
                            "sigma_hat_raw_fluctuation": vt.get("sigma_hat_raw_fluctuation"), "steps": vt["steps"],
                            "start_time": vt["time"], "true_sigma": vt["true_sigma"]})
        now = self.system.clock - self.t_op
        if outcome.result == "false alarm":
            self.events.append({"event": "false_alarm", "t": now, "sigma_hat": outcome.sigma_hat})
        else:
            first = next(r for r in records if r["kind"] != "variance")
            self.events += [{"event": "relearn_start", "t": first["time"] - self.t_op,
                             "sigma_pi": outcome.tracking_sigma},
                            {"event": "relearn_end", "t": now, "handover_trial": outcome.handover_trial,
                             "result": outcome.result}]
        return outcome

    def validation_report(self) -> dict[str, Any] | None:
        if not self.validation:
            return None
        y = np.concatenate([v[0] for v in self.validation])
        yhat = np.concatenate([v[1] for v in self.validation])
        rep = residual_report(y, yhat, self.validation[0][2])
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in rep.items()
                if k in ("vaf", "consistent", "ks_pvalue")}


def run_adaptive(scn: Scenario, *, seed: int, schedule: str, learn_trials: int, relearn_trials: int,
                 operate_seconds: float, warm_start_trials: int | None = None, eval_trials: int = 20,
                 out: Path | None = None, progress: Callable[[str], None] = lambda s: None,
                 hooks: SessionHooks | None = None) -> dict[str, Any]:
    """The whole A-PILCO experiment; returns a JSON-ready summary (time series included).
    ``hooks``: more hooks for its learning sessions (e.g. a progress display)."""
    warm = scn.apilco.warm_start_trials if warm_start_trials is None else int(warm_start_trials)
    log_ = TrialLog(progress, out, {"scenario": scn.name, "seed": seed, "experiment": "adapt"})
    run, begin = _Adaptation(scn, seed, log_, hooks), time.perf_counter()
    progress(f"phase 1: learning at sigma = {scn.noise.std} (sigma_pi = {scn.controller.noise_std})")
    pilco = run.session(SessionRequest(), run.start, learn_trials).pilco
    assert pilco is not None
    run.begin_operation(schedule)
    tracker = VarianceTracker(scn.apilco.tracker(), pilco.sigma_pi)
    progress(f"phase 2: operating for {operate_seconds:.0f} s with schedule {schedule!r} "
             f"(t = 0 at {run.t_op:.1f} s)")
    relearned, old_policy = False, pilco.policy
    operated = 0.0  # seconds of operation (variance trial and relearning not counted)
    while operated < operate_seconds:
        fired = run.operate(pilco, tracker, validate=not relearned)
        operated += scn.horizon * scn.dt
        if fired is None or relearned:
            continue
        run.events.append({"event": "trigger", "t": fired[0], "true_sigma": run.system.sigma()})
        progress(f"trigger at t = {fired[0]:.1f} s (true sigma {run.system.sigma():.3f}); variance trial "
                 f"{scn.apilco.variance_trial_duration:.0f} s")
        outcome = run.relearn(pilco, fired[1], warm, relearn_trials)
        tracker.reset(outcome.tracking_sigma)  # the noise now measured, also if the old policy stays
        if outcome.result == "false alarm":
            progress(f"variance trial: sigma_hat = {outcome.sigma_hat:.4f}, within "
                     f"{scn.apilco.false_alarm_tolerance:.0%} of sigma_pi {pilco.sigma_pi:.4f}: false alarm, "
                     "operating on")
            continue
        relearned, pilco = True, outcome.pilco
        assert pilco is not None
    comparison = _compare(old_policy, pilco, scn, run.system.sigma(), eval_trials, seed, progress) \
        if relearned else None
    events = run.events
    trig = next((e["t"] for e in events if e["event"] == "trigger"), None)
    after = [r["total_cost"] for r in log_.records if r["kind"] == "operate" and trig is not None
             and r["operate_time"] > trig]
    return {
        "scenario": scn.name, "seed": seed, "schedule": schedule, "versions": versions(),
        "trials": log_.records, "events": events, "series": run.series, "validation": run.validation_report(),
        "triggered": trig is not None, "trigger_time": trig, "comparison": comparison,
        "sigma_hat": next((e["sigma_hat"] for e in events if e["event"] == "variance_trial"), None),
        "operate_cost_after_relearn": float(np.mean(after)) if after else None,
        "wall_seconds": time.perf_counter() - begin, "settings": scn.to_dict(),
    }


def _compare(old: Policy, pilco: PilcoSession, scn: Scenario, sigma: float, trials: int, seed: int,
             progress: Callable[[str], None]) -> dict[str, Any]:
    """The old and the relearned policy over the same ``trials`` trials at the noise now."""
    progress(f"evaluating old and new policy over {trials} trials each at sigma = {sigma}")
    old_costs = evaluate(old.action, pilco, scn, sigma, trials, seed + 1)
    new_costs = evaluate(pilco.policy.action, pilco, scn, sigma, trials, seed + 1)
    out = {"sigma": sigma, "trials": trials, "old_policy_costs": old_costs, "new_policy_costs": new_costs,
           "old_mean": float(np.mean(old_costs)), "new_mean": float(np.mean(new_costs))}
    progress(f"mean total cost at sigma {sigma}: old policy {out['old_mean']:.2f}, relearned policy "
             f"{out['new_mean']:.2f}")
    return out

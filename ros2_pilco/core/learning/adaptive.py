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
from ros2_pilco.core.apilco.tracker import TrackerConfig, VarianceTracker
from ros2_pilco.core.apilco.validation import residual_report
from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.learning.offline import TrialLog
from ros2_pilco.core.learning.progress import MultiHooks
from ros2_pilco.core.learning.runner import (Outcome, SessionHooks, SessionRequest, SessionRunner, SessionSettings,
                                             SessionStart)
from ros2_pilco.core.learning.session import PilcoSession, initial_policy
from ros2_pilco.core.sim.noise import NoiseSchedule
from ros2_pilco.core.sim.system import SimulatedSystem
from ros2_pilco.core.storage.provenance import versions


def tracker_config(scn: Scenario) -> TrackerConfig:
    """The scenario's A-PILCO tracker settings."""
    a = scn.apilco
    return TrackerConfig(window=a.window, confidence=a.confidence, weights=tuple(a.weights),
                         excluded_states=tuple(a.excluded_states), rule=a.decision, k=a.k,
                         consecutive=a.consecutive)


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


def run_adaptive(scn: Scenario, *, seed: int, schedule: str, learn_trials: int, relearn_trials: int,
                 operate_seconds: float, warm_start_trials: int | None = None, eval_trials: int = 20,
                 out: Path | None = None, progress: Callable[[str], None] = lambda s: None,
                 hooks: SessionHooks | None = None) -> dict[str, Any]:
    """The whole A-PILCO experiment; returns a JSON-ready summary (time series included).
    ``hooks``: more hooks for its learning sessions (e.g. a progress display)."""
    rng = np.random.default_rng(seed)
    warm = scn.apilco.warm_start_trials if warm_start_trials is None else int(warm_start_trials)
    start = SessionStart(search_from=initial_policy(scn, rng))  # Eq. (4-1), before the plant's seed
    system = SimulatedSystem(scn, np.random.default_rng(rng.integers(2**63)))
    log_ = TrialLog(progress, out, {"scenario": scn.name, "seed": seed, "experiment": "adapt"})
    begin = time.perf_counter()

    def session(number: int, request: SessionRequest, start: SessionStart, trials: int) -> Outcome:
        settings = SessionSettings.from_scenario(scn, max_trials=trials, stop_when_solved=False)
        return SessionRunner(scn, system, MultiHooks(log_, hooks) if hooks else log_, settings).run(
            number, request, start, rng)

    progress(f"phase 1: learning at sigma = {scn.noise.std} (sigma_pi = {scn.controller.noise_std})")
    outcome = session(1, SessionRequest(), start, learn_trials)
    pilco = outcome.pilco
    assert pilco is not None

    t_op = system.clock
    base = NoiseSchedule.parse(schedule)
    system.schedule = NoiseSchedule(tuple(t + t_op for t in base.times), base.sigmas)
    tracker = VarianceTracker(tracker_config(scn), pilco.sigma_pi)
    series: dict[str, list] = {k: [] for k in ("t", "true_sigma", "sigma_pi", "sigma_hat", "chi2", "lower",
                                               "upper", "triggered")}
    events: list[dict[str, Any]] = []
    validation_data: list[tuple[np.ndarray, np.ndarray, float]] = []
    progress(f"phase 2: operating for {operate_seconds:.0f} s with schedule {schedule!r} (t = 0 at {t_op:.1f} s)")
    relearned, number = False, 1
    old_policy = pilco.policy
    operated = 0.0  # seconds of operation (variance trial and relearning not counted)
    while operated < operate_seconds:
        traj = system.run(lambda y, t: pilco.policy.action(y))
        operated += scn.horizon * scn.dt
        rec = log_.operation(pilco, traj, operate_time=float(traj["times"][0]) - t_op)
        _, res, r = trial_residuals(pilco, traj)
        if not relearned:
            validation_data.append((traj["observations"][1:], traj["observations"][1:] - res,
                                    float(traj["noise_sigma"][-1, 0])))
        fired, st = None, None
        for k in range(r.shape[0]):
            st = tracker.update(r[k])
            t_k = float(traj["times"][k + 1]) - t_op
            series["t"].append(t_k)
            series["true_sigma"].append(float(traj["noise_sigma"][k + 1, 0]))
            series["sigma_pi"].append(float(np.mean(tracker.sigma_pi)))  # the reference the tracker uses
            series["sigma_hat"].append(float(st.sigma_hat) if st.ready else None)
            series["chi2"].append([float(v) for v in st.chi2] if st.ready else None)
            series["lower"].append(float(st.lower) if st.ready else None)
            series["upper"].append(float(st.upper) if st.ready else None)
            series["triggered"].append(bool(st.triggered))
            if st.triggered and fired is None:
                fired, observed = t_k, float(st.sigma_hat)
        if fired is None or relearned:
            continue
        events.append({"event": "trigger", "t": fired, "true_sigma": system.sigma()})
        progress(f"trigger at t = {fired:.1f} s (true sigma {system.sigma():.3f}); variance trial "
                 f"{scn.apilco.variance_trial_duration:.0f} s")
        number += 1
        n_before = len(log_.records)
        kept = pilco.dataset.select_trials(pilco.dataset.trial_ids) if scn.apilco.keep_data else None
        request = SessionRequest(sigma_pi=observed, warm_start_trials=warm, variance_trial=True, reason="trigger")
        outcome = session(number, request, SessionStart(policy=pilco.policy, model=pilco.model, hyper=pilco.hyper,
                                                        dataset=kept), relearn_trials)
        records = log_.records[n_before:]
        vt = next(r for r in records if r["kind"] == "variance")
        events.append({"event": "variance_trial", "t": vt["time"] - t_op, "sigma_hat": outcome.sigma_hat,
                       "sigma_hat_raw_fluctuation": vt.get("sigma_hat_raw_fluctuation"), "steps": vt["steps"],
                       "start_time": vt["time"], "true_sigma": vt["true_sigma"]})
        if outcome.result == "false alarm":
            events.append({"event": "false_alarm", "t": system.clock - t_op, "sigma_hat": outcome.sigma_hat})
            progress(f"variance trial: sigma_hat = {outcome.sigma_hat:.4f}, within "
                     f"{scn.apilco.false_alarm_tolerance:.0%} of sigma_pi {pilco.sigma_pi:.4f}: false alarm, "
                     "operating on")
            tracker.reset(outcome.tracking_sigma)
            continue
        relearned = True
        first = next(r for r in records if r["kind"] != "variance")
        events.append({"event": "relearn_start", "t": first["time"] - t_op, "sigma_pi": outcome.tracking_sigma})
        events.append({"event": "relearn_end", "t": system.clock - t_op, "handover_trial": outcome.handover_trial,
                       "result": outcome.result})
        pilco = outcome.pilco
        assert pilco is not None
        tracker.reset(outcome.tracking_sigma)  # the noise now measured, also if the old policy stays

    report = None
    if validation_data:
        y = np.concatenate([v[0] for v in validation_data])
        yhat = np.concatenate([v[1] for v in validation_data])
        rep = residual_report(y, yhat, validation_data[0][2])
        report = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in rep.items()
                  if k in ("vaf", "consistent", "ks_pvalue")}
    comparison = None
    if relearned:
        sigma_now = system.sigma()
        progress(f"evaluating old and new policy over {eval_trials} trials each at sigma = {sigma_now}")
        old_costs = evaluate(old_policy.action, pilco, scn, sigma_now, eval_trials, seed + 1)
        new_costs = evaluate(pilco.policy.action, pilco, scn, sigma_now, eval_trials, seed + 1)
        comparison = {"sigma": sigma_now, "trials": eval_trials, "old_policy_costs": old_costs,
                      "new_policy_costs": new_costs, "old_mean": float(np.mean(old_costs)),
                      "new_mean": float(np.mean(new_costs))}
        progress(f"mean total cost at sigma {sigma_now}: old policy {comparison['old_mean']:.2f}, "
                 f"relearned policy {comparison['new_mean']:.2f}")
    ops = [r for r in log_.records if r["kind"] == "operate"]
    trig = next((e["t"] for e in events if e["event"] == "trigger"), None)
    after = [r["total_cost"] for r in ops if trig is not None and r["operate_time"] > trig]
    return {
        "scenario": scn.name, "seed": seed, "schedule": schedule, "versions": versions(),
        "trials": log_.records, "events": events, "series": series, "validation": report,
        "triggered": trig is not None, "trigger_time": trig, "comparison": comparison,
        "sigma_hat": next((e["sigma_hat"] for e in events if e["event"] == "variance_trial"), None),
        "operate_cost_after_relearn": float(np.mean(after)) if after else None,
        "wall_seconds": time.perf_counter() - begin, "settings": scn.to_dict(),
    }

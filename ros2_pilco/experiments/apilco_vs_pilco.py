"""`ros2-pilco experiment apilco-vs-pilco` (Section 7-3, Figs. 7-6 and 7-7).

Fig. 7-6: mean total cost over N trials per noise σ ∈ {0.01, ..., 0.1} of
  * PILCO: the GP controller learned at σ = σ_ε,π = 0.01, kept unchanged;
  * A-PILCO: at each σ a zero-input variance trial gives σ̂ (Eq. (7-5)), then a new
    learning session with σ_ε,π = σ̂ starts from the old policy: the relearning step of
    ``adaptive.run_adaptive`` (fresh data, the old GP hyper-parameters, warm-start trials
    instead of random input, Section 7-3), except that the warm-start trials run the old
    controller as learned; ``run_adaptive`` runs them with σ_ε,π already set to σ̂, which
    for a GP controller is a different function (β of Eq. (3-49) changes).
Fig. 7-7: learning curves (total cost per trial) at σ = σ_ε,π = 0.04 with 0, 1 or 2 of
the two initialisation trials run with the old controller (0: random input and a fresh
policy, no prior knowledge; 1, 2: the old policy also starts the optimisation); per curve
its best policy cost ("the solution converges to the same value") and the mean cost of its
policy trials (low when the curve comes down in few iterations and stays down).
Section 7-1: at every σ of the grid the zero-input variance trial alone gives σ̂ (Eq. (7-5);
the thesis's 0.0203 at σ = 0.02), whether or not that σ gets a relearning session.

The σ = 0.01 PILCO controller is the one of the noise studies (shared through
``<out>/policies``). Every relearning session and evaluation is one unit
(:mod:`ros2_pilco.experiments.executor`), seeded from its own settings.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.learning.offline import TrialLog
from ros2_pilco.core.learning.runner import (
    Outcome,
    SessionRequest,
    SessionRunner,
    SessionSettings,
    SessionStart,
    measured_sigma,
    variance_spec,
)
from ros2_pilco.core.learning.session import initial_policy
from ros2_pilco.core.sim.noise import NoiseSchedule
from ros2_pilco.core.sim.system import SimulatedSystem
from ros2_pilco.core.storage.dataset import Dataset
from ros2_pilco.experiments.common import (
    QUICK_LEARNING,
    Learned,
    Progress,
    error_bars,
    evaluate_learned,
    evaluate_policy,
    learned_from_bundle,
    learned_of,
    seed_summary,
    summary_header,
    write_csv,
    write_json,
)
from ros2_pilco.experiments.executor import Task, import_legacy_cache, run_tasks
from ros2_pilco.experiments.noise_study import BASE_SIGMA, EVAL_SEED, controller_tasks, learning_scenario

NAME = "apilco-vs-pilco"
SIGMAS = tuple(round(0.01 * k, 2) for k in range(1, 11))
QUICK_SIGMAS = (0.01, 0.03, 0.05, 0.1)  # PILCO evaluations (cheap)
QUICK_APILCO_SIGMAS = (0.1,)  # A-PILCO relearning (a full learning session per σ)
CURVE_SIGMA = 0.04  # Fig. 7-7: the noise changes from 0.01² to 0.04²
WARM_STARTS = (0, 1, 2)  # initialisation trials run with the old controller (Fig. 7-7)
INIT_TRIALS = 2  # "The first two trials are initialization trials" (Fig. 7-7)
RELEARN_ITERATIONS = 8
PROCEDURE = 7  # in every cache key: bump when a change alters the results
QUICK_VARIANCE_TRIAL = 10.0  # s of zero input in quick mode (full: the scenario's 50 s)


def _relearn(scn: Scenario, system: SimulatedSystem, rng: np.random.Generator, request: SessionRequest,
             start: SessionStart, progress: Progress, **settings: Any) -> tuple[list[dict[str, Any]], Outcome]:
    """One relearning session (the learner node's, :class:`SessionRunner`) with ``settings``
    over the scenario's and no stop at the first success; the warm-start trials run the old
    controller as learned (with the new σ_ε,π a GP controller is a different function,
    Eq. (3-49)). It ends with the policy the learner node would hand over. Returns its
    trial records (the variance trial's included) and its outcome."""
    log_ = TrialLog(progress, None, {"scenario": scn.name, "experiment": NAME})
    runner = SessionRunner(scn, system, log_, SessionSettings.from_scenario(scn, stop_when_solved=False, **settings))
    outcome = runner.run(2, request, start, rng)
    return log_.records, outcome


def kept_data(base: Learned, scn: Scenario) -> Dataset | None:
    """A copy of the base session's data for a relearning model (``apilco.keep_data``), else None."""
    if not scn.apilco.keep_data:
        return None
    if base.dataset is None:
        raise ValueError(f"apilco.keep_data: the cached controller {base.tag} has no dataset (cached before "
                         "datasets were kept); delete its directory under policies/ to learn it again")
    return base.dataset.select_trials(base.dataset.trial_ids)


def _point_world(scn: Scenario, sigma: float, seed: int) -> tuple[np.random.Generator, SimulatedSystem]:
    """The generator and simulated plant of one (σ, seed) point: its variance trial is
    the first trial on this system, so every unit of the point measures the same σ̂."""
    rng = np.random.default_rng([seed, int(round(sigma * 1e4)), 76])
    return rng, SimulatedSystem(scn, np.random.default_rng(rng.integers(2**63)),
                                schedule=NoiseSchedule.constant(sigma))


def variance_point(base: Learned, scn: Scenario, sigma: float, seed: int, *, duration: float) -> dict[str, Any]:
    """The zero-input variance trial at σ alone and its σ̂ by Eq. (7-5) under the old model
    (Section 7-1: σ = 0.02 gives σ̂ = 0.0203 in the thesis); the same trial the A-PILCO
    relearning session at this point starts with."""
    _, system = _point_world(scn, sigma, seed)
    sigma_hat, raw = measured_sigma(scn, base.model, system.run_trial(variance_spec(scn, duration)))
    return {"sigma": sigma, "seed": seed, "sigma_hat": sigma_hat, "sigma_hat_raw_fluctuation": raw}


def apilco_point(base: Learned, scn: Scenario, sigma: float, seed: int, *, trials: int, iterations: int,
                 duration: float, progress: Progress) -> dict[str, Any]:
    """Variance trial at σ, relearn with σ_ε,π = σ̂ from the old policy, evaluate at σ."""
    rng, system = _point_world(scn, sigma, seed)
    tag = f"[{NAME} sigma {sigma:g} seed {seed}]"
    progress(f"{tag} variance trial, then relearning {iterations} iterations")
    request = SessionRequest(warm_start_trials=scn.apilco.warm_start_trials, variance_trial=True)
    start = SessionStart(policy=base.policy, model=base.model, hyper=base.hyper, dataset=kept_data(base, scn))
    records, outcome = _relearn(scn, system, rng, request, start, lambda s: progress(f"{tag} {s}"),
                                max_trials=iterations, variance_trial_seconds=duration)
    assert outcome.policy is not None and outcome.sigma_hat is not None
    ev = evaluate_policy(outcome.policy, scn, sigma, trials, EVAL_SEED + seed)
    vt = next(r for r in records if r["kind"] == "variance")
    learning = [r for r in records if r["kind"] != "variance"]
    return {"sigma": sigma, "seed": seed, "sigma_hat": outcome.sigma_hat, "result": outcome.result,
            "sigma_hat_raw_fluctuation": vt.get("sigma_hat_raw_fluctuation"),
            "learning_costs": [r["total_cost"] for r in learning], "kinds": [r["kind"] for r in learning], **ev}


def warm_start_curve(base: Learned, scn: Scenario, warm: int, seed: int, *, iterations: int,
                     progress: Progress) -> dict[str, Any]:
    """One Fig. 7-7 learning session at σ = σ_ε,π = 0.04 with ``warm`` old-controller trials."""
    rng = np.random.default_rng([seed, warm, 77])
    system = SimulatedSystem(scn, np.random.default_rng(rng.integers(2**63)),
                             schedule=NoiseSchedule.constant(CURVE_SIGMA))
    if warm > 0:
        start = SessionStart(policy=base.policy, hyper=base.hyper)
    else:  # no prior knowledge: a fresh controller and random input
        start = SessionStart(search_from=initial_policy(scn, rng, CURVE_SIGMA))
    tag = f"[{NAME} fig 7-7 warm {warm} seed {seed}]"
    # a learning curve, one trial per iteration as in Fig. 7-7: no confirmation trials
    records, _ = _relearn(scn, system, rng, SessionRequest(sigma_pi=CURVE_SIGMA, warm_start_trials=warm), start,
                          lambda s: progress(f"{tag} {s}"), max_trials=iterations, initial_trials=INIT_TRIALS,
                          confirm_trials=0)
    return {"warm_start": warm, "seed": seed, "costs": [r["total_cost"] for r in records],
            "kinds": [r["kind"] for r in records], "solved": [bool(r["solved"]) for r in records]}


def variance_unit(tag: str, scn: Scenario, sigma: float, seed: int, duration: float,
                  controller: dict[str, bytes]) -> dict[str, Any]:
    """:func:`variance_point` as a task."""
    return variance_point(learned_from_bundle(tag, controller), scn, sigma, seed, duration=duration)


def apilco_unit(tag: str, scn: Scenario, sigma: float, seed: int, trials: int, iterations: int, duration: float,
                controller: dict[str, bytes], progress: Progress = print) -> dict[str, Any]:
    """:func:`apilco_point` as a task (``controller``: the base controller's bundle)."""
    return apilco_point(learned_from_bundle(tag, controller), scn, sigma, seed, trials=trials,
                        iterations=iterations, duration=duration, progress=progress)


def curve_unit(tag: str, scn: Scenario, warm: int, seed: int, iterations: int, controller: dict[str, bytes],
               progress: Progress = print) -> dict[str, Any]:
    """:func:`warm_start_curve` as a task."""
    return warm_start_curve(learned_from_bundle(tag, controller), scn, warm, seed, iterations=iterations,
                            progress=progress)


def _pool(units: list[dict[str, Any]]) -> dict[str, Any]:
    c = np.concatenate([u["costs"] for u in units])
    return {"mean": float(c.mean()), "sem": float(c.std(ddof=1) / np.sqrt(c.size)) if c.size > 1 else 0.0,
            "solved_fraction": float(np.mean([u["solved_fraction"] for u in units])),
            "across_seeds": seed_summary(units), "per_seed_mean": [u["mean"] for u in units]}


def run(out: Path, *, quick: bool = False, seeds: Sequence[int] = (0,), scenario: str | None = None,
        overrides: dict[str, Any] | None = None, eval_trials: int | None = None,
        relearn_sigmas: Sequence[float] | None = None, sigmas: Sequence[float] | None = None,
        warm_starts: Sequence[int] | None = None, executor: Any = None, progress: Progress = print,
        **_: Any) -> dict[str, Any]:
    """Run (or resume) Figs. 7-6 and 7-7; writes apilco-vs-pilco.{json,csv} and two PNGs.

    ``sigmas``: the noise grid where PILCO is evaluated (default: 0.01 ... 0.1);
    ``relearn_sigmas``: the σ values of it that get an A-PILCO relearning session (each a full
    learning session; default: all of the grid); ``warm_starts``: the Fig. 7-7 curves (numbers
    of old-controller initialisation trials; default 0, 1, 2; empty: no Fig. 7-7).
    """
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    enable_jax_x64()  # float64 and the persistent compilation cache
    trials = int(eval_trials or (10 if quick else 100))
    grid = tuple(round(float(v), 6) for v in sigmas) if sigmas else (QUICK_SIGMAS if quick else SIGMAS)
    apilco_sigmas = tuple(g for g in QUICK_APILCO_SIGMAS if g in grid) if quick else grid
    if relearn_sigmas:
        on_grid = {float(v): next((g for g in grid if abs(g - float(v)) < 1e-9), None) for v in relearn_sigmas}
        unknown = [v for v, g in on_grid.items() if g is None]
        if unknown:
            raise ValueError(f"relearn sigmas {unknown} are not on the grid {list(grid)}")
        apilco_sigmas = tuple(g for g in on_grid.values() if g is not None)
    warms = tuple(int(w) for w in (WARM_STARTS if warm_starts is None else warm_starts))
    bad = [w for w in warms if not 0 <= w <= INIT_TRIALS]
    if bad:
        raise ValueError(f"warm starts must lie in 0..{INIT_TRIALS}, got {bad}")
    seeds = tuple(seeds)
    iterations = 1 if quick else RELEARN_ITERATIONS
    scn = learning_scenario(BASE_SIGMA, quick=quick, scenario=scenario, overrides=overrides)
    duration = QUICK_VARIANCE_TRIAL if quick else scn.apilco.variance_trial_duration
    import_legacy_cache(out / f"{NAME}.cache.json", out, f"{NAME}/")
    ctrl = controller_tasks((BASE_SIGMA,), seeds, quick=quick, scenario=scenario, overrides=overrides)
    tasks: list[Task] = list(ctrl.values())
    relearn = (f"it{iterations}/vt{duration:g}/w{scn.apilco.warm_start_trials}/c{scn.apilco.confirm_trials}"
               + ("/keep" if scn.apilco.keep_data else "")
               + (f"/f{scn.apilco.relearn_fresh_starts}" if scn.apilco.relearn_fresh_starts else ""))
    pkeys, akeys, ckeys, vkeys = {}, {}, {}, {}
    for sigma in grid:
        for seed in seeds:
            tag = ctrl[(BASE_SIGMA, seed)].key
            key = f"v{PROCEDURE}/{tag}/sigma{sigma:g}/n{trials}/s{EVAL_SEED + seed}"
            k = pkeys[(sigma, seed)] = f"{NAME}/pilco/{key}"
            tasks.append(Task(k, evaluate_learned, (tag, sigma, trials, EVAL_SEED + seed, scn, False),
                              deps={"controller": tag}, label=f"PILCO {tag} at sigma {sigma:g}"))
            k = vkeys[(sigma, seed)] = f"{NAME}/variance/v{PROCEDURE}/{tag}/sigma{sigma:g}/vt{duration:g}"
            tasks.append(Task(k, variance_unit, (tag, scn, sigma, seed, duration), deps={"controller": tag},
                              label=f"variance trial {tag} at sigma {sigma:g}"))
            if sigma in apilco_sigmas:
                k = akeys[(sigma, seed)] = f"{NAME}/apilco/{key}/{relearn}"
                tasks.append(Task(k, apilco_unit, (tag, scn, sigma, seed, trials, iterations, duration),
                                  deps={"controller": tag}, progress=True,
                                  label=f"A-PILCO relearning {tag} at sigma {sigma:g}"))
    for warm in warms:
        for seed in seeds:
            tag = ctrl[(BASE_SIGMA, seed)].key
            k = ckeys[(warm, seed)] = f"{NAME}/v{PROCEDURE}/curve/{tag}/warm{warm}/it{iterations}" + (
                f"/f{scn.apilco.relearn_fresh_starts}" if warm and scn.apilco.relearn_fresh_starts else "")
            tasks.append(Task(k, curve_unit, (tag, scn, warm, seed, iterations), deps={"controller": tag},
                              progress=True, label=f"Fig. 7-7 curve {tag}, {warm} warm start(s)"))
    res = run_tasks(tasks, out, executor, progress=progress)
    bases = {k: learned_of(res, t) for k, t in ctrl.items()}
    fig6, rows = [], []
    for sigma in grid:
        pilco = [res[pkeys[(sigma, seed)]] for seed in seeds]
        apilco = [res[akeys[(sigma, seed)]] for seed in seeds if (sigma, seed) in akeys]
        rows += [("fig7-6", "pilco", sigma, seed, u["mean"], "") for seed, u in zip(seeds, pilco)]
        rows += [("fig7-6", "apilco", sigma, seed, u["mean"], f"sigma_hat={u['sigma_hat']:.5f}")
                 for seed, u in zip(seeds, apilco)]
        p = _pool(pilco)
        vt = [res[vkeys[(sigma, seed)]]["sigma_hat"] for seed in seeds]
        point: dict[str, Any] = {"sigma": sigma, "pilco": p, "apilco": None,
                                 "variance_trial_sigma_hat": float(np.mean(vt)),
                                 "variance_trial_sigma_hat_per_seed": vt}
        line = (f"[{NAME}] sigma {sigma:g}: variance trial sigma_hat {np.mean(vt):.4f}, "
                f"PILCO {p['mean']:.3f} ± {p['sem']:.3f}")
        if apilco:
            a = _pool(apilco)
            point.update(apilco=a, sigma_hat=float(np.mean([u["sigma_hat"] for u in apilco])),
                         sigma_hat_per_seed=[u["sigma_hat"] for u in apilco],
                         relearn_costs={str(u["seed"]): u["learning_costs"] for u in apilco},
                         apilco_minus_pilco_across_seeds=seed_summary(
                             [{"mean": ua["mean"] - up["mean"], "solved_fraction": ua["solved_fraction"]
                               - up["solved_fraction"]} for ua, up in zip(apilco, pilco)]))
            line += f", A-PILCO {a['mean']:.3f} ± {a['sem']:.3f} (sigma_hat {point['sigma_hat']:.4f})"
        fig6.append(point)
        progress(line)
    fig7 = []
    for warm in warms:
        curves = [res[ckeys[(warm, seed)]] for seed in seeds]
        rows += [("fig7-7", f"warm{warm}", i, c["seed"], v, k) for c in curves for i, (v, k) in
                 enumerate(zip(c["costs"], c["kinds"]))]
        mean_curve = np.mean([c["costs"] for c in curves], axis=0)
        policy = [[v for v, k in zip(c["costs"], c["kinds"]) if k == "policy"] for c in curves]
        best = [min(p) for p in policy]
        # the mean over a curve's policy trials: low when it comes down fast and stays down
        level = [float(np.mean(p)) for p in policy]
        fig7.append({"warm_start": warm, "kinds": curves[0]["kinds"], "mean_curve": mean_curve.tolist(),
                     "costs_per_seed": {str(c["seed"]): c["costs"] for c in curves},
                     "best_policy_cost": float(min(v for v, k in zip(mean_curve, curves[0]["kinds"])
                                                   if k == "policy")),
                     "best_policy_cost_per_seed": best,
                     "mean_policy_cost": float(np.mean(level)), "mean_policy_cost_per_seed": level,
                     "best_policy_cost_across_seeds": seed_summary([{"mean": b, "solved_fraction": 0.0}
                                                                    for b in best])})
        progress(f"[{NAME}] fig 7-7, {warm} warm-start trial(s): total cost per trial "
                 + " ".join(f"{v:.2f}" for v in mean_curve))
    changed = [r for r in fig6 if r["sigma"] > BASE_SIGMA and r["apilco"] is not None]
    summary = summary_header(NAME, quick, seeds, scn, res, start, {
        "sigmas": list(grid), "apilco_sigmas": list(apilco_sigmas), "base_sigma_pi": BASE_SIGMA,
        "eval_trials": trials, "relearn_iterations": iterations,
        "variance_trial_seconds": duration, "warm_start_trials_fig7_6": scn.apilco.warm_start_trials,
        "curve_sigma": CURVE_SIGMA, "warm_starts": list(warms), "init_trials_fig7_7": INIT_TRIALS,
        "learning_iterations_base": scn.learning.max_trials, "overrides": dict(overrides or {}),
        "quick_learning": QUICK_LEARNING if quick else None})
    summary.update(
        policies_learned=sum(b.fresh for b in bases.values()), base_tags=[b.tag for b in bases.values()],
        fig7_6=fig6, fig7_7=fig7,
        apilco_better_fraction=float(np.mean([r["apilco"]["mean"] < r["pilco"]["mean"] for r in changed]))
        if changed else None,
        mean_cost_ratio_pilco_over_apilco=float(np.mean([r["pilco"]["mean"] / r["apilco"]["mean"] for r in changed]))
        if changed else None)
    write_json(out / f"{NAME}.json", summary)
    write_csv(out / f"{NAME}.csv", ("figure", "series", "x", "seed", "total_cost", "note"), rows)
    _plot(summary, out)
    return summary


def _plot(summary: dict[str, Any], out: Path) -> None:
    from ros2_pilco.plots import plt, save

    f6 = summary["fig7_6"]
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for key, style, label in (("pilco", "b-o", f"PILCO (σ_ε,π = {BASE_SIGMA:g})"),
                              ("apilco", "r:s", "A-PILCO (σ_ε,π = σ̂)")):
        rs = [r for r in f6 if r[key] is not None]
        err, bars = error_bars([r[key] for r in rs])
        ax.errorbar([r["sigma"] for r in rs], [r[key]["mean"] for r in rs], yerr=err,
                    fmt=style, ms=4, capsize=2, label=label)
        if len(summary["seeds"]) > 1:  # each seed's mean cost: the spread between seeds
            for r in rs:
                ax.plot([r["sigma"]] * len(r[key]["per_seed_mean"]), r[key]["per_seed_mean"], style[0] + ".",
                        ms=3, alpha=0.4)
    ax.set_xlabel("measurement-noise σ")
    ax.set_ylabel(f"mean total cost ({summary['parameters']['eval_trials']} trials per seed)")
    ax.legend(frameon=False, title=bars, title_fontsize=7)
    ax.set_title(f"PILCO vs A-PILCO, {summary['scenario']} (cf. Fig. 7-6)")
    save(fig, out / f"{NAME}_fig7-6.png")
    if not summary["fig7_7"]:
        return
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for r, style in zip(summary["fig7_7"], ("b-o", "r:s", "g--^")):
        ax.plot(range(len(r["mean_curve"])), r["mean_curve"], style, ms=4,
                label=f"{r['warm_start']} trial(s) with the old controller"
                      + (f" (mean of {len(r['costs_per_seed'])} seeds)" if len(r["costs_per_seed"]) > 1 else ""))
        if len(r["costs_per_seed"]) > 1:
            for c in r["costs_per_seed"].values():
                ax.plot(range(len(c)), c, style[0] + style[1:-1], lw=0.5, alpha=0.35)
    ax.axvline(INIT_TRIALS - 0.5, color="0.6", lw=0.8)
    ax.set_xlabel("trial (left of the grey line: initialisation)")
    ax.set_ylabel("total cost")
    ax.legend(frameon=False, fontsize=8)
    ax.set_title(f"Relearning at σ = {CURVE_SIGMA:g} with prior knowledge (cf. Fig. 7-7)")
    save(fig, out / f"{NAME}_fig7-7.png")

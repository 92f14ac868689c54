"""`ros2-pilco experiment noise-{variance,skewness,kurtosis,extremes}` (Chapter 6, Figs. 6-2..6-8).

GP controllers are learned (Algorithm 3.1) with Gaussian measurement noise of
σ = σ_ε,π ∈ {0.01, 0.04, 0.06} and then evaluated, without relearning, over many trials
per noise setting (Section 6-1):

* variance:  Gaussian σ from 0.001 to 0.1 (Eq. (6-3), Fig. 6-2);
* skewness:  skew-normal α from −10 to 10 at mean 0, σ = 0.01 (Eqs. (6-4)/(6-5), Fig. 6-4);
* kurtosis:  σ · Student-t with ν from 0.1 to 8, σ = 0.01 (Eqs. (6-6)-(6-8), Fig. 6-6);
* extremes:  salt & pepper ±a with p = σ²/(2a²), σ = 0.01 (Eqs. (6-9)/(6-10), Fig. 6-8).

Outputs the mean total cost per setting and controller and, for the σ_ε,π = 0.01
controller, the per-state RMS error over time of the true states against the model's
predicted mean trajectory (Figs. 6-3, 6-5, 6-7; the black "reference" is a second set of
trials at the learning noise) and of the measured against the true states. Learned
policies are kept under ``<out>/policies`` and shared by the four studies (and by
``apilco-vs-pilco``) when they write to the same ``--out``; every evaluation is one unit
(:mod:`ros2_pilco.experiments.executor`). With several seeds, every setting also gets the
mean and 95 % interval across the seeds' mean costs.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.config.scenario import Scenario, load_scenario
from ros2_pilco.experiments.common import (
    QUICK_LEARNING,
    Progress,
    controller_task,
    error_bars,
    evaluate_learned,
    learned_of,
    scenario_with,
    seed_summary,
    summary_header,
    trend,
    write_csv,
    write_json,
)
from ros2_pilco.experiments.executor import Task, import_legacy_cache, run_tasks

SIGMA_PI = (0.01, 0.04, 0.06)  # σ_ε,π of the three learned controllers (Fig. 6-2b)
QUICK_SIGMA_PI = (0.01, 0.04)
BASE_SIGMA = 0.01  # σ of the skewness, kurtosis and extremes studies (fixed variance 0.01²)
LEARNING_ITERATIONS = 10  # "ten learning iterations" (Section 6-1)
EVAL_SEED, REFERENCE_SEED = 1000, 2000  # + run seed: common draws for all settings / the reference


@dataclass(frozen=True)
class NoiseStudy:
    """One Chapter 6 sweep: noise kind, swept parameter, grids, which controllers."""

    name: str
    kind: str
    param: str | None  # the noise parameter swept; None: σ itself (variance study)
    label: str
    grid: tuple[float, ...]
    quick_grid: tuple[float, ...]
    rms_settings: tuple[float, ...]  # curves of the RMS figure (thesis's choice)
    all_controllers: bool  # evaluate all three σ_ε,π controllers (else only 0.01)
    figure: str

    def noise(self, value: float) -> tuple[dict[str, Any], float]:
        """(scenario noise overrides, σ) of one setting."""
        if self.param is None:
            return {"noise.kind": self.kind, "noise.params": {}, "noise.std": value}, value
        return {"noise.kind": self.kind, "noise.params": {self.param: value}, "noise.std": BASE_SIGMA}, BASE_SIGMA


def _grid(lo: float, hi: float, step: float) -> tuple[float, ...]:
    return tuple(float(v) for v in np.round(np.arange(lo, hi + step / 2, step), 6))


STUDIES = {s.name: s for s in (
    NoiseStudy("noise-variance", "gaussian", None, "noise σ",
               (0.001, 0.005, 0.01, 0.016, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.1),
               (0.001, 0.01, 0.04, 0.1), (0.01, 0.02, 0.03, 0.04), True, "Figs. 6-2/6-3"),
    NoiseStudy("noise-skewness", "skew_normal", "alpha", "skew-normal shape α", _grid(-10, 10, 0.5),
               (-10.0, -4.0, 0.0, 4.0, 10.0), (-10.0, -4.0, 0.0, 10.0), False, "Figs. 6-4/6-5"),
    NoiseStudy("noise-kurtosis", "student_t", "nu", "Student-t degrees of freedom ν", _grid(0.1, 8.0, 0.1),
               (0.5, 2.0, 4.0, 8.0), (1.9, 3.2, 6.2, 8.0), False, "Figs. 6-6/6-7"),
    NoiseStudy("noise-extremes", "salt_pepper", "a", "salt & pepper location a", _grid(0.01, 0.1, 0.005),
               (0.01, 0.03, 0.1), (0.01, 0.03, 0.05, 0.1), True, "Fig. 6-8"))}


def learning_scenario(sigma_pi: float, *, quick: bool, scenario: str | None,
                      overrides: dict[str, Any] | None) -> Scenario:
    """GP controller learned with Gaussian noise σ = σ_ε,π (quick: second-order, tiny budgets)."""
    base = load_scenario(scenario or ("second_order" if quick else "cartpole"))
    return scenario_with(base, {"controller.type": "gp", "noise.kind": "gaussian", "noise.params": {},
                                "noise.std": sigma_pi, "controller.noise_std": sigma_pi,
                                "learning.max_trials": LEARNING_ITERATIONS},
                         QUICK_LEARNING if quick else {}, dict(overrides or {}))


def controller_tasks(sigmas: Sequence[float], seeds: Sequence[int], *, quick: bool, scenario: str | None,
                     overrides: dict[str, Any] | None) -> dict[tuple[float, int], Task]:
    """The tasks learning the σ_ε,π controllers per seed (shared through ``out/policies``)."""
    return {(s, seed): controller_task(f"gp-sigma{s:g}", learning_scenario(s, quick=quick, scenario=scenario,
                                                                           overrides=overrides), seed)
            for s in sigmas for seed in seeds}


NAMESPACE = "noise/"  # unit keys of the four noise studies (they share the reference trials)


def _pool(units: list[dict[str, Any]], key: str = "rms_vs_prediction") -> dict[str, Any]:
    """Pool equally sized per-seed evaluations: mean, SEM, solved fraction, pooled RMS."""
    costs = np.concatenate([u["costs"] for u in units])
    rms = [u[key] for u in units if u.get(key) is not None]
    return {"mean": float(costs.mean()), "sem": float(costs.std(ddof=1) / np.sqrt(costs.size)) if costs.size > 1
            else 0.0, "solved_fraction": float(np.mean([u["solved_fraction"] for u in units])),
            "trials": int(costs.size),
            key: np.sqrt(np.mean(np.square(rms), axis=0)).tolist() if rms else None}


def run(name: str, out: Path, *, quick: bool = False, seeds: Sequence[int] = (0,), scenario: str | None = None,
        overrides: dict[str, Any] | None = None, eval_trials: int | None = None, grid: Sequence[float] | None = None,
        sigma_pi: Sequence[float] | None = None, executor: Any = None, progress: Progress = print,
        **_: Any) -> dict[str, Any]:
    """Run (or resume) one noise study; writes <name>.{json,csv}, <name>.png, <name>_rms.png.

    ``grid`` / ``sigma_pi``: a subset of the settings / controllers (default: the study's).
    """
    if name not in STUDIES:
        raise ValueError(f"unknown noise study {name!r}; known: {', '.join(STUDIES)}")
    study = STUDIES[name]
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    enable_jax_x64()  # float64 and the persistent compilation cache
    trials = int(eval_trials or (10 if quick else 100))
    grid = tuple(float(v) for v in grid) if grid else (study.quick_grid if quick else study.grid)
    sigmas = (QUICK_SIGMA_PI if quick else SIGMA_PI) if study.all_controllers else (BASE_SIGMA,)
    if sigma_pi:
        sigmas = tuple(float(v) for v in sigma_pi)
    if BASE_SIGMA not in sigmas:
        raise ValueError(f"{name}: the controllers must include sigma_pi = {BASE_SIGMA:g} (the reference)")
    seeds = tuple(seeds)
    import_legacy_cache(out / f"{name}.cache.json", out, NAMESPACE)
    ctrl = controller_tasks(sigmas, seeds, quick=quick, scenario=scenario, overrides=overrides)
    tasks: list[Task] = list(ctrl.values())
    ref_keys, keys = {}, {}
    for s in sigmas:
        scn = learning_scenario(s, quick=quick, scenario=scenario, overrides=overrides)
        for seed in seeds:
            tag = ctrl[(s, seed)].key
            if s == BASE_SIGMA:  # the "control" experiment: fresh trials at the learning noise
                key = ref_keys[seed] = f"{NAMESPACE}{tag}/reference/n{trials}/s{REFERENCE_SEED + seed}"
                tasks.append(Task(key, evaluate_learned, (tag, s, trials, REFERENCE_SEED + seed, scn, True),
                                  deps={"controller": tag}, label=f"{tag} reference trials"))
            for v in grid:
                layer, sigma = study.noise(v)
                key = keys[(s, seed, v)] = (f"{NAMESPACE}{tag}/{study.kind}/{study.param or 'sigma'}={v:g}"
                                            f"/sigma{sigma:g}/n{trials}/s{EVAL_SEED + seed}")
                tasks.append(Task(key, evaluate_learned, (tag, sigma, trials, EVAL_SEED + seed,
                                                          scenario_with(scn, layer), True),
                                  deps={"controller": tag}, label=f"{tag} {study.param or 'sigma'} = {v:g}"))
    res = run_tasks(tasks, out, executor, progress=progress)
    learned = {k: learned_of(res, t) for k, t in ctrl.items()}
    per: dict[tuple[float, float], list[dict[str, Any]]] = {}
    refs = [res[ref_keys[seed]] for seed in seeds]
    rows = []
    for s in sigmas:
        for seed in seeds:
            for v in grid:
                r = res[keys[(s, seed, v)]]
                per.setdefault((s, v), []).append(r)
                rows.append((name, s, v, seed, r["mean"], r["sem"], r["solved_fraction"], trials))
    results = []
    for s in sigmas:
        for v in grid:
            pooled = _pool(per[(s, v)])
            pooled.update(_pool(per[(s, v)], "rms_measurement"))
            results.append({"sigma_pi": s, "setting": v, **pooled, "across_seeds": seed_summary(per[(s, v)]),
                            "per_seed": [{"seed": seed, "mean": u["mean"], "solved_fraction": u["solved_fraction"],
                                          "costs": u["costs"]} for seed, u in zip(seeds, per[(s, v)])]})
            m = results[-1]
            progress(f"[{name}] sigma_pi {s:g}: {study.param or 'sigma'} = {v:g}: mean cost {m['mean']:.3f}"
                     f"{_ci_text(m['across_seeds'])}, solved {100 * m['solved_fraction']:.0f} %")
    main = [r for r in results if r["sigma_pi"] == BASE_SIGMA]
    scn0 = learning_scenario(BASE_SIGMA, quick=quick, scenario=scenario, overrides=overrides)
    summary = summary_header(name, quick, seeds, scn0, res, start, {
        "study": asdict(study), "grid": list(grid), "sigma_pi": list(sigmas), "eval_trials": trials,
        "learning_iterations": scn0.learning.max_trials, "eval_seed": EVAL_SEED, "reference_seed": REFERENCE_SEED,
        "overrides": dict(overrides or {}), "quick_learning": QUICK_LEARNING if quick else None})
    summary.update(
        policies_learned=sum(lp.fresh for lp in learned.values()),
        controllers=[{"sigma_pi": s, "tags": [learned[(s, seed)].tag for seed in seeds],
                      "learning_costs": {str(seed): [r["total_cost"] for r in learned[(s, seed)].records]
                                         for seed in seeds}} for s in sigmas],
        state_names=list(scn0.plant.state_names), dt=scn0.dt,
        predicted_mean=[learned[(BASE_SIGMA, seed)].predicted.tolist() for seed in seeds],
        reference={"sigma_pi": BASE_SIGMA, **_pool(refs), **_pool(refs, "rms_measurement"),
                   "across_seeds": seed_summary(refs),
                   "per_seed": [{"seed": seed, "mean": u["mean"], "solved_fraction": u["solved_fraction"]}
                                for seed, u in zip(seeds, refs)]},
        results=results, trend=trend(grid, [r["mean"] for r in main], [r["sem"] for r in main]))
    write_json(out / f"{name}.json", summary)
    write_csv(out / f"{name}.csv", ("study", "sigma_pi", "setting", "seed", "mean_cost", "sem", "solved_fraction",
                                    "trials"), rows)
    _plot_cost(study, summary, out / f"{name}.png")
    _plot_rms(study, summary, out / f"{name}_rms.png")
    return summary


def _ci_text(a: dict[str, Any]) -> str:
    return f" (seeds: {a['mean']:.3f} ± {a['ci95']:.3f}, 95 %, n = {a['n']})" if a.get("ci95") is not None else ""


STYLES = {0.01: ("tab:blue", "-"), 0.04: ("tab:green", "-."), 0.06: ("tab:red", ":")}


def _noise_samples(study: NoiseStudy, value: float, n: int = 100_000) -> np.ndarray:
    from ros2_pilco.core.sim.noise import make_noise

    layer, sigma = study.noise(value)
    return make_noise(study.kind, sigma, **layer["noise.params"]).sample(np.random.default_rng(0), n)


def _plot_cost(study: NoiseStudy, summary: dict[str, Any], path: Path) -> None:
    """(a) the noise distribution at three settings, (b) mean total cost per setting and controller."""
    from ros2_pilco.plots import plt, save

    grid = summary["parameters"]["grid"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8))
    picks = sorted({grid[0], grid[len(grid) // 2], grid[-1]})
    lim = 5 * max(BASE_SIGMA, max(grid) if study.param is None else BASE_SIGMA)
    if study.kind == "salt_pepper":
        lim = 1.2 * max(grid)
    for v in picks:
        eps = _noise_samples(study, v)
        h, edges = np.histogram(eps, bins=121, range=(-lim, lim))
        a1.stairs(h / (eps.size * (edges[1] - edges[0])), edges, label=f"{study.param or 'σ'} = {v:g}")
    a1.set_xlabel("ε (samples beyond the axis not shown)")
    a1.set_ylabel("density")
    a1.set_yscale("log" if study.kind == "salt_pepper" else "linear")
    a1.legend(frameon=False, fontsize=8)
    a1.set_title("(a) measurement-noise distribution")
    bars = ""
    for s in summary["parameters"]["sigma_pi"]:
        rs = [r for r in summary["results"] if r["sigma_pi"] == s]
        colour, ls = STYLES.get(s, ("k", "--"))
        xs = [r["setting"] for r in rs]
        err, bars = error_bars(rs)
        a2.errorbar(xs, [r["mean"] for r in rs], yerr=err, color=colour, ls=ls, marker="o", ms=3, capsize=2,
                    label=f"σ_ε,π = {s:g}")
        if len(summary["seeds"]) > 1:  # each seed's controller, thin: the spread between seeds
            for i in range(len(summary["seeds"])):
                a2.plot(xs, [r["per_seed"][i]["mean"] for r in rs], color=colour, ls=ls, lw=0.8, alpha=0.5)
    ref = summary["reference"]
    a2.axhline(ref["mean"], color="k", lw=0.8, label=f"reference N(0, {BASE_SIGMA:g}²): {ref['mean']:.2f}")
    a2.set_xlabel(study.label)
    a2.set_ylabel(f"mean total cost ({summary['parameters']['eval_trials']} trials per seed)")
    a2.legend(frameon=False, fontsize=8, title=bars, title_fontsize=7)
    a2.set_title(f"(b) {summary['scenario']}, cf. {study.figure}")
    save(fig, path)


def _plot_rms(study: NoiseStudy, summary: dict[str, Any], path: Path) -> None:
    """Per-state RMS of true state − predicted mean over time, σ_ε,π = 0.01 controller."""
    from ros2_pilco.plots import plt, save

    rs = [r for r in summary["results"] if r["sigma_pi"] == BASE_SIGMA]
    grid = [r["setting"] for r in rs]
    wanted = [v for v in study.rms_settings if v in grid] or grid[:: max(1, len(grid) // 4)][:4]
    names = summary["state_names"]
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), squeeze=False)
    ref = np.asarray(summary["reference"]["rms_vs_prediction"])
    t = summary["dt"] * np.arange(ref.shape[0])
    for i, (ax, name) in enumerate(zip(axes[0], names)):
        ax.plot(t, ref[:, i], "k-", lw=1.5, label="reference")
        for v in wanted:
            r = next(r for r in rs if r["setting"] == v)
            ax.plot(t, np.asarray(r["rms_vs_prediction"])[:, i], ":", label=f"{study.param or 'σ'} = {v:g}")
        ax.set_title(name)
        ax.set_xlabel("time [s]")
    axes[0, 0].set_ylabel("RMS error vs predicted mean")
    axes[0, -1].legend(frameon=False, fontsize=7)
    fig.suptitle(f"{summary['experiment']}: RMS error over {summary['parameters']['eval_trials']} trials, "
                 f"σ_ε,π = {BASE_SIGMA:g} controller (cf. {study.figure})")
    save(fig, path)

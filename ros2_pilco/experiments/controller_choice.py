"""`ros2-pilco experiment controller-choice` (Chapter 4, Figs. 4-2..4-4): RBF vs GP controller.

For each case (system, number of basis functions, trial length, random initial trials)
and each controller type, Algorithm 3.1 is run per seed; the study reports the total
cost of every trial (Fig. 4-2 top), and the state trajectory and control input of the
best policy trial (lowest total cost, Figs. 4-2..4-4 middle and bottom). Each learning
run is one unit (:mod:`ros2_pilco.experiments.executor`), so an interrupted study resumes at
the next run and several workers learn at once; with several seeds the best costs also get
the mean and 95 % interval across seeds.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ros2_pilco.core.backend import enable_jax_x64
from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.experiments.common import (
    QUICK_LEARNING,
    Progress,
    digest,
    hashed_settings,
    learn,
    scenario_with,
    seed_summary,
    summary_header,
    write_csv,
    write_json,
)
from ros2_pilco.experiments.cost_bound import open_loop_optimum
from ros2_pilco.experiments.executor import Task, import_legacy_cache, run_tasks

NAME = "controller-choice"
CONTROLLERS = ("rbf", "gp")


@dataclass(frozen=True)
class Case:
    """One panel pair of Chapter 4: system, basis functions, H steps, random initial trials."""

    name: str
    scenario: str
    num_basis: int
    horizon: int
    initial_random_trials: int
    figure: str

    def overrides(self) -> dict[str, Any]:
        return {"controller.num_basis": self.num_basis, "horizon": self.horizon,
                "learning.initial_random_trials": self.initial_random_trials}


# Section 4-3: 5 basis / 4 s / 1 random trial; cart-pole 10 and 50 basis / 2.5 s / 2 random trials
CASES = (Case("second_order-5", "second_order", 5, 40, 1, "Fig. 4-2"),
         Case("cartpole-10", "cartpole", 10, 25, 2, "Fig. 4-3"),
         Case("cartpole-50", "cartpole", 50, 25, 2, "Fig. 4-4"))
LEARNING_TRIALS = {"second_order": 10, "cartpole": 10}  # policy iterations per run (full mode)


def select_cases(quick: bool, scenario: str | None) -> tuple[Case, ...]:
    """Quick: the second-order case only (unless a scenario is named); else every case."""
    if scenario is not None:
        cases = tuple(c for c in CASES if c.scenario == scenario)
        if not cases:
            raise ValueError(f"{NAME}: no case uses scenario {scenario!r}; cases: "
                             f"{', '.join(sorted({c.scenario for c in CASES}))}")
        return cases
    return CASES[:1] if quick else CASES


def _run_one(case: Case, controller: str, seed: int, quick: bool, overrides: dict[str, Any],
             progress: Progress) -> dict[str, Any]:
    base = load_scenario(case.scenario)
    scn = scenario_with(base, {"controller.type": controller, "learning.max_trials": LEARNING_TRIALS[case.scenario]},
                        case.overrides(), QUICK_LEARNING if quick else {}, overrides)
    tag = f"{case.name}/{controller}/seed{seed}"
    progress(f"[{tag}] learning {scn.learning.max_trials} iterations, H = {scn.horizon}")
    _, records, trajs = learn(scn, seed, lambda s: progress(f"[{tag}] {s}"))
    pol = [r for r in records if r["kind"] == "policy"]
    best = min(pol, key=lambda r: r["total_cost"])
    t = trajs[best["trial"]]
    progress(f"[{tag}] best trial {best['trial']}: total cost {best['total_cost']:.3f}")
    return {"case": case.name, "controller": controller, "seed": seed,
            "settings_digest": digest(hashed_settings(scn, ())),
            "state_names": list(scn.plant.state_names), "dt": scn.dt, "horizon": scn.horizon,
            "costs": [r["total_cost"] for r in records], "kinds": [r["kind"] for r in records],
            "solved": [bool(r["solved"]) for r in records], "predicted": [r.get("predicted_cost") for r in records],
            "best_trial": best["trial"], "best_cost": best["total_cost"],
            "best": {k: np.asarray(t[k]).tolist() for k in ("times", "states_true", "observations", "actions")}}


def _bounds(cases: Sequence[Case], quick: bool, overrides: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Per linear-plant case: the open-loop optimum of the total cost from x_0 = mu_0 under the
    case's cost and under the same cost on the position states only (velocity weights 0)."""
    out = {}
    for c in cases:
        scn = scenario_with(load_scenario(c.scenario), c.overrides(), QUICK_LEARNING if quick else {}, overrides)
        full = open_loop_optimum(scn)
        if full is None or scn.cost.weights is None:  # non-linear plant
            continue
        positions = [scn.plant.state_names.index(j.position) for j in scn.plant.joints]
        position_only = [w if i in positions else 0.0 for i, w in enumerate(scn.cost.weights)]
        pos = open_loop_optimum(scn.with_overrides({"cost.weights": position_only}))
        out[c.name] = {"cost": full[0], "position_cost": pos[0] if pos is not None else float("nan")}
    return out


def run(out: Path, *, quick: bool = False, seeds: Sequence[int] = (0,), scenario: str | None = None,
        overrides: dict[str, Any] | None = None, executor: Any = None, progress: Progress = print,
        **_: Any) -> dict[str, Any]:
    """Run (or resume) the study; writes controller-choice.{json,csv} and one PNG per case."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    enable_jax_x64()  # float64 and the persistent compilation cache
    overrides = dict(overrides or {})
    cases = select_cases(quick, scenario)
    seeds = tuple(seeds)
    import_legacy_cache(out / f"{NAME}.cache.json", out, f"{NAME}/")
    keys, tasks = {}, []
    for case in cases:
        for controller in CONTROLLERS:
            for seed in seeds:
                key = keys[(case.name, controller, seed)] = (f"{NAME}/{case.name}/{controller}/{seed}/"
                                                             f"{digest([quick, overrides])}")
                tasks.append(Task(key, _run_one, (case, controller, seed, quick, overrides), progress=True,
                                  label=f"{case.name} {controller} seed {seed}"))
    # the open-loop optima take ~8 s: one unit, so a resumed or re-summarised study skips them
    bounds_key = f"{NAME}/open-loop-optimum/{digest([[c.name for c in cases], quick, overrides])}"
    tasks.append(Task(bounds_key, _bounds, (cases, quick, overrides), label="open-loop optima"))
    res = run_tasks(tasks, out, executor, progress=progress)
    runs = [res[keys[(c.name, k, seed)]] for c in cases for k in CONTROLLERS for seed in seeds]
    best = {c.name: {k: float(np.mean([r["best_cost"] for r in runs if r["case"] == c.name and r["controller"] == k]))
                     for k in CONTROLLERS} for c in cases}
    across = {c.name: {k: {**seed_summary([{"mean": r["best_cost"], "solved_fraction": float(any(
        s for s, kind in zip(r["solved"], r["kinds"]) if kind == "policy"))} for r in runs
        if r["case"] == c.name and r["controller"] == k]),
        "per_seed": [r["best_cost"] for r in runs if r["case"] == c.name and r["controller"] == k]}
        for k in CONTROLLERS} for c in cases}
    for c in cases:
        progress(f"{c.name}: best total cost (mean over seeds) RBF {best[c.name]['rbf']:.3f}, "
                 f"GP {best[c.name]['gp']:.3f}")
    bounds = res[bounds_key]
    for name, b in bounds.items():
        progress(f"{name}: open-loop optimum from x0 = mu0: {b['cost']:.3f} (cost on positions only: "
                 f"{b['position_cost']:.3f})")
    scn0 = load_scenario(cases[0].scenario)
    summary = summary_header(NAME, quick, seeds, scn0, res, start, {
        "cases": [asdict(c) for c in cases], "controllers": list(CONTROLLERS),
        "quick_learning": QUICK_LEARNING if quick else None, "overrides": overrides,
        "learning_trials": {c.name: next(r for r in runs if r["case"] == c.name)["kinds"].count("policy")
                            for c in cases}})
    summary.update(best_costs=best, best_costs_across_seeds=across, runs=runs, open_loop_optimum=bounds)
    write_json(out / f"{NAME}.json", summary)
    write_csv(out / f"{NAME}.csv", ("case", "controller", "seed", "trial", "kind", "total_cost", "solved"),
              ((r["case"], r["controller"], r["seed"], i, k, c, int(s))
               for r in runs for i, (k, c, s) in enumerate(zip(r["kinds"], r["costs"], r["solved"]))))
    for c in cases:
        _plot(c, [r for r in runs if r["case"] == c.name and r["seed"] == seeds[0]], out / f"{NAME}_{c.name}.png",
              [r for r in runs if r["case"] == c.name])
    return summary


def _plot(case: Case, runs: list[dict[str, Any]], path: Path, all_seeds: list[dict[str, Any]] | None = None) -> None:
    """Figs. 4-2..4-4: per controller (columns) cost per trial (bars: the first seed; lines:
    every seed, the spread between seeds), best-trial states, control."""
    from ros2_pilco.plots import plt, save

    fig, axes = plt.subplots(3, len(runs), figsize=(5 * len(runs), 7.5), squeeze=False)
    for j, r in enumerate(runs):
        a_cost, a_x, a_u = axes[:, j]
        colours = ["0.6" if k != "policy" else ("tab:green" if s else "tab:blue")
                   for k, s in zip(r["kinds"], r["solved"])]
        a_cost.bar(range(len(r["costs"])), r["costs"], color=colours)
        a_cost.bar([r["best_trial"]], [r["best_cost"]], color="none", edgecolor="k", lw=1.5)
        others = [o for o in (all_seeds or []) if o["controller"] == r["controller"]]
        if len(others) > 1:
            for o in others:
                a_cost.plot(range(len(o["costs"])), o["costs"], "k-", lw=0.6, alpha=0.4)
            a_cost.plot([], [], "k-", lw=0.6, alpha=0.4, label=f"{len(others)} seeds")
            a_cost.legend(frameon=False, fontsize=7)
        a_cost.set_title(f"{r['controller'].upper()} controller: best trial {r['best_trial']}, "
                         f"cost {r['best_cost']:.2f}")
        a_cost.set_xticks(range(len(r["costs"])))
        a_cost.set_xlabel("trial (grey: random)")
        a_cost.set_ylabel("total cost")
        b = r["best"]
        t = np.asarray(b["times"]) - b["times"][0]
        for i, name in enumerate(r["state_names"]):
            a_x.plot(t, np.asarray(b["states_true"])[:, i], label=name)
        a_x.legend(frameon=False, fontsize=8, ncol=len(r["state_names"]))
        a_x.set_ylabel("state (best trial)")
        a_u.step(t[:-1], np.asarray(b["actions"])[:, 0], where="post")
        a_u.set_ylabel("u")
        a_u.set_xlabel("time [s]")
    fig.suptitle(f"Controller choice, {case.name} ({case.num_basis} basis functions, H = {case.horizon}; "
                 f"cf. {case.figure}); bars and trajectories: seed {runs[0]['seed']}"
                 + (f", lines: each of {len(all_seeds) // 2} seeds" if all_seeds and len(all_seeds) > 2 else ""))
    save(fig, path)

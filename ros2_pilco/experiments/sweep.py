"""`ros2-pilco sweep SCENARIO --set key=v1,v2,... --seeds ...`: learning over a grid of settings.

Every combination of the ``--set`` values (their Cartesian product) is learned with every
seed, as ``ros2-pilco learn`` would (Algorithm 3.1, seeded from the seed alone); each
(settings, seed) is one unit of :mod:`ros2_pilco.experiments.executor`, so the grid runs on
any executor, resumes after an interruption and shares ``--out`` between drivers. Per grid
point the sweep reports how many seeds solved the task, the interaction time to the first
solved trial (system time, random trials included) and the best policy trial's cost, with
95 % t-intervals across seeds, in ``sweep.{json,csv}`` and ``sweep.png``.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any, Sequence

from ros2_pilco.core.config.scenario import Scenario, load_scenario
from ros2_pilco.core.config.strict import parse_cli
from ros2_pilco.experiments.common import Progress, digest, hashed_settings, summary_header, write_csv, write_json
from ros2_pilco.experiments.executor import Task, ci95, run_tasks

NAME = "sweep"


def split_values(text: str) -> list[str]:
    """``v1,v2,...`` split at the commas outside brackets (``[1, 0],[0, 1]`` is two values)."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    out.append(cur.strip())
    if any(v == "" for v in out) or depth != 0:
        raise ValueError(f"--set values must be v1,v2,... (brackets balanced, none empty), got {text!r}")
    return out


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["key=v1,v2", ...]`` -> {key: [parsed values]} (in the order given)."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set wants KEY=V1,V2,..., got {item!r}")
        if key.strip() in grid:
            raise ValueError(f"--set {key.strip()} given twice")
        grid[key.strip()] = [parse_cli(v) for v in split_values(values)]
    if not grid:
        raise ValueError("a sweep needs at least one --set KEY=V1,V2,...")
    return grid


def points(grid: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """Every combination of the grid's values, the first key varying slowest."""
    keys = list(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def learning_run(scn: Scenario, seed: int, trials: int | None, progress: Progress = print) -> dict[str, Any]:
    """One ``ros2-pilco learn`` run in memory; the sweep's unit of work."""
    from ros2_pilco.core.learning.offline import run_learning

    s = run_learning(scn, seed=seed, trials=trials, out=None, progress=progress)
    return {"seed": seed, "costs": s["costs"], "kinds": [r["kind"] for r in s["trials"]],
            "solved": s["solved"], "first_solved_trial": s["first_solved_trial"],
            "interaction_seconds_to_solve": s["interaction_seconds_to_solve"], "best_cost": s["best_cost"],
            "wall_seconds": s["wall_seconds"]}


def _label(point: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in point.items())


def run(scenario: str, out: Path, grid: dict[str, list[Any]], *, seeds: Sequence[int] = (0,),
        trials: int | None = None, fixed: dict[str, Any] | None = None, executor: Any = None,
        progress: Progress = print) -> dict[str, Any]:
    """Run (or resume) the sweep; writes sweep.{json,csv} and sweep.png into ``out``."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    base = load_scenario(scenario)
    if fixed:
        base = base.with_overrides(fixed)
    seeds = tuple(seeds)
    grid_points = points(grid)
    scns = [base.with_overrides(p) for p in grid_points]  # every point validated before any work
    tasks, keys = [], {}
    for i, (p, scn) in enumerate(zip(grid_points, scns)):
        settings = hashed_settings(scn)
        for seed in seeds:
            key = keys[(i, seed)] = f"{NAME}/{scn.name}/{digest([settings, seed, trials])}/seed{seed}"
            tasks.append(Task(key, learning_run, (scn, seed, trials), progress=True, label=f"{_label(p)}, seed {seed}"))
    res = run_tasks(tasks, out, executor, progress=progress)
    rows, table = [], []
    for i, p in enumerate(grid_points):
        runs = [res[keys[(i, seed)]] for seed in seeds]
        solved = [r for r in runs if r["solved"]]
        t = ci95([r["interaction_seconds_to_solve"] for r in solved])
        b = ci95([r["best_cost"] for r in runs])
        sr = ci95([float(r["solved"]) for r in runs])
        table.append({"point": p, "seeds": len(runs), "solved": len(solved), "success_rate": sr["mean"],
                      "success_rate_ci95": sr["ci95"], "interaction_seconds_to_solve": t["mean"],
                      "interaction_seconds_to_solve_ci95": t["ci95"], "best_cost": b["mean"],
                      "best_cost_ci95": b["ci95"],
                      "per_seed": runs})
        rows += [(*[p[k] for k in grid], r["seed"], int(r["solved"]), r["first_solved_trial"],
                  r["interaction_seconds_to_solve"], r["best_cost"], r["wall_seconds"]) for r in runs]
        progress(f"[{NAME}] {_label(p)}: solved {len(solved)} of {len(runs)} seeds"
                 + (f", interaction time to solve {t['mean']:.1f} s" if t["mean"] is not None else "")
                 + (f", best cost {b['mean']:.3f}" if b["mean"] is not None else ""))
    summary = summary_header(NAME, False, seeds, base, res, start, {
        "grid": {k: list(v) for k, v in grid.items()}, "fixed": dict(fixed or {}), "trials": trials})
    summary.update(points=table)
    write_json(out / f"{NAME}.json", summary)
    write_csv(out / f"{NAME}.csv", (*grid, "seed", "solved", "first_solved_trial", "interaction_seconds_to_solve",
                                    "best_cost", "wall_seconds"), rows)
    _plot(summary, out / f"{NAME}.png")
    return summary


def _plot(summary: dict[str, Any], path: Path) -> None:
    """Success rate and interaction time to solve against the first swept key (one line per
    combination of the others); dots: single seeds, bars: 95 % intervals across seeds."""
    from ros2_pilco.plots import plt, save

    grid = summary["parameters"]["grid"]
    keys = list(grid)
    xkey, rest = keys[0], keys[1:]
    xs = grid[xkey]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)
    pos = {str(v): (v if numeric else i) for i, v in enumerate(xs)}
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 3.8))
    groups: dict[str, list[dict[str, Any]]] = {}
    for p in summary["points"]:
        groups.setdefault(_label({k: p["point"][k] for k in rest}) or "all", []).append(p)
    for name, pts in groups.items():
        x = [pos[str(p["point"][xkey])] for p in pts]
        a1.errorbar(x, [p["success_rate"] for p in pts], yerr=[p["success_rate_ci95"] or 0 for p in pts], marker="o",
                    capsize=2, label=name)
        for ax, k in ((a2, "interaction_seconds_to_solve"), (a3, "best_cost")):
            have = [(xi, p) for xi, p in zip(x, pts) if p[k] is not None]
            line = ax.errorbar([xi for xi, _ in have], [p[k] for _, p in have],
                               yerr=[p[k + "_ci95"] or 0 for _, p in have], marker="o", capsize=2, label=name)
            for xi, p in zip(x, pts):
                vals = [r[k] for r in p["per_seed"] if r[k] is not None]
                ax.plot([xi] * len(vals), vals, ".", color=line[0].get_color(), alpha=0.4, ms=4)
    for ax, ylabel in ((a1, "success rate (fraction of seeds)"), (a2, "interaction time to solve [s]"),
                       (a3, "best policy-trial cost")):
        ax.set_xlabel(xkey)
        ax.set_ylabel(ylabel)
        if not numeric:
            ax.set_xticks(range(len(xs)), [str(v) for v in xs])
    a1.set_ylim(-0.05, 1.05)
    if len(groups) > 1:
        a1.legend(frameon=False, fontsize=7)
    fig.suptitle(f"sweep of {summary['scenario']} over {', '.join(keys)}, {len(summary['seeds'])} seeds "
                 "(bars: 95 % interval across seeds; dots: single seeds)")
    save(fig, path)

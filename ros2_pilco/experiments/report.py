"""`ros2-pilco report <dir>...`: one Markdown + HTML report of finished experiments.

Collects every experiment summary (``<name>.json`` with an ``experiment`` key) and
every PNG in the given directories, tabulates our numbers beside the thesis's
(:data:`THESIS`, the only place the thesis's reference values live) and lists the
settings each study ran with. A study run over several seeds learns one controller per
seed; each quantity is then computed per seed and shown as the mean with a 95 %
t-interval across the seeds (the spread between learned controllers, not between the
trials of one), with the per-seed values beside it. The report is built as a list of blocks rendered twice,
to Markdown and to a self-contained HTML page (figures linked by relative path).
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

# Thesis reference values: experiment -> quantity -> value (number, or the thesis's statement).
THESIS: dict[str, dict[str, Any]] = {
    "controller-choice": {  # Section 4-3, Figs. 4-2..4-4: lowest total cost of any trial
        "best total cost, second order, 5 basis, RBF": 3.43,
        "best total cost, second order, 5 basis, GP": 3.28,
        "best total cost, cart-pole, 10 basis, RBF": 6.52,
        "best total cost, cart-pole, 10 basis, GP": 6.65,
        "best total cost, cart-pole, 50 basis, RBF": "no solution found",
        "best total cost, cart-pole, 50 basis, GP": "solved (local minimum: one extra swing)",
        "cart-pole, 10 basis, RBF: seeds with a solved policy trial": "solved",
        "cart-pole, 10 basis, GP: seeds with a solved policy trial": "solved",
        "cart-pole, 50 basis, RBF: seeds with a solved policy trial": "not solved",
        "cart-pole, 50 basis, GP: seeds with a solved policy trial": "solved",
        "second order: lowest total cost any input reaches from x0 = mu0 (open loop)": "not given",
        "... the same with the cost on the position only": "not given",
    },
    "noise-variance": {  # Section 6-1 / 6-1-1, Fig. 6-2b (cart-pole, 100 trials of 4 s)
        "reference trials at N(0, 0.01²), σ_ε,π = 0.01 controller": 6.92,
        "reference trials: fraction solved": "not given",
        "σ_ε,π = 0.01 controller at σ = 0.01": 7.44,
        "σ_ε,π = 0.01 controller at σ = 0.02": "not given (ratio below)",
        "σ_ε,π = 0.04 controller at σ = 0.01": 7.42,
        "cost(σ = 0.02) / cost(σ = 0.01), σ_ε,π = 0.01 controller": 1.21,
        "cost(σ = 0.03) / cost(σ = 0.01), σ_ε,π = 0.01 controller": 2.21,
        "best controller at the largest σ": "σ_ε,π = 0.06",
    },
    "noise-skewness": {  # Section 6-1-2, Fig. 6-4b
        "range of mean total cost over α": "6.7 – 8.5",
        "trend of mean total cost with α": "none",
    },
    "noise-kurtosis": {  # Section 6-1-3, Fig. 6-6b
        "lowest mean total cost (at ν)": "7.01 (ν = 6.2)",
        "range of mean total cost for ν ≥ 3": "7 – 9",
    },
    "noise-extremes": {  # Section 6-1-4, Fig. 6-8b
        "best controller on average over a": "σ_ε,π = 0.01",
        "σ_ε,π = 0.01 controller, range over a": "low for all a",
    },
    "apilco-vs-pilco": {  # Sections 7-1 and 7-3, Figs. 7-6, 7-7
        "PILCO (σ_ε,π = 0.01) at σ = 0.04": "higher than A-PILCO",
        "A-PILCO at σ = 0.04": "lower than PILCO",
        "A-PILCO − PILCO at σ = 0.04": "< 0",
        "PILCO (σ_ε,π = 0.01) at σ = 0.08": "higher than A-PILCO",
        "A-PILCO at σ = 0.08": "lower than PILCO",
        "A-PILCO − PILCO at σ = 0.08": "< 0",
        "fraction of σ > 0.01 where A-PILCO beats PILCO": 1.0,
        "variance-trial σ̂ at true σ = 0.02": 0.0203,
        **{f"Fig. 7-7 best policy cost, {w} warm-start trial{'s' if w != 1 else ''}": "the same for 0, 1 and 2"
           for w in (0, 1, 2)},
        "Fig. 7-7 best policy cost, 2 minus 0 warm-start trials": "≈ 0 (the same value)",
        **{f"Fig. 7-7 mean cost of the policy trials, {w} warm-start trial{'s' if w != 1 else ''}":
           "lower with warm starts (fewer iterations to a good solution)" for w in (0, 1, 2)},
        "Fig. 7-7 mean cost of the policy trials, 2 minus 0 warm-start trials": "< 0",
    },
    "gp-training-scaling": {  # Section 5-1-1 / 8-1-2
        "largest multi-process time reduction [%]": "up to 40",
    },
}


# ------------------------------------------------------------------ our numbers
def _cost(s: dict, sigma_pi: float, setting: float) -> float | None:
    return next((r["mean"] for r in s.get("results", []) if np.isclose(r["sigma_pi"], sigma_pi)
                 and np.isclose(r["setting"], setting)), None)


def _ratio(s: dict, setting: float) -> float | None:
    a, b = _cost(s, 0.01, setting), _cost(s, 0.01, 0.01)
    return a / b if a is not None and b else None


def _main(s: dict) -> list[dict]:
    return [r for r in s.get("results", []) if np.isclose(r["sigma_pi"], 0.01)]


def _controllers(s: dict) -> int:
    return len({r["sigma_pi"] for r in s.get("results", [])})


def _best_at_largest(s: dict) -> str | None:
    rs = s.get("results", [])
    if _controllers(s) < 2:  # a choice needs two controllers
        return None
    top = max(r["setting"] for r in rs)
    best = min((r for r in rs if r["setting"] == top), key=lambda r: r["mean"])
    return f"σ_ε,π = {best['sigma_pi']:g}"


def _best_on_average(s: dict) -> str | None:
    if _controllers(s) < 2:
        return None
    by: dict[float, list[float]] = {}
    for r in s.get("results", []):
        by.setdefault(r["sigma_pi"], []).append(r["mean"])
    return f"σ_ε,π = {min(by, key=lambda k: np.mean(by[k])):g}" if by else None


def _span(rs: list[dict]) -> str | None:
    return f"{min(r['mean'] for r in rs):.2f} – {max(r['mean'] for r in rs):.2f}" if rs else None


def _choice(case: str, ctrl: str) -> Callable[[dict], Any]:
    return lambda s: s.get("best_costs", {}).get(case, {}).get(ctrl)


def _solved(case: str, ctrl: str) -> Callable[[dict], Any]:
    """Solved in any policy trial: 1/0 per seed (the across-seed mean is the fraction of seeds)."""
    def f(s: dict) -> float | None:
        runs = [r for r in s.get("runs", []) if r.get("case") == case and r.get("controller") == ctrl]
        if not runs:
            return None
        return float(np.mean([any(v for v, k in zip(r["solved"], r["kinds"]) if k == "policy") for r in runs]))
    return f


def _fig76(s: dict, sigma: float, key: str) -> float | None:
    r = next((r for r in s.get("fig7_6", []) if np.isclose(r["sigma"], sigma)), None)
    return r[key]["mean"] if r and r.get(key) else None


def _fig76_gap(s: dict, sigma: float) -> float | None:
    a, p = _fig76(s, sigma, "apilco"), _fig76(s, sigma, "pilco")
    return a - p if a is not None and p is not None else None


def _sigma_hat(s: dict, sigma: float) -> float | None:
    """σ̂ of the variance trial at σ: the trial alone (every σ), else the relearning session's."""
    r = next((r for r in s.get("fig7_6", []) if np.isclose(r["sigma"], sigma)), {})
    return r.get("variance_trial_sigma_hat", r.get("sigma_hat"))


def _fig77(s: dict, warm: int, key: str) -> float | None:
    return next((r.get(key) for r in s.get("fig7_7", []) if r["warm_start"] == warm), None)


def _fig77_gap(s: dict, a: int, b: int, key: str) -> float | None:
    x, y = _fig77(s, a, key), _fig77(s, b, key)
    return x - y if x is not None and y is not None else None


def _trend_text(t: dict | None) -> str | None:
    return f"slope {t['slope']:.3g} ± {t['slope_se']:.2g} per unit (z = {t['z']:.2f})" if t else None


def _kurtosis_best(s: dict) -> str | None:
    rs = _main(s)
    if not rs:
        return None
    b = min(rs, key=lambda r: r["mean"])
    return f"{b['mean']:.2f} (ν = {b['setting']:g})"


OURS: dict[str, dict[str, Callable[[dict], Any]]] = {
    "controller-choice": {f"best total cost, {label}, {n} basis, {c.upper()}": _choice(case, c)
                          for case, label, n in (("second_order-5", "second order", 5),
                                                 ("cartpole-10", "cart-pole", 10), ("cartpole-50", "cart-pole", 50))
                          for c in ("rbf", "gp")}
    | {"second order: lowest total cost any input reaches from x0 = mu0 (open loop)":
       lambda s: s.get("open_loop_optimum", {}).get("second_order-5", {}).get("cost"),
       "... the same with the cost on the position only":
       lambda s: s.get("open_loop_optimum", {}).get("second_order-5", {}).get("position_cost")}
    | {f"cart-pole, {n} basis, {c.upper()}: seeds with a solved policy trial": _solved(case, c)
       for case, n in (("cartpole-10", 10), ("cartpole-50", 50)) for c in ("rbf", "gp")},
    "noise-variance": {
        "reference trials at N(0, 0.01²), σ_ε,π = 0.01 controller": lambda s: s.get("reference", {}).get("mean"),
        "reference trials: fraction solved": lambda s: s.get("reference", {}).get("solved_fraction"),
        "σ_ε,π = 0.01 controller at σ = 0.01": lambda s: _cost(s, 0.01, 0.01),
        "σ_ε,π = 0.01 controller at σ = 0.02": lambda s: _cost(s, 0.01, 0.02),
        "σ_ε,π = 0.04 controller at σ = 0.01": lambda s: _cost(s, 0.04, 0.01),
        "cost(σ = 0.02) / cost(σ = 0.01), σ_ε,π = 0.01 controller": lambda s: _ratio(s, 0.02),
        "cost(σ = 0.03) / cost(σ = 0.01), σ_ε,π = 0.01 controller": lambda s: _ratio(s, 0.03),
        "best controller at the largest σ": _best_at_largest,
    },
    "noise-skewness": {
        "range of mean total cost over α": lambda s: _span(_main(s)),
        "trend of mean total cost with α": lambda s: _trend_text(s.get("trend")),
    },
    "noise-kurtosis": {
        "lowest mean total cost (at ν)": _kurtosis_best,
        "range of mean total cost for ν ≥ 3": lambda s: _span([r for r in _main(s) if r["setting"] >= 3]),
    },
    "noise-extremes": {
        "best controller on average over a": _best_on_average,
        "σ_ε,π = 0.01 controller, range over a": lambda s: _span(_main(s)),
    },
    "apilco-vs-pilco": {
        **{f"{label} at σ = {sigma:g}": (lambda s, k=key, sg=sigma: _fig76(s, sg, k))
           for sigma in (0.04, 0.08) for key, label in (("pilco", "PILCO (σ_ε,π = 0.01)"), ("apilco", "A-PILCO"))},
        **{f"A-PILCO − PILCO at σ = {sigma:g}": (lambda s, sg=sigma: _fig76_gap(s, sg)) for sigma in (0.04, 0.08)},
        "fraction of σ > 0.01 where A-PILCO beats PILCO": lambda s: s.get("apilco_better_fraction"),
        "variance-trial σ̂ at true σ = 0.02": lambda s: _sigma_hat(s, 0.02),
        **{f"Fig. 7-7 best policy cost, {w} warm-start trial{'s' if w != 1 else ''}":
           (lambda s, w=w: _fig77(s, w, "best_policy_cost")) for w in (0, 1, 2)},
        "Fig. 7-7 best policy cost, 2 minus 0 warm-start trials": lambda s: _fig77_gap(s, 2, 0, "best_policy_cost"),
        **{f"Fig. 7-7 mean cost of the policy trials, {w} warm-start trial{'s' if w != 1 else ''}":
           (lambda s, w=w: _fig77(s, w, "mean_policy_cost")) for w in (0, 1, 2)},
        "Fig. 7-7 mean cost of the policy trials, 2 minus 0 warm-start trials":
            lambda s: _fig77_gap(s, 2, 0, "mean_policy_cost"),
    },
    "gp-training-scaling": {
        "largest multi-process time reduction [%]": lambda s: max(
            (r["multiprocess_reduction_pct"] for r in s.get("rows", [])), default=None),
    },
}
FIGURE_PREFIX = {"gp-training-scaling": "gp_scaling"}

REPRODUCE = """\
OUT=runs/thesis SEEDS="1 2 3 4 5"
# Chapter 6 (the four noise studies share the learned sigma_pi controllers in $OUT/policies)
for s in noise-variance noise-skewness noise-kurtosis noise-extremes; do
  ros2-pilco experiment $s --out $OUT --seeds $SEEDS --executor ray
done
# Section 7-3 (reuses the sigma_pi = 0.01 controllers of Chapter 6)
ros2-pilco experiment apilco-vs-pilco --out $OUT --seeds $SEEDS --executor ray
# Chapter 4
ros2-pilco experiment controller-choice --out $OUT --seeds $SEEDS --executor ray
# Chapter 5 (timings: run alone, not through an executor)
ros2-pilco experiment gp-training-scaling --out $OUT
ros2-pilco report $OUT --out $OUT/report.md
"""


# ------------------------------------------------------------------ seeds
def seed_views(s: dict) -> list[dict]:
    """One summary-like view per seed (the quantities of :data:`OURS` computed from it give that
    seed's value), or [] for a one-seed run or a summary without per-seed data."""
    seeds = s.get("seeds") or []
    if len(seeds) < 2:
        return []
    name = s.get("experiment")
    views = []
    for i, seed in enumerate(seeds):
        v = dict(s, seeds=[seed])
        try:
            if name in ("noise-variance", "noise-skewness", "noise-kurtosis", "noise-extremes"):
                v["results"] = [dict(r, mean=r["per_seed"][i]["mean"],
                                     solved_fraction=r["per_seed"][i].get("solved_fraction"))
                                for r in s["results"]]
                ref = s.get("reference", {})
                if ref.get("per_seed"):
                    v["reference"] = dict(ref, **ref["per_seed"][i])
                v.pop("trend", None)
            elif name == "apilco-vs-pilco":
                fig = []
                for r in s["fig7_6"]:
                    r2 = dict(r, pilco=dict(r["pilco"], mean=r["pilco"]["per_seed_mean"][i]))
                    if r.get("apilco"):
                        r2["apilco"] = dict(r["apilco"], mean=r["apilco"]["per_seed_mean"][i])
                        r2["sigma_hat"] = r["sigma_hat_per_seed"][i]
                    if "variance_trial_sigma_hat_per_seed" in r:
                        r2["variance_trial_sigma_hat"] = r["variance_trial_sigma_hat_per_seed"][i]
                    fig.append(r2)
                v["fig7_6"] = fig
                changed = [r for r in fig if r["sigma"] > 0.01 and r.get("apilco")]
                v["apilco_better_fraction"] = (float(np.mean([r["apilco"]["mean"] < r["pilco"]["mean"]
                                                              for r in changed])) if changed else None)
                v["fig7_7"] = [dict(r, best_policy_cost=r["best_policy_cost_per_seed"][i],
                                    mean_policy_cost=r.get("mean_policy_cost_per_seed", [None] * len(seeds))[i])
                               for r in s.get("fig7_7", [])]
            elif name == "controller-choice":
                runs = [r for r in s["runs"] if r["seed"] == seed]
                v["runs"] = runs
                v["best_costs"] = {c: {k: next((r["best_cost"] for r in runs if r["case"] == c
                                                and r["controller"] == k), None) for k in ks}
                                   for c, ks in s["best_costs"].items()}
            else:
                return []
        except (KeyError, IndexError, TypeError):
            return []
        views.append(v)
    return views


def _value(fn: Callable[[dict], Any] | None, s: dict) -> Any:
    try:
        return fn(s) if fn else None
    except (KeyError, TypeError, ValueError, IndexError):
        return None


def per_seed_views(s: dict) -> list[dict] | None:
    """The summary as one view per seed (a one-seed run is its own view), or None when a
    several-seed summary holds no per-seed data to split it by."""
    if len(s.get("seeds") or []) < 2:
        return [s]
    return seed_views(s) or None


def across_seeds(fn: Callable[[dict], Any] | None, s: dict | list[dict]) -> tuple[str, str]:
    """(ours, per-seed values) of one quantity, from a summary or from a list of per-seed views
    (:func:`pool`). A number: the across-seed mean ± 95 % interval. A statement (a range, the
    best setting): from a several-seed summary, the statement about its across-seed mean costs
    with how many seeds alone give the same; from pooled views, the most common answer with
    its count. One seed: its value."""
    from ros2_pilco.experiments.executor import ci95

    views = s if isinstance(s, list) else seed_views(s)
    if len(views) < 2:
        one = views[0] if views else s
        return _fmt(_value(fn, one)), ""
    vals = [_value(fn, v) for v in views]
    nums = [v for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)]
    if nums and len(nums) == len(vals):
        c = ci95(nums)
        return f"{c['mean']:.4g} ± {c['ci95']:.2g} (n = {c['n']})", ", ".join(f"{v:.3g}" for v in nums)
    texts = [str(v) for v in vals if v is not None]
    whole = _value(fn, s) if isinstance(s, dict) else None
    if whole is not None:
        same = texts.count(str(whole))
        alone = f"; {same} of {len(vals)} seeds alone give the same" if same else ""
        return f"{_fmt(whole)} (of the {len(vals)}-seed mean costs{alone})", \
            "; ".join(_fmt(v) for v in vals) if texts else "—"
    if not texts:
        return "—", ""
    top = max(set(texts), key=texts.count)
    return f"{top} ({texts.count(top)} of {len(vals)} seeds)", "; ".join(_fmt(v) for v in vals)


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


# ------------------------------------------------------------------ collection
def find_summaries(d: Path) -> list[tuple[Path, dict]]:
    """(path, summary) of every experiment summary JSON in ``d`` (caches skipped)."""
    out = []
    for p in sorted(d.glob("*.json")):
        if p.name.endswith(".cache.json"):
            continue
        try:
            s = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(s, dict) and isinstance(s.get("experiment"), str):
            out.append((p, s))
    return out


def _same_study(a: Any, b: Any) -> bool:
    """Equal where both record a value: a setting only one of the two records (one that a newer
    release added, with the default that keeps the older behaviour) does not tell them apart."""
    if isinstance(a, dict) and isinstance(b, dict):
        return all(_same_study(a[k], b[k]) for k in a.keys() & b.keys())
    return a == b


POOL_FIELDS = ("experiment", "quick", "scenario", "parameters", "settings")


def pool(found: list[tuple[Path, Path, dict]]) -> list[tuple[list[tuple[Path, dict]], list[dict]]]:
    """Group summaries of one study into runs over more seeds: the same experiment, scenario,
    study parameters and scenario settings (:func:`_same_study`), different seeds. Seeds run in
    separate directories (machines without a shared disk, or a seed added later) then count as
    one run. Returns (members, per-seed views sorted by seed) per group."""
    groups: list[tuple[list[tuple[Path, dict]], list[dict]]] = []
    for d, _, s in found:
        views = per_seed_views(s)
        seeds = set(s.get("seeds") or [])
        home = None
        if views is not None and seeds:
            home = next((g for g in groups if g[1] and all(
                _same_study({k: s.get(k) for k in POOL_FIELDS}, {k: m.get(k) for k in POOL_FIELDS})
                for _, m in g[0]) and not seeds & {x for v in g[1] for x in v.get("seeds") or []}), None)
        if home is None:
            groups.append(([(d, s)], list(views or [])))
        else:
            home[0].append((d, s))
            home[1].extend(views)
            home[1].sort(key=lambda v: v["seeds"][0])
    return groups


def _seed_text(seeds: Any) -> str:
    if not seeds:
        return "—"
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}–{seeds[-1]}"
    return " ".join(str(x) for x in seeds)


def _run_text(d: Path, s: dict) -> str:
    """Where a summary is and what it ran: ``dir (scenario, quick, seeds 1–4)`` (every case's
    scenario for a study of several)."""
    cases = (s.get("parameters") or {}).get("cases") or []
    scenario = " / ".join(dict.fromkeys(c["scenario"] for c in cases if "scenario" in c)) or s.get("scenario")
    run = ", ".join(v for v in (scenario, "quick" if s.get("quick") else None,
                                f"seeds {_seed_text(s.get('seeds'))}") if v)
    return f"{d} ({run})"


def _minutes(sec: Any) -> str:
    return "—" if not sec else (f"{sec / 60:.0f} min" if sec >= 120 else f"{sec:.0f} s")


def _settings_items(s: dict) -> list[str]:
    items = [f"scenario: {s.get('scenario', '—')}", f"quick: {s.get('quick', False)}",
             f"seeds: {s.get('seeds', '—')}"]
    for k, v in (s.get("parameters") or {}).items():
        text = json.dumps(v, ensure_ascii=False)
        items.append(f"{k}: {text if len(text) <= 300 else text[:297] + '...'}")
    for k in ("E", "max_iter", "workers"):
        if k in s:
            items.append(f"{k}: {s[k]}")
    if "cache" in s:
        c = s["cache"]
        items.append(f"units: {c.get('computed')} computed in the last invocation ({c.get('executor', 'local')} "
                     f"executor), {c.get('reused')} read from earlier runs, "
                     f"unit time {_minutes(c.get('unit_seconds'))}")
    return items


def build_blocks(dirs: list[Path], out_dir: Path) -> list[tuple]:
    """The report as blocks: ("h1"|"h2"|"h3"|"p", text), ("ul", items), ("table", head, rows),
    ("img", relpath, caption), ("pre", text: folded settings), ("code", text: shell commands)."""
    found = [(d, p, s) for d in dirs for p, s in find_summaries(d)]
    blocks: list[tuple] = [("h1", "ros2_pilco experiment report"),
                           ("p", "Generated by `ros2-pilco report` from " + ", ".join(str(d) for d in dirs) + ".")]
    rows = []
    for members, views in pool(found):
        s = members[0][1]
        name = s["experiment"]
        run = " + ".join(_run_text(d, m) for d, m in members)
        for q, ref in THESIS.get(name, {}).items():
            ours, per_seed = across_seeds(OURS.get(name, {}).get(q), s if len(members) == 1 or not views else views)
            rows.append((name, q, ours, per_seed or "—", _fmt(ref), run))
    blocks += [("h2", "Our numbers beside the thesis's"),
               ("p", "Thesis values: Chapter 4 for the second-order system and the cart-pole, Chapters 6 and 7 "
                     "for the cart-pole only (100 evaluation trials of 4 s, ten learning iterations). With several "
                     "seeds, *ours* is the mean over the seeds' values ± the half-width of the 95 % t-interval "
                     "across seeds (one learned controller per seed: the spread between controllers, not the "
                     "standard error over the evaluation trials of one); the per-seed values follow. A fraction "
                     "of seeds is the mean of 1 (yes) and 0 (no) per seed. Runs of one study with the same settings "
                     "and different seeds, kept in separate directories, are pooled into one row (its run column "
                     "names each). Quick runs use tiny learning budgets (and "
                     "the second-order system), so their numbers only show that the pipeline works; compare full "
                     "runs. — means not measured in these runs."),
               ("table", ("experiment", "quantity", "ours", "per seed", "thesis", "run"), rows)]
    timing = [(s["experiment"], str(d), _seed_text(s.get("seeds")), (s.get("cache") or {}).get("executor", "local"),
               _minutes((s.get("cache") or {}).get("unit_seconds")), str((s.get("cache") or {}).get("computed", "—")))
              for d, _, s in found if s.get("cache")]
    if timing:
        blocks += [("h2", "Work per study"),
                   ("p", "Unit time: the summed run times of the study's units (learned controllers, evaluations, "
                         "relearning sessions) as recorded in their files, i.e. the wall time on one worker; N "
                         "workers take about 1/N of it when the units are many."),
                   ("table", ("experiment", "directory", "seeds", "executor", "unit time", "units computed last run"),
                    timing)]
    if not found:
        blocks.append(("p", "No experiment summaries found."))
    blocks += [("h2", "How to reproduce"),
               ("p", "Every study writes one file per unit into --out, so an interrupted command resumes where it "
                     "stopped, and several machines (or processes) can work on one --out on a shared disk. "
                     "On a Ray cluster add `--executor ray --ray-address HOST:PORT`; on one machine "
                     "`--executor processes --jobs N`. The settings each study ran with are listed with it below."),
               ("code", REPRODUCE)]
    for d in dirs:
        pngs = sorted(d.glob("*.png"))
        used: set[Path] = set()
        for p, s in find_summaries(d):
            name = s["experiment"]
            blocks += [("h2", f"{name} — {d}"), ("h3", "Settings"), ("ul", _settings_items(s))]
            prefix = FIGURE_PREFIX.get(name, name)
            for png in [q for q in pngs if q.stem.startswith(prefix)]:
                used.add(png)
                blocks.append(("img", os.path.relpath(png, out_dir), png.name))
            if s.get("settings"):
                text = yaml.safe_dump(s["settings"], sort_keys=False, default_flow_style=None, width=100)
                blocks += [("h3", f"Scenario settings ({p.name})"), ("pre", text)]
        rest = [q for q in pngs if q not in used]
        if rest:
            blocks.append(("h2", f"Further figures in {d}"))
            blocks += [("img", os.path.relpath(q, out_dir), q.name) for q in rest]
    return blocks


# ------------------------------------------------------------------ rendering
def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(blocks: list[tuple]) -> str:
    out: list[str] = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append("#" * int(kind[1]) + " " + b[1])
        elif kind == "p":
            out.append(b[1])
        elif kind == "ul":
            out.append("\n".join(f"- {_md_cell(i)}" for i in b[1]))
        elif kind == "table":
            head, rows = b[1], b[2]
            lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
            out.append("\n".join(lines))
        elif kind == "img":
            out.append(f"![{b[2]}]({b[1]})")
        elif kind == "pre":
            out.append("<details><summary>show</summary>\n\n```yaml\n" + b[1] + "\n```\n</details>")
        elif kind == "code":
            out.append("```bash\n" + b[1] + "```")
    return "\n\n".join(out) + "\n"


def to_html(blocks: list[tuple]) -> str:
    e = html.escape
    out = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>ros2_pilco experiment report</title>",
           "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
           "td,th{border:1px solid #999;padding:3px 8px}img{max-width:100%}</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3", "p"):
            out.append(f"<{kind}>{e(b[1])}</{kind}>")
        elif kind == "ul":
            out.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in b[1]) + "</ul>")
        elif kind == "table":
            out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b[1]) + "</tr>"
                       + "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
                       + "</table>")
        elif kind == "img":
            out.append(f"<figure><img src='{e(b[1])}' alt='{e(b[2])}'><figcaption>{e(b[2])}</figcaption></figure>")
        elif kind == "pre":
            out.append(f"<details><summary>show</summary><pre>{e(b[1])}</pre></details>")
        elif kind == "code":
            out.append(f"<pre>{e(b[1])}</pre>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_report(dirs: list[Path], out: Path) -> tuple[Path, Path]:
    """Write ``out`` (Markdown) and ``out`` with suffix .html; returns both paths."""
    missing = [str(d) for d in dirs if not d.is_dir()]
    if missing:
        raise FileNotFoundError(f"not a directory: {', '.join(missing)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    blocks = build_blocks(dirs, out.resolve().parent)
    out.write_text(to_markdown(blocks))
    page = out.with_suffix(".html")
    page.write_text(to_html(blocks))
    return out, page

"""`ros2-pilco experiment gp-training-scaling` (Chapter 5, Figs. 5-1/5-2).

GP training time for E = 4 cart-pole outputs against the number of data points n,
three ways: one output at a time (the toolbox's loop), batched (all outputs in one
vectorised objective, this package's default) and multi-process (one output per
worker process, the thesis's `parfor`). The one-at-a-time times are fitted with the
thesis's model T = α + τ n³ (Eq. 5-7). Results are cached per (mode, n, repeat) in
`results.json`, so an interrupted run resumes.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

MODES = ("one_at_a_time", "batched", "multiprocess")


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.session import PilcoSession
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("cartpole")
    rng = np.random.default_rng(seed)
    return collect_random(PilcoSession(scn, rng=rng), SimulatedSystem(scn, rng), n)


def _train_one_output(args: tuple[np.ndarray, np.ndarray, int]) -> float:
    from ros2_pilco.core.backend import enable_jax_x64

    enable_jax_x64()
    from ros2_pilco.core.gp.training import train_gp

    X, y, max_iter = args
    train_gp(X, y[:, None], rng=np.random.default_rng(0), restarts=0, max_iter=max_iter)
    return 0.0


def time_training(mode: str, X: np.ndarray, Y: np.ndarray, max_iter: int, pool: ProcessPoolExecutor | None) -> float:
    """Wall seconds of one training run (compilation for this n excluded by a warm-up run)."""
    from ros2_pilco.core.gp.training import train_gp

    if mode == "multiprocess":
        assert pool is not None
        jobs = [(X, Y[:, a], max_iter) for a in range(Y.shape[1])]
        list(pool.map(_train_one_output, jobs))  # warm-up: every worker compiles for this n
        t = time.perf_counter()
        list(pool.map(_train_one_output, jobs))
        return time.perf_counter() - t
    batched = mode == "batched"
    train_gp(X, Y, rng=np.random.default_rng(0), restarts=0, max_iter=2, batched=batched)
    t = time.perf_counter()
    train_gp(X, Y, rng=np.random.default_rng(0), restarts=0, max_iter=max_iter, batched=batched)
    return time.perf_counter() - t


def fit_cubic(ns: np.ndarray, ts: np.ndarray) -> tuple[float, float]:
    """Least-squares α, τ of T = α + τ n³ (Eq. 5-7)."""
    a = np.stack([np.ones_like(ns, dtype=float), ns.astype(float) ** 3], axis=1)
    (alpha, tau), *_ = np.linalg.lstsq(a, ts, rcond=None)
    return float(alpha), float(tau)


def run(out: Path, *, quick: bool = False, seeds: tuple[int, ...] = (0,), workers: int = 2,
        progress: Callable[[str], None] = print) -> dict:
    from ros2_pilco.core.backend import enable_jax_x64

    enable_jax_x64()
    out.mkdir(parents=True, exist_ok=True)
    ns = (10, 50, 100, 300) if quick else (10, 50, 100, 200, 300, 500, 750, 1000)
    max_iter = 30 if quick else 100
    cache_path = out / "results.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for seed in seeds:
            for n in ns:
                X, Y = _data(n, seed)
                for mode in MODES:
                    key = f"{mode}/{n}/{seed}"
                    if key not in cache:
                        cache[key] = time_training(mode, X, Y, max_iter, pool)
                        cache_path.write_text(json.dumps(cache, indent=1))
                    progress(f"n={n:5d} {mode:14s} seed {seed}: {cache[key]:7.3f} s")
    rows = []
    for n in ns:
        row = {"n": n}
        for mode in MODES:
            row[mode] = float(np.mean([cache[f"{mode}/{n}/{s}"] for s in seeds]))
        row["batched_reduction_pct"] = 100 * (1 - row["batched"] / row["one_at_a_time"])
        row["multiprocess_reduction_pct"] = 100 * (1 - row["multiprocess"] / row["one_at_a_time"])
        rows.append(row)
    alpha, tau = fit_cubic(np.array(ns), np.array([r["one_at_a_time"] for r in rows]))
    summary = {"experiment": "gp-training-scaling", "E": 4, "max_iter": max_iter, "workers": workers,
               "seeds": list(seeds), "rows": rows, "fit_one_at_a_time": {"alpha": alpha, "tau": tau}}
    (out / "gp_scaling.json").write_text(json.dumps(summary, indent=1))
    with open(out / "gp_scaling.csv", "w") as f:
        f.write("n," + ",".join(MODES) + ",batched_reduction_pct,multiprocess_reduction_pct\n")
        for r in rows:
            f.write(",".join(f"{r[k]:.6g}" for k in ("n", *MODES, "batched_reduction_pct",
                                                       "multiprocess_reduction_pct")) + "\n")
    _plot(summary, out)
    return summary


def _plot(summary: dict, out: Path) -> None:
    from ros2_pilco.plots import plt, save

    rows = summary["rows"]
    n = np.array([r["n"] for r in rows])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for mode, style in zip(MODES, ("k-", "g--", "b:")):
        a1.plot(n, [r[mode] for r in rows], style, marker="o", ms=3, label=mode.replace("_", " "))
    fit = summary["fit_one_at_a_time"]
    nn = np.linspace(n.min(), n.max(), 100)
    a1.plot(nn, fit["alpha"] + fit["tau"] * nn**3, "0.6", lw=1, label=f"α + τn³, τ = {fit['tau']:.2e}")
    a1.set_xlabel("training points n")
    a1.set_ylabel("training time [s]")
    a1.legend(frameon=False, fontsize=8)
    a2.plot(n, [r["batched_reduction_pct"] for r in rows], "g--o", ms=3, label="batched")
    a2.plot(n, [r["multiprocess_reduction_pct"] for r in rows], "b:o", ms=3,
            label=f"{summary['workers']} processes")
    a2.axhline(0, color="k", lw=0.5)
    a2.set_xlabel("training points n")
    a2.set_ylabel("time reduction vs one at a time [%]")
    a2.legend(frameon=False, fontsize=8)
    fig.suptitle(f"GP training, E = {summary['E']}, {summary['max_iter']} iterations (cf. Figs. 5-1/5-2)")
    save(fig, out / "gp_scaling.png")

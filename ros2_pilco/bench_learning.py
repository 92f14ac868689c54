"""`ros2-pilco bench --learning`: the whole learning loop, timed, over seeds.

What a user waits for is the loop, not one gradient: the plant (or the robot) stands still
while the learner trains its model and searches its policy. Each seed is one offline run
of ``ros2-pilco learn --scenario S --seed K --set learning.stop_when_solved=true``, in a
process of its own as ``learn`` runs, and reports:

* whether it solved the task within the trial budget, and at which policy trial;
* the interaction seconds to the first solved trial (the plant's time: every trial's steps
  times ``dt``, the random trial included) and the wall seconds to it;
* where the wall time went: model training, policy search and compilation (JAX's tracing,
  lowering and XLA compilation, counted in the phase they happen in and taken out of it),
  and the rest (simulation, scoring, artefacts).

``--cold-cache`` gives every run an empty JAX compilation cache (what the first run on a new
machine pays); by default runs share the user's cache as ``learn`` does.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

#: JAX's compile-time events (jax._src.dispatch): tracing, lowering to MLIR, XLA compile or cache load.
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")
PHASES = {"training_model": "model", "optimising_policy": "policy"}
#: What a run lists of each policy search (from its trial record).
SEARCH_FIELDS = ("data_points", "policy_seconds", "policy_iterations", "policy_evaluations", "policy_searches",
                 "policy_restarts", "predicted_cost", "total_cost")


def run_seed(scenario: str, seed: int, trials: int | None, overrides: dict[str, Any]) -> dict[str, Any]:
    """One seeded learning run in this process; its figures (see the module's docstring)."""
    import jax

    from ros2_pilco.core.backend import enable_jax_x64
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.offline import learn
    from ros2_pilco.core.learning.runner import SessionHooks

    enable_jax_x64()
    compile_s = {"model": 0.0, "policy": 0.0, "other": 0.0}

    class Phase(SessionHooks):
        now = "other"  # the session's phase, as counted here

        def phase(self, number: int, phase: str, trial: int) -> None:
            self.now = PHASES.get(phase, "other")

    current = Phase()

    def on_duration(event: str, seconds: float, **_: Any) -> None:
        if event in COMPILE_EVENTS:
            compile_s[current.now] += seconds

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    scn = load_scenario(scenario).with_overrides({"learning.stop_when_solved": True, **overrides})
    t0 = time.perf_counter()
    _, _, log_ = learn(scn, seed=seed, trials=trials, hooks=current)
    wall = time.perf_counter() - t0
    return figures(log_.records, scn.dt, wall, compile_s, seed)


def figures(records: list[dict[str, Any]], dt: float, wall: float, compile_s: dict[str, float],
            seed: int) -> dict[str, Any]:
    """A run's figures from its trial records (the ``learn`` journal's) and compile seconds per phase."""
    steps, first = 0, None
    for r in records:
        steps += int(r["steps"])
        if r["kind"] == "policy" and r["solved"]:
            first = r
            break
    policy_trials = [r for r in records if r["kind"] == "policy"]
    model = sum(r["model_seconds"] for r in records)
    policy = sum(r["policy_seconds"] for r in records)
    compiled = sum(compile_s.values())
    return {
        "seed": seed, "solved": first is not None,
        "solved_at_policy_trial": policy_trials.index(first) + 1 if first is not None else None,
        "policy_trials": len(policy_trials),
        "interaction_seconds_to_solve": steps * dt if first is not None else None,
        "wall_seconds_to_solve": first["elapsed_seconds"] if first is not None else None,
        "wall_seconds": wall, "model_seconds": model - compile_s["model"],
        "policy_seconds": policy - compile_s["policy"], "compile_seconds": compiled,
        "other_seconds": wall - model - policy - compile_s["other"],
        "best_cost": min((r["total_cost"] for r in policy_trials), default=None),
        "searches": [{k: r.get(k) for k in SEARCH_FIELDS} for r in policy_trials],
    }


def _child(scenario: str, seed: int, trials: int | None, overrides: dict[str, Any],
           cache: str | None) -> dict[str, Any]:
    if cache is not None:
        os.environ["ROS2_PILCO_JAX_CACHE"] = cache
    return run_seed(scenario, seed, trials, overrides)


def _median_max(values: list[float]) -> tuple[float | None, float | None]:
    return (statistics.median(values), max(values)) if values else (None, None)


def summary(scenario: str, runs: list[dict[str, Any]], trials: int | None, cold: bool) -> dict[str, Any]:
    solved = [r for r in runs if r["solved"]]
    inter = _median_max([r["interaction_seconds_to_solve"] for r in solved])
    wall = _median_max([r["wall_seconds_to_solve"] for r in solved])
    total = sum(r["wall_seconds"] for r in runs) or 1.0
    split = {k: sum(r[f"{k}_seconds"] for r in runs) / total for k in ("model", "policy", "compile", "other")}
    return {"bench": "learning", "scenario": scenario, "seeds": [r["seed"] for r in runs], "max_trials": trials,
            "cold_cache": cold, "success_rate": len(solved) / len(runs),
            "interaction_seconds_to_solve_median": inter[0], "interaction_seconds_to_solve_max": inter[1],
            "wall_seconds_to_solve_median": wall[0], "wall_seconds_to_solve_max": wall[1],
            "wall_split": split}


def _seed_line(r: dict[str, Any]) -> str:
    where = (f"solved at policy trial {r['solved_at_policy_trial']}: "
             f"interaction {r['interaction_seconds_to_solve']:.1f} s, "
             f"wall {r['wall_seconds_to_solve']:.0f} s" if r["solved"]
             else f"not solved in {r['policy_trials']} policy trials (best cost {r['best_cost']:.2f})")
    return (f"  seed {r['seed']}: {where}  [run {r['wall_seconds']:.0f} s: model {r['model_seconds']:.0f}, "
            f"policy {r['policy_seconds']:.0f}, compile {r['compile_seconds']:.0f}, other {r['other_seconds']:.0f}]")


def _fmt(v: float | None, unit: str = " s") -> str:
    return "-" if v is None else f"{v:.1f}{unit}"


def run(scenario: str = "cartpole", seeds: int = 5, first_seed: int = 1, trials: int | None = None,
        cold_cache: bool = False, overrides: dict[str, Any] | None = None) -> int:
    """Run the seeds one after another (each in a fresh process) and print their figures."""
    print(f"learning benchmark: {scenario}, seeds {first_seed}-{first_seed + seeds - 1}, "
          f"{'cold' if cold_cache else 'shared'} JAX cache, stop when solved", flush=True)
    runs = []
    spawn = multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="pilco-bench-cache-") as tmp:
        for seed in range(first_seed, first_seed + seeds):
            cache = os.path.join(tmp, str(seed)) if cold_cache else None
            with ProcessPoolExecutor(max_workers=1, mp_context=spawn) as pool:
                r = pool.submit(_child, scenario, seed, trials, dict(overrides or {}), cache).result()
            runs.append(r)
            print(_seed_line(r), flush=True)
            print(json.dumps({"bench": "learning_run", "scenario": scenario, **r}), flush=True)
    s = summary(scenario, runs, trials, cold_cache)
    split = ", ".join(f"{k} {v:.0%}" for k, v in s["wall_split"].items())
    print(f"success {sum(r['solved'] for r in runs)}/{len(runs)}; interaction to solve median "
          f"{_fmt(s['interaction_seconds_to_solve_median'])} max {_fmt(s['interaction_seconds_to_solve_max'])}; "
          f"wall to solve median {_fmt(s['wall_seconds_to_solve_median'])} max "
          f"{_fmt(s['wall_seconds_to_solve_max'])}; wall time: {split}", flush=True)
    print(json.dumps(s), flush=True)
    return 0

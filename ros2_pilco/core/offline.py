"""The PILCO loop (Algorithm 3.1) run offline against a simulated plant.

random trial(s) -> [train model -> optimise policy -> apply policy -> add data]*
Writes the dataset, model and policy artefacts as it goes (so a crash loses at
most the current iteration) and returns a JSON-ready summary.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ros2_pilco import __version__
from ros2_pilco.core.persistence import save_artifact, save_dataset
from ros2_pilco.core.pilco import PilcoSession, measurement_noise
from ros2_pilco.core.plants import make_plant, rollout_trial
from ros2_pilco.core.scenario import Scenario

log = logging.getLogger(__name__)


class SimulatedSystem:
    """The scenario's plant with its measurement noise, run trial by trial."""

    def __init__(self, scn: Scenario, rng: np.random.Generator) -> None:
        self.scn = scn
        self.rng = rng
        self.plant = make_plant(scn.plant.name, **dict(scn.plant.params))
        self.noise, self.schedule = measurement_noise(scn)
        self.clock = 0.0  # simulated seconds of interaction so far (the schedule runs on it)

    def run(self, policy_fn: Callable[[np.ndarray, float], np.ndarray], horizon: int | None = None) -> dict[str, np.ndarray]:
        scn = self.scn
        x0 = self.rng.multivariate_normal(scn.initial_state.mu0, scn.initial_state.sigma0)
        h = scn.horizon if horizon is None else horizon
        out = rollout_trial(self.plant, policy_fn, x0, h, scn.dt, self.noise, self.rng, t0=self.clock,
                            schedule=self.schedule)
        self.clock += h * scn.dt
        return out


def _save_model_and_policy(session: PilcoSession, out: Path, trial: int) -> None:
    arrays, meta = session.policy.to_arrays()
    save_artifact(out / "policy.npz", "policy", arrays, dict(meta, trial=trial))
    if session.model is not None:
        arrays, meta = session.model_arrays()
        save_artifact(out / "model.npz", "gp_model", arrays, dict(meta, trial=trial))


def run_learning(scn: Scenario, *, seed: int, trials: int | None = None, out: Path | None = None,
                 progress: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Run Algorithm 3.1 for ``trials`` learning iterations (default: the scenario's max_trials)."""
    rng = np.random.default_rng(seed)
    session = PilcoSession(scn, rng=rng)
    system = SimulatedSystem(scn, np.random.default_rng(rng.integers(2**63)))
    n_iter = scn.learning.max_trials if trials is None else int(trials)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    records: list[dict[str, Any]] = []
    t_start = time.perf_counter()

    def record(kind: str, traj: dict[str, np.ndarray], model_s: float, policy_s: float, extra: dict) -> None:
        cost = session.trial_cost(traj["states_true"])
        solved = session.is_solved(traj["states_true"])
        session.add_trial(traj["observations"], traj["actions"], kind)
        rec = {"trial": len(records), "kind": kind, "data_points": session.dataset.n, "model_seconds": model_s,
               "policy_seconds": policy_s, "total_cost": cost, "solved": solved, **extra}
        records.append(rec)
        pred = f"  predicted {extra['predicted_cost']:7.3f}" if "predicted_cost" in extra else ""
        progress(f"trial {rec['trial']:2d} [{kind:6s}] data {rec['data_points']:4d}  model {model_s:6.1f} s  "
                 f"policy {policy_s:6.1f} s  cost {cost:7.3f}{pred}  solved {'yes' if solved else 'no'}")
        if out is not None:
            save_dataset(out / "dataset.npz", session.dataset, {"scenario": scn.name, "seed": seed})

    for _ in range(scn.learning.initial_random_trials):
        record("random", system.run(lambda y, t: session.random_action()), 0.0, 0.0, {})
    for _ in range(n_iter):
        m = session.train_model()
        p = session.optimise_policy()
        traj = system.run(lambda y, t: session.policy.action(y))
        record("policy", traj, m["seconds"], p["seconds"],
               {"predicted_cost": p["predicted_cost"], "gp_points": m["points"],
                "policy_iterations": p.get("iterations"), "policy_message": p.get("message")})
        if out is not None:
            _save_model_and_policy(session, out, records[-1]["trial"])
        if scn.learning.stop_when_solved and records[-1]["solved"]:
            break

    solved_trials = [r["trial"] for r in records if r["solved"] and r["kind"] == "policy"]
    policy_recs = [r for r in records if r["kind"] == "policy"]
    summary = {
        "scenario": scn.name, "seed": seed, "versions": {"ros2_pilco": __version__, **_versions()},
        "trials": records, "costs": [r["total_cost"] for r in records],
        "solved": bool(solved_trials), "first_solved_trial": solved_trials[0] if solved_trials else None,
        "interaction_seconds_to_solve": (solved_trials[0] + 1) * scn.horizon * scn.dt if solved_trials else None,
        "best_cost": min((r["total_cost"] for r in policy_recs), default=None),
        "wall_seconds": time.perf_counter() - t_start,
        "mean_iteration_seconds": float(np.mean([r["model_seconds"] + r["policy_seconds"] for r in policy_recs]))
        if policy_recs else None,
        "settings": scn.to_dict(),
    }
    return summary


def _versions() -> dict[str, str]:
    import scipy

    out = {"numpy": np.__version__, "scipy": scipy.__version__}
    try:
        import jax

        out["jax"] = jax.__version__
    except ImportError:  # pragma: no cover - jax is an optional extra
        pass
    return out

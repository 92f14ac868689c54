"""Shared machinery of the thesis studies: result cache, cached learning, evaluation, output.

* :class:`ResultCache` keeps every finished unit of work (one evaluation sweep point,
  one learning run) in ``<out>/<name>.cache.json``; a rerun reuses them, so an
  interrupted study resumes, and counts what it computed and what it reused.
* :func:`cached_learning` runs Algorithm 3.1 once per (scenario, seed) and stores the
  policy and GP model as versioned artefacts (``<out>/policies/<tag>/``) that every
  study writing to the same ``--out`` reuses.
* :func:`evaluate_policy` runs N trials at one measurement-noise setting and returns
  the total true-state costs and per-state RMS errors over time.

Compiled rollouts are kept across the many learning runs (and processes) of a study by
JAX's persistent compilation cache, which ``core.backend.enable_jax_x64`` turns on.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.gp.model import GPHyper, GPPosterior
from ros2_pilco.core.learning import offline
from ros2_pilco.core.learning.offline import save_policy_and_model
from ros2_pilco.core.learning.session import PilcoSession, cost_spec, policy_input_variance, rollout_spec
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.prediction.cost import point_cost
from ros2_pilco.core.prediction.trig import wrap_to_pi
from ros2_pilco.core.sim.noise import NoiseSchedule
from ros2_pilco.core.sim.system import SimulatedSystem
from ros2_pilco.core.storage.dataset import Dataset
from ros2_pilco.core.storage.persistence import load_artifact, load_dataset, save_dataset
from ros2_pilco.core.storage.provenance import versions

log = logging.getLogger(__name__)

Progress = Callable[[str], None]


# ------------------------------------------------------------------ files
def jsonable(obj: Any) -> Any:
    """Plain JSON data: NumPy values converted, NaN/inf (e.g. a failed policy search's
    predicted cost) replaced by None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_json(path: Path, obj: Any) -> None:
    """Atomic JSON write (temporary file + rename), so a crash never leaves half a file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(jsonable(obj), indent=1, allow_nan=False))
    os.replace(tmp, path)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])


def digest(obj: Any) -> str:
    """Short stable hash of JSON data (cache keys that change when the settings change)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:10]


class ResultCache:
    """JSON cache of finished units in ``<out>/<name>.cache.json``; counts computed / reused."""

    def __init__(self, path: Path) -> None:
        self.path = path
        raw = json.loads(path.read_text()) if path.exists() else {}
        self.units: dict[str, Any] = raw.get("units", {})
        self.invocations = int(raw.get("invocations", 0)) + 1
        self.computed = 0
        self.reused = 0
        self._save()

    def get(self, key: str, compute: Callable[[], Any]) -> Any:
        """The cached value of ``key``, or ``compute()`` (then stored at once)."""
        if key in self.units:
            self.reused += 1
            return self.units[key]
        value = jsonable(compute())
        self.units[key] = value
        self.computed += 1
        self._save()
        return value

    def stats(self) -> dict[str, int]:
        return {"invocation": self.invocations, "computed": self.computed, "reused": self.reused}

    def _save(self) -> None:
        write_json(self.path, {"format": 1, "invocations": self.invocations, "units": self.units})


# ------------------------------------------------------------------ learning
class RecordingSystem(SimulatedSystem):
    """A :class:`SimulatedSystem` that keeps every trial's trajectory."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.trajectories: list[dict[str, np.ndarray]] = []

    def run(self, policy_fn, horizon=None):  # type: ignore[override]
        out = super().run(policy_fn, horizon)
        self.trajectories.append(out)
        return out


def learn(scn: Scenario, seed: int, progress: Progress) -> tuple[PilcoSession, list[dict], list[dict]]:
    """``offline.learn`` (seeded exactly like ``ros2-pilco learn``) keeping every trajectory;
    returns (session, trial records, trajectories [one per trial])."""
    session, system, log_ = offline.learn(scn, seed=seed, progress=progress, system_cls=RecordingSystem)
    return session, log_.records, system.trajectories  # type: ignore[attr-defined]


def predicted_means(policy: Policy, model: GPPosterior, scn: Scenario) -> np.ndarray:
    """Mean of the moment-matching long-term prediction [H+1, D] (Eq. (3-9), NumPy)."""
    from ros2_pilco.core.prediction.rollout import propagate

    spec, noise = rollout_spec(scn), policy_input_variance(scn, policy.sigma_pi)
    m, s = scn.initial_state.mu0, scn.initial_state.sigma0
    out = [m]
    for _ in range(scn.horizon):
        m, s = propagate(m, s, model, policy.params, spec, noise)
        out.append(np.asarray(m))
    return np.stack(out)


@dataclass
class Learned:
    """A learned (or cached) controller with its GP model and learning records."""

    tag: str
    policy: Policy
    model: GPPosterior
    hyper: GPHyper
    records: list[dict[str, Any]]
    predicted: np.ndarray  # [H+1, D] predicted mean trajectory of the learned policy
    fresh: bool  # learned in this invocation (False: loaded from the cache)
    dataset: Dataset | None = None  # the session's data (None: cached before datasets were kept)

    def session(self, scn: Scenario, rng: np.random.Generator) -> PilcoSession:
        """A session holding this policy and model (for variance trials and warm starts)."""
        s = PilcoSession(scn, rng=rng, policy=self.policy)
        s.model, s.hyper = self.model, self.hyper
        return s


LEARNING_PROCEDURE = 2  # in the key of every learned controller: bump when learning itself changes


def learning_settings(scn: Scenario) -> dict[str, Any]:
    """The scenario settings a learning run depends on: all but the A-PILCO section (used only
    after learning) and the free-text description."""
    return {k: v for k, v in scn.to_dict().items() if k not in ("apilco", "description")}


def cached_learning(root: Path, label: str, scn: Scenario, seed: int, progress: Progress) -> Learned:
    """Learn once per (learning settings, seed); later calls load ``root/<tag>/``."""
    tag = f"{label}-seed{seed}-{digest([learning_settings(scn), seed, LEARNING_PROCEDURE])}"
    d = root / tag
    done = d / "learn.json"
    if done.exists():
        info = json.loads(done.read_text())
        pa, pm = load_artifact(d / "policy.npz", "policy")
        model = offline.load_model(d / "model.npz")
        hyper = GPHyper(*(np.asarray(info["hyper"][k]) for k in GPHyper._fields))
        progress(f"[{tag}] reusing the cached policy and model")
        data = load_dataset(d / "dataset.npz")[0] if (d / "dataset.npz").exists() else None
        return Learned(tag, Policy.from_arrays(pa, pm), model, hyper, info["records"],
                       np.asarray(info["predicted_mean"]), fresh=False, dataset=data)
    progress(f"[{tag}] learning: {scn.name}, {scn.controller.type} controller, sigma_pi "
             f"{scn.controller.noise_std}, noise std {scn.noise.std}, {scn.learning.max_trials} iterations")
    start = time.perf_counter()
    session, records, _ = learn(scn, seed, lambda s: progress(f"[{tag}] {s}"))
    assert session.model is not None and session.hyper is not None
    d.mkdir(parents=True, exist_ok=True)
    save_policy_and_model(session, d, len(records) - 1)
    save_dataset(d / "dataset.npz", session.dataset, {"tag": tag})
    pred = predicted_means(session.policy, session.model, scn)
    write_json(done, {"tag": tag, "seed": seed, "scenario": scn.to_dict(), "records": records,
                      "hyper": {k: np.asarray(v).tolist() for k, v in session.hyper._asdict().items()},
                      "predicted_mean": pred.tolist(), "wall_seconds": time.perf_counter() - start})
    return Learned(tag, session.policy, session.model, session.hyper, records, pred, fresh=True,
                   dataset=session.dataset)


# ------------------------------------------------------------------ evaluation
def wrap_angles(err: np.ndarray, angle_idx: Sequence[int]) -> np.ndarray:
    """Angle differences mapped to [-π, π) (the target is π + 2kπ, Section 4-3)."""
    if not angle_idx:
        return err
    idx = list(angle_idx)
    out = np.array(err, dtype=float)
    out[..., idx] = wrap_to_pi(out[..., idx])
    return out


def evaluate_policy(policy: Policy, scn: Scenario, sigma: float, trials: int, seed: int,
                    reference: np.ndarray | None = None) -> dict[str, Any]:
    """``trials`` trials at constant noise σ with the scenario's noise kind (same draws
    for every policy and σ given the seed, as ``adaptive.evaluate``).

    Returns total costs [trials] (true states, t = 1..H), solved fraction, per-state RMS
    over trials of (true state − ``reference``) [H+1, D] (``reference``: the predicted
    mean, Fig. 6-3) and of (measured − true state) [H+1, D].
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    system = SimulatedSystem(scn, np.random.default_rng(seed), schedule=NoiseSchedule.constant(sigma))
    spec = cost_spec(scn)
    costs, solved = [], 0
    sq_ref = np.zeros((scn.horizon + 1, scn.state_dim))
    sq_meas = np.zeros_like(sq_ref)
    for _ in range(trials):
        traj = system.run(lambda y, t: policy.action(y))
        x = traj["states_true"]
        costs.append(float(np.sum(point_cost(spec, x[1:]))))
        solved += bool(scn.success.is_solved(x, scn.dt, scn.angle_idx))
        if reference is not None:
            sq_ref += wrap_angles(x - reference, scn.angle_idx) ** 2
        sq_meas += wrap_angles(traj["observations"] - x, scn.angle_idx) ** 2
    c = np.asarray(costs)
    return {"costs": costs, "mean": float(c.mean()),
            "sem": float(c.std(ddof=1) / np.sqrt(len(c))) if len(c) > 1 else 0.0,
            "solved_fraction": solved / trials,
            "rms_vs_prediction": np.sqrt(sq_ref / trials).tolist() if reference is not None else None,
            "rms_measurement": np.sqrt(sq_meas / trials).tolist()}


def trend(x: Sequence[float], means: Sequence[float], sems: Sequence[float]) -> dict[str, float]:
    """Least-squares slope of mean cost against a parameter, its standard error from the
    per-point SEMs (points treated as independent) and z = slope / SE."""
    xa, ya, sa = (np.asarray(v, dtype=float) for v in (x, means, sems))
    w = (xa - xa.mean()) / np.sum((xa - xa.mean()) ** 2)
    slope = float(w @ ya)
    se = float(np.sqrt(np.sum(w**2 * sa**2)))
    z = slope / se if se > 0 else (0.0 if slope == 0 else math.copysign(1e12, slope))
    return {"slope": slope, "slope_se": se, "z": z,
            "change_over_range": slope * float(xa.max() - xa.min()),
            "spread": float(ya.max() - ya.min())}


def summary_header(name: str, quick: bool, seeds: Sequence[int], scn: Scenario, cache: ResultCache,
                   start: float, parameters: dict[str, Any]) -> dict[str, Any]:
    """The common part of every ``<name>.json``."""
    return {"experiment": name, "quick": quick, "seeds": list(seeds), "scenario": scn.name,
            "parameters": parameters, "cache": cache.stats(), "wall_seconds": time.perf_counter() - start,
            "versions": versions(), "settings": scn.to_dict()}


# Small learning budgets of the --quick variants (seconds per learning run). 50 policy-search
# iterations: with 20, the quick second-order GP controller did not control (cost 28.5 of 40,
# unaffected by noise), which leaves the quick noise studies nothing to measure.
QUICK_LEARNING = {"learning.max_trials": 1, "learning.policy_iters": 50, "learning.gp_train_iters": 50,
                  "learning.gp_restarts": 0}


def scenario_with(base: Scenario, *layers: dict[str, Any]) -> Scenario:
    """``base`` with the override layers applied in order (later layers win)."""
    merged: dict[str, Any] = {}
    for layer in layers:
        merged.update(layer)
    return base.with_overrides(merged) if merged else base

"""Shared machinery of the thesis studies: learned controllers, evaluation, output.

* Every study is a list of :class:`~ros2_pilco.experiments.executor.Task` s (one learned
  controller, one evaluation setting, one relearning session) that
  :func:`~ros2_pilco.experiments.executor.run_tasks` runs on the chosen executor and keeps
  one file per finished unit in ``--out``, so an interrupted study resumes and several
  workers (or drivers) share one ``--out``.
* :func:`controller_task` runs Algorithm 3.1 once per (learning settings, seed); its result
  is the controller's file bundle (policy, GP model, dataset, ``learn.json``), kept in
  ``<out>/policies/<tag>/`` and shared by every study writing to the same ``--out``.
* :func:`evaluate_policy` runs N trials at one measurement-noise setting and returns
  the total true-state costs and per-state RMS errors over time.

Compiled rollouts are kept across the many learning runs (and processes) of a study by
JAX's persistent compilation cache, which ``core.backend.enable_jax_x64`` turns on.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ros2_pilco.core.config.scenario import Scenario, without_neutral_defaults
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
from ros2_pilco.core.storage.persistence import atomic_write_bytes, load_artifact, load_dataset, save_dataset
from ros2_pilco.core.storage.provenance import versions
from ros2_pilco.experiments.executor import Results, Task, ci95, executor_note, read_bundle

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
    """Atomic JSON write (temporary file, fsync, rename), so a crash never leaves half a file."""
    atomic_write_bytes(path, json.dumps(jsonable(obj), indent=1, allow_nan=False).encode())


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """Atomic CSV write (as :func:`write_json`)."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(header)
    for r in rows:
        w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])
    atomic_write_bytes(path, buf.getvalue().encode())


def digest(obj: Any) -> str:
    """Short stable hash of JSON data (cache keys that change when the settings change)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:10]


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
    fresh: bool  # learned in this invocation (False: read from an earlier run's files)
    dataset: Dataset | None = None  # the session's data (None: cached before datasets were kept)

    def session(self, scn: Scenario, rng: np.random.Generator) -> PilcoSession:
        """A session holding this policy and model (for variance trials and warm starts)."""
        s = PilcoSession(scn, rng=rng, policy=self.policy)
        s.model, s.hyper = self.model, self.hyper
        return s


LEARNING_PROCEDURE = 2  # in the key of every learned controller: bump when learning itself changes


def hashed_settings(scn: Scenario, drop: tuple[str, ...] = ("description",)) -> dict[str, Any]:
    """The scenario's settings as they enter the key of a stored result: without the sections
    in ``drop`` and without the neutral defaults (``scenario.NEUTRAL_DEFAULTS``: a setting
    added later enters the keys only when it is set to something else, so results computed
    before it existed keep their keys)."""
    return {k: v for k, v in without_neutral_defaults(scn.to_dict()).items() if k not in drop}


def learning_settings(scn: Scenario) -> dict[str, Any]:
    """The scenario settings a learning run depends on: all but the A-PILCO section (used only
    after learning) and the free-text description (:func:`hashed_settings`)."""
    return hashed_settings(scn, ("apilco", "description"))


def controller_tag(label: str, scn: Scenario, seed: int) -> str:
    """Name (and key) of the controller learned with these learning settings and seed."""
    return f"{label}-seed{seed}-{digest([learning_settings(scn), seed, LEARNING_PROCEDURE])}"


def learn_controller(tag: str, scn: Scenario, seed: int, progress: Progress = print) -> dict[str, bytes]:
    """Learn (Algorithm 3.1, seeded as ``ros2-pilco learn``) and return the controller's file
    bundle: ``policy.npz``, ``model.npz``, ``dataset.npz`` and ``learn.json`` as bytes."""
    progress(f"[{tag}] learning: {scn.name}, {scn.controller.type} controller, sigma_pi "
             f"{scn.controller.noise_std}, noise std {scn.noise.std}, {scn.learning.max_trials} iterations")
    start = time.perf_counter()
    session, records, _ = learn(scn, seed, lambda s: progress(f"[{tag}] {s}"))
    assert session.model is not None and session.hyper is not None
    pred = predicted_means(session.policy, session.model, scn)
    with tempfile.TemporaryDirectory(prefix="ros2_pilco_learned_") as tmp:
        d = Path(tmp)
        save_policy_and_model(session, d, len(records) - 1)
        save_dataset(d / "dataset.npz", session.dataset, {"tag": tag})
        write_json(d / "learn.json", {
            "tag": tag, "seed": seed, "scenario": scn.to_dict(), "records": records,
            "hyper": {k: np.asarray(v).tolist() for k, v in session.hyper._asdict().items()},
            "predicted_mean": pred.tolist(), "wall_seconds": time.perf_counter() - start})
        return read_bundle(d)


def learned_from_bundle(tag: str, bundle: dict[str, bytes], fresh: bool = False) -> Learned:
    """The :class:`Learned` of a controller's file bundle (just learned or read back from
    ``policies/<tag>/``: the same bytes, so the same controller)."""
    info = json.loads(bundle["learn.json"])
    pa, pm = load_artifact(io.BytesIO(bundle["policy.npz"]), "policy")
    model = offline.load_model(io.BytesIO(bundle["model.npz"]))  # type: ignore[arg-type]
    hyper = GPHyper(*(np.asarray(info["hyper"][k]) for k in GPHyper._fields))
    data = load_dataset(io.BytesIO(bundle["dataset.npz"]))[0] if "dataset.npz" in bundle else None
    return Learned(tag, Policy.from_arrays(pa, pm), model, hyper, info["records"],
                   np.asarray(info["predicted_mean"]), fresh=fresh, dataset=data)


def controller_task(label: str, scn: Scenario, seed: int) -> Task:
    """The task that learns the controller of (learning settings, seed); its key is the tag."""
    tag = controller_tag(label, scn, seed)
    return Task(tag, learn_controller, (tag, scn, seed), kind="controller", label=f"learn {tag}", progress=True)


def learned_of(results: Results, task: Task) -> Learned:
    """The learned controller of a finished :func:`controller_task`."""
    return learned_from_bundle(task.key, results[task.key], fresh=results.how.get(task.key) == "computed")


def evaluate_learned(tag: str, sigma: float, trials: int, seed: int, scn: Scenario, with_reference: bool,
                     controller: dict[str, bytes]) -> dict[str, Any]:
    """:func:`evaluate_policy` of a learned controller (a task: ``controller`` is its bundle);
    ``with_reference``: RMS against the controller's predicted mean trajectory too."""
    lp = learned_from_bundle(tag, controller)
    return evaluate_policy(lp.policy, scn, sigma, trials, seed, lp.predicted if with_reference else None)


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


def seed_summary(units: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Across seeds: mean and 95 % t-interval half-width of the per-seed mean costs (one
    controller per seed, so this is the spread between learned controllers, not between the
    trials of one), and the same of the solved fraction."""
    c = ci95([u["mean"] for u in units])
    f = ci95([u["solved_fraction"] for u in units])
    return {"mean": c["mean"], "ci95": c["ci95"], "n": c["n"], "solved_fraction": f["mean"],
            "solved_fraction_ci95": f["ci95"]}


def error_bars(points: Sequence[dict[str, Any]]) -> tuple[list[float], str]:
    """Half-widths for a figure: the across-seed 95 % interval when there are several seeds,
    else the standard error over the trials of the one controller; and a label saying which."""
    if points and all((p.get("across_seeds") or {}).get("ci95") is not None for p in points):
        return [p["across_seeds"]["ci95"] for p in points], f"95 % interval over {points[0]['across_seeds']['n']} seeds"
    return [p.get("sem", 0.0) for p in points], "± standard error over trials"


def summary_header(name: str, quick: bool, seeds: Sequence[int], scn: Scenario, results: Results,
                   start: float, parameters: dict[str, Any]) -> dict[str, Any]:
    """The common part of every ``<name>.json``."""
    return {"experiment": name, "quick": quick, "seeds": list(seeds), "scenario": scn.name,
            "parameters": parameters, "cache": executor_note(results), "wall_seconds": time.perf_counter() - start,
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

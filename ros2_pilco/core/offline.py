"""The PILCO loop (Algorithm 3.1) run offline against a simulated plant.

random trial(s) -> [train model -> optimise policy -> apply policy -> add data]*
Writes the dataset, model and policy artefacts and a journal of trial records
(``trials.jsonl``) as it goes, so a crash loses at most the current iteration and
``learn(..., resume=True)`` continues the run; returns a JSON-ready summary. The pieces
(:class:`SimulatedSystem`, :class:`TrialLog`, :func:`initial_trials`,
:func:`learning_iterations`) are reused by the A-PILCO experiment.
"""

from __future__ import annotations

import json
import logging
import platform
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ros2_pilco import __version__
from ros2_pilco.core.gp import GPHyper, GPPosterior
from ros2_pilco.core.persistence import (ArtifactError, DirectoryLock, Journal, load_artifact, load_dataset,
                                         save_artifact, save_dataset)
from ros2_pilco.core.pilco import (PilcoSession, Verdict, fresh_starts_note, handover_index, judge_relearned,
                                    measurement_noise)
from ros2_pilco.core.plants import plant_from_settings, rollout_trial
from ros2_pilco.core.policy import Policy
from ros2_pilco.core.scenario import Scenario

log = logging.getLogger(__name__)

PolicyFn = Callable[[np.ndarray, float], np.ndarray]
TRIAL_JOURNAL = "trials.jsonl"  # one record per trial, appended after the trial's artefacts
# settings a resumed run may change: how long it goes on, not what it learns
RESUMABLE_CHANGES = (("learning", "max_trials"), ("learning", "stop_when_solved"))


class SimulatedSystem:
    """The scenario's plant with its measurement noise, run trial by trial on one clock."""

    def __init__(self, scn: Scenario, rng: np.random.Generator, schedule: Any = None) -> None:
        self.scn = scn
        self.rng = rng
        p = scn.plant
        self.plant = plant_from_settings(p.model, dict(p.params), p.state_names, p.control_dim, p.name)
        self.noise, self.schedule = measurement_noise(scn)
        if schedule is not None:
            self.schedule = schedule
        self.clock = 0.0  # simulated seconds of interaction so far (the σ schedule runs on it)

    def sigma(self) -> float:
        """Measurement-noise σ in force now."""
        return float(self.schedule.sigma_at(self.clock)) if self.schedule is not None else float(self.scn.noise.std)

    def run(self, policy_fn: PolicyFn, horizon: int | None = None) -> dict[str, np.ndarray]:
        """One trial from x0 ~ N(μ0, Σ0) of ``horizon`` steps (default H)."""
        scn = self.scn
        x0 = self.rng.multivariate_normal(scn.initial_state.mu0, scn.initial_state.sigma0)
        h = scn.horizon if horizon is None else horizon
        out = rollout_trial(self.plant, policy_fn, x0, h, scn.dt, self.noise, self.rng, t0=self.clock,
                            schedule=self.schedule)
        self.clock += h * scn.dt
        return out


class TrialLog:
    """Per-trial records, one progress line each, artefacts saved after every trial.

    With ``journal`` (the journal's header meta; needs ``out``) each record is also appended
    to ``out/trials.jsonl`` after the artefacts, so the journal never names a trial the
    dataset lacks. A new log replaces an old journal (as it replaces the artefacts);
    :meth:`resumed` continues one.
    """

    def __init__(self, progress: Callable[[str], None], out: Path | None, meta: dict[str, Any],
                 journal: dict[str, Any] | None = None) -> None:
        self.records: list[dict[str, Any]] = []
        self.progress = progress
        self.out = out
        self.meta = meta
        self.journal: Journal | None = None
        self._t0 = time.perf_counter()  # elapsed_seconds of each record counts from here (+ earlier runs)
        self._elapsed_before = 0.0
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            if journal is not None:
                (out / TRIAL_JOURNAL).unlink(missing_ok=True)
                self.journal = Journal(out / TRIAL_JOURNAL, journal)

    @classmethod
    def resumed(cls, progress: Callable[[str], None], out: Path, journal: Journal,
                records: list[dict[str, Any]]) -> TrialLog:
        """A log continuing ``journal`` (whose complete ``records`` are given)."""
        meta = journal.header["meta"]
        log_ = cls(progress, out, {"scenario": meta.get("scenario"), "seed": meta.get("seed")})
        log_.journal, log_.records = journal, list(records)
        log_._elapsed_before = float(records[-1].get("elapsed_seconds", 0.0)) if records else 0.0
        return log_

    @property
    def elapsed(self) -> float:
        """Wall seconds of the run so far, earlier (resumed) invocations included."""
        return self._elapsed_before + time.perf_counter() - self._t0

    def record(self, session: PilcoSession, kind: str, traj: dict[str, np.ndarray], model: dict | None = None,
               policy: dict | None = None, **extra: Any) -> dict[str, Any]:
        cost = session.trial_cost(traj["states_true"])
        solved = session.is_solved(traj["states_true"])
        session.add_trial(traj["observations"], traj["actions"], kind)
        rec = {"trial": len(self.records), "kind": kind, "data_points": session.dataset.n,
               "model_seconds": (model or {}).get("seconds", 0.0), "policy_seconds": (policy or {}).get("seconds", 0.0),
               "total_cost": cost, "solved": solved, "time": float(traj["times"][0]), "sigma_pi": session.sigma_pi,
               **extra}
        if policy is not None:
            rec.update(predicted_cost=policy["predicted_cost"], policy_iterations=policy.get("iterations"),
                       policy_restarts=policy.get("restarts", 0), policy_explored=policy.get("explored", False),
                       policy_fresh_starts=policy.get("fresh_starts", 0),
                       policy_fresh=session.trials[-1]["fresh"])  # as the session counts it (stalled())
        if model is not None:
            rec.update(gp_points=model["points"])
        rec["elapsed_seconds"] = self.elapsed
        self.records.append(rec)
        if self.out is not None:  # saved before the progress line: a printed trial is on disk
            save_dataset(self.out / "dataset.npz", session.dataset, self.meta)
            save_policy_and_model(session, self.out, rec["trial"])
        if self.journal is not None:
            self.journal.append(rec)
        pred = f"  predicted {rec['predicted_cost']:7.3f}" if "predicted_cost" in rec else ""
        pred += fresh_starts_note(rec.get("policy_fresh_starts", 0), rec.get("policy_fresh", False))
        if rec.get("policy_restarts"):
            pred += f" (after {rec['policy_restarts']} restart(s){', exploring' if rec.get('policy_explored') else ''})"
        self.progress(f"trial {rec['trial']:2d} [{kind:6s}] data {rec['data_points']:4d}  "
                      f"model {rec['model_seconds']:6.1f} s  policy {rec['policy_seconds']:6.1f} s  "
                      f"cost {cost:7.3f}{pred}  solved {'yes' if solved else 'no'}")
        return rec


def save_policy_and_model(session: PilcoSession, out: Path, trial: int) -> None:
    arrays, meta = session.policy.to_arrays()
    save_artifact(out / "policy.npz", "policy", arrays, dict(meta, trial=trial))
    if session.model is not None:
        arrays, meta = session.model_arrays()
        save_artifact(out / "model.npz", "gp_model", arrays, dict(meta, trial=trial))


def load_model(path: Path) -> GPPosterior:
    """The GP model of a ``gp_model`` artefact (as :func:`save_policy_and_model` writes it)."""
    a, _ = load_artifact(path, "gp_model")
    return GPPosterior(a["X"], a["beta"], a.get("iK"), a["log_ell"], a["log_sf"], a["log_sn"])


def initial_trials(session: PilcoSession, system: SimulatedSystem, log_: TrialLog, *, random: int,
                   warm_start: int = 0, warm_policy: Policy | None = None) -> None:
    """Warm-start trials with the policy at hand (Section 7-3), then random-input trials.

    ``warm_policy`` (default: the session's policy) is the controller *as it was learned*: a
    GP controller re-parametrised with a new σ_ε,π is a different function (Eq. (3-49)).
    """
    warm = session.policy if warm_policy is None else warm_policy
    for _ in range(warm_start):
        log_.record(session, "warm", system.run(lambda y, t: warm.action(y)))
    for _ in range(random):
        log_.record(session, "random", system.run(lambda y, t: session.random_action()))


def collect_random(session: PilcoSession, system: SimulatedSystem, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random-input trials until the dataset holds ``n`` transitions; the first n GP training pairs."""
    while session.dataset.n < n:
        traj = system.run(lambda y, t: session.random_action())
        session.add_trial(traj["observations"], traj["actions"], "random")
    X, Y = session.dataset.training_data(session.layout.angle_idx)
    return X[:n], Y[:n]


def learning_iterations(session: PilcoSession, system: SimulatedSystem, log_: TrialLog, n_iter: int, *,
                        stop_when_solved: bool = False, old_costs: Sequence[float] = (),
                        confirm_trials: int = 0) -> list[tuple[Verdict, Policy]]:
    """Algorithm 3.1 steps 2-4, ``n_iter`` times; returns each new policy with its verdict.

    Each policy is applied and judged by ``judge_relearned``: one trial, or in a relearning
    session (``old_costs``: the old policy's warm-start costs) up to ``confirm_trials`` more.
    """
    tried = []
    for _ in range(n_iter):
        m = session.train_model()
        p = session.optimise_policy(relearning=bool(old_costs))

        def run_trial(kind: str) -> tuple[bool, float]:
            timing = (m, p) if kind == "policy" else (None, None)  # learning time goes on the policy trial
            rec = log_.record(session, kind, system.run(lambda y, t: session.policy.action(y)), *timing)
            return bool(rec["solved"]), float(rec["total_cost"])

        verdict = judge_relearned(run_trial, old_costs, confirm_trials)
        tried.append((verdict, session.policy))
        if stop_when_solved and verdict.success:
            break
    return tried


def relearning_iterations(session: PilcoSession, system: SimulatedSystem, log_: TrialLog, n_iter: int,
                          old_costs: Sequence[float], confirm_trials: int = 0,
                          old_policy: Policy | None = None) -> int | None:
    """``n_iter`` learning iterations of a relearning session (Section 7-3), ending with the
    policy the learner node hands over: each new policy is judged against the old policy's
    warm-start costs ``old_costs`` (with up to ``confirm_trials`` confirmation trials), then
    ``handover_index`` picks one. Returns that iteration's index; None: none run, or none beat
    the old policy, and the session goes on with ``old_policy`` (the controller as learned,
    which the warm-start trials ran) when given."""
    tried = learning_iterations(session, system, log_, n_iter, old_costs=old_costs, confirm_trials=confirm_trials)
    pick = handover_index([v for v, _ in tried], relearning=bool(old_costs))
    if pick is not None:
        session.policy = tried[pick][1]
    elif tried and old_policy is not None:
        session.policy = old_policy
    return pick


def summarise(scn: Scenario, seed: int, records: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    policy_recs = [r for r in records if r["kind"] == "policy"]
    solved = [r["trial"] for r in policy_recs if r["solved"]]
    return {
        "scenario": scn.name, "seed": seed, "versions": {"ros2_pilco": __version__, **versions()},
        "trials": records, "costs": [r["total_cost"] for r in records],
        "solved": bool(solved), "first_solved_trial": solved[0] if solved else None,
        "interaction_seconds_to_solve": (solved[0] + 1) * scn.horizon * scn.dt if solved else None,
        "best_cost": min((r["total_cost"] for r in policy_recs), default=None),
        "wall_seconds": wall,
        "mean_iteration_seconds": float(np.mean([r["model_seconds"] + r["policy_seconds"] for r in policy_recs]))
        if policy_recs else None,
        "settings": scn.to_dict(),
    }


def learn(scn: Scenario, *, seed: int, trials: int | None = None, out: Path | None = None,
          progress: Callable[[str], None] = lambda s: None, system_cls: type[SimulatedSystem] = SimulatedSystem,
          resume: bool = False) -> tuple[PilcoSession, SimulatedSystem, TrialLog]:
    """Algorithm 3.1 for ``trials`` learning iterations (default: the scenario's max_trials),
    seeded from ``seed``; returns the session, the simulated system and the trial log.

    ``resume``: continue the run journalled in ``out`` (:func:`resume_run`) up to ``trials``
    learning iterations in all.
    """
    if out is None:
        if resume:
            raise ValueError("resume needs the output directory of the run to continue")
        return _learn(scn, seed, trials, out, progress, system_cls, resume)
    with DirectoryLock(out):  # one writer per run directory
        return _learn(scn, seed, trials, out, progress, system_cls, resume)


def _learn(scn: Scenario, seed: int, trials: int | None, out: Path | None, progress: Callable[[str], None],
           system_cls: type[SimulatedSystem], resume: bool) -> tuple[PilcoSession, SimulatedSystem, TrialLog]:
    n_iter = scn.learning.max_trials if trials is None else int(trials)
    if resume:
        assert out is not None
        session, system, log_ = resume_run(scn, seed, out, progress, system_cls)
    else:
        rng = np.random.default_rng(seed)
        session = PilcoSession(scn, rng=rng)
        system = system_cls(scn, np.random.default_rng(rng.integers(2**63)))
        log_ = TrialLog(progress, out, {"scenario": scn.name, "seed": seed},
                        journal={"scenario": scn.name, "seed": seed, "settings": scn.to_dict()})
    done = [r for r in log_.records if r["kind"] == "policy"]
    missing_random = scn.learning.initial_random_trials - sum(r["kind"] == "random" for r in log_.records)
    initial_trials(session, system, log_, random=max(0, missing_random) if not done else 0)
    if scn.learning.stop_when_solved and any(r["solved"] for r in done):
        n_iter = len(done)
    learning_iterations(session, system, log_, max(0, n_iter - len(done)),
                        stop_when_solved=scn.learning.stop_when_solved)
    return session, system, log_


def resume_run(scn: Scenario, seed: int, out: Path, progress: Callable[[str], None] = lambda s: None,
               system_cls: type[SimulatedSystem] = SimulatedSystem) -> tuple[PilcoSession, SimulatedSystem, TrialLog]:
    """Session, system and log of the run journalled in ``out``, ready to go on learning.

    The journal's trials are replayed from ``dataset.npz`` (a trial saved there but not yet
    journalled, from a crash between the two, is dropped); the policy is ``policy.npz`` and the
    GP hyper-parameters, the warm start of the next training, come from ``model.npz``. The
    scenario (but for ``max_trials`` and ``stop_when_solved``) and the seed must be the run's.
    The continuation draws new random numbers (seeded from ``seed`` and the trial count), so it
    is not bit-identical to an uninterrupted run.
    """
    path = out / TRIAL_JOURNAL
    if not path.exists():
        raise FileNotFoundError(f"nothing to resume in {out}: no {TRIAL_JOURNAL} (start the run without resume)")
    journal = Journal(path)
    meta, records = journal.header["meta"], journal.replay()
    if meta.get("seed") != seed:
        raise ValueError(f"{path}: the run used seed {meta.get('seed')}, not {seed}")
    recorded = meta.get("settings", {})
    changed = changed_settings(recorded, json.loads(json.dumps(scn.to_dict())))
    if changed:
        unknown = [k for k in changed if not _has_key(recorded, k)]
        older = (f" ({', '.join(unknown)}: not in the run's settings; an earlier version of ros2_pilco, "
                 f"without them, wrote it, and this one cannot continue it as it was)") if unknown else ""
        raise ValueError(f"{path}: the run used other settings for {', '.join(changed)}{older}; resume it with "
                         f"its own scenario (only {', '.join('.'.join(k) for k in RESUMABLE_CHANGES)} may change)")
    dataset, _ = load_dataset(out / "dataset.npz") if records else (None, None)
    ids = list(dataset.trial_ids) if dataset is not None else []
    if len(ids) < len(records):
        raise ArtifactError(f"{out / 'dataset.npz'}: holds {len(ids)} trials, the journal {len(records)}")
    if len(ids) > len(records):
        log.warning("%s: dropping %d trial(s) saved after the last journal record", out, len(ids) - len(records))
    rng = np.random.default_rng([seed, len(records)])
    policy = Policy.from_arrays(*load_artifact(out / "policy.npz", "policy")) if records else None
    session = PilcoSession(scn, rng=rng, policy=policy)
    for rec, tid in zip(records, ids):
        session.add_trial(*dataset.trial_observations(tid), rec["kind"], fresh=rec.get("policy_fresh", False))
    if (out / "model.npz").exists() and records:
        m = load_model(out / "model.npz")
        session.hyper = GPHyper(m.log_ell, m.log_sf, m.log_sn)
    system = system_cls(scn, np.random.default_rng([seed, len(records), 1]))
    system.clock = session.dataset.n * scn.dt
    log_ = TrialLog.resumed(progress, out, journal, records)
    progress(f"resuming {out}: {len(records)} trials done, data {session.dataset.n}")
    return session, system, log_


def _has_key(settings: dict[str, Any], dotted: str) -> bool:
    node: Any = settings
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def changed_settings(before: dict[str, Any], now: dict[str, Any], _path: tuple[str, ...] = ()) -> list[str]:
    """Dotted keys whose value differs between two scenario dicts, except RESUMABLE_CHANGES
    (matched on the full path) and the top-level free-text description."""
    out = []
    for key in sorted(set(before) | set(now)):
        path, a, b = (*_path, key), before.get(key), now.get(key)
        if path in RESUMABLE_CHANGES or path == ("description",):
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += changed_settings(a, b, path)
        elif a != b:
            out.append(".".join(path))
    return out


def run_learning(scn: Scenario, *, seed: int, trials: int | None = None, out: Path | None = None,
                 progress: Callable[[str], None] = lambda s: None, resume: bool = False) -> dict[str, Any]:
    """Run Algorithm 3.1 (:func:`learn`) and summarise it for ``summary.json``; the wall time
    includes the earlier invocations of a resumed run."""
    _, _, log_ = learn(scn, seed=seed, trials=trials, out=out, progress=progress, resume=resume)
    return summarise(scn, seed, log_.records, log_.elapsed)


def cpu_description(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The processor model and its widest vector extension (from Linux's ``cpuinfo``; else what
    :mod:`platform` says). With the same package versions a seed gave different runs on two
    machines, most likely through the kernels BLAS and XLA pick for the processor (docs/results.md)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return platform.processor() or platform.machine() or "unknown"
    first = text.split("\n\n", 1)[0].splitlines()  # the first processor's block
    fields = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in first if ":" in line)}
    name = " ".join(fields.get("model name", "").split())
    flags = set(fields.get("flags", fields.get("Features", "")).split())
    simd = next((f for f in ("avx512f", "avx2", "avx", "sse4_2", "asimd", "neon") if f in flags), "")
    return ", ".join(v for v in (name or platform.machine(), simd) if v) or "unknown"


def versions() -> dict[str, str]:
    """The interpreter, numerical packages and processor a seeded run's figures depend on."""
    import scipy

    out = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
           "cpu": cpu_description()}
    try:
        import jax

        out["jax"] = jax.__version__
    except ImportError:  # pragma: no cover - jax is an optional extra
        pass
    return out

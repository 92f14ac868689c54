"""``ros2-pilco learn``: one learning session (Algorithm 3.1) against the simulated plant.

The session is :class:`~ros2_pilco.core.learning.runner.SessionRunner`'s; this module gives
it the simulator as its world and :class:`TrialLog` as its hooks. The log writes the dataset,
model and policy artefacts and a journal of trial records (``trials.jsonl``) after every
trial, so a crash loses at most the current iteration and ``learn(..., resume=True)``
continues the run; :func:`run_learning` returns a JSON-ready summary.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ros2_pilco import __version__
from ros2_pilco.core.config.scenario import Scenario, without_neutral_defaults
from ros2_pilco.core.gp.model import GPHyper, GPPosterior, posterior_from_arrays
from ros2_pilco.core.learning.progress import MultiHooks
from ros2_pilco.core.learning.runner import (
    DoneTrial,
    Outcome,
    SessionHooks,
    SessionRequest,
    SessionRunner,
    SessionSettings,
    SessionStart,
    Trial,
    describe_trial,
)
from ros2_pilco.core.learning.session import PilcoSession, initial_policy
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.sim.system import SimulatedSystem
from ros2_pilco.core.storage.persistence import (
    ArtifactError,
    DirectoryLock,
    Journal,
    load_artifact,
    load_dataset,
    save_artifact,
    save_dataset,
)
from ros2_pilco.core.storage.provenance import versions

log = logging.getLogger(__name__)

TRIAL_JOURNAL = "trials.jsonl"  # one record per trial, appended after the trial's artefacts
# settings a resumed run may change: how long it goes on, not what it learns
RESUMABLE_CHANGES = (("learning", "max_trials"), ("learning", "stop_when_solved"))
Progress = Callable[[str], None]


class TrialLog(SessionHooks):
    """Per-trial records over a whole run (its sessions and operation), a line each, and
    artefacts saved after every trial.

    Records are numbered over the log (``trial``), with ``session_trial`` their number in
    their session. With ``journal`` (the journal's header meta; needs ``out``) each record
    is also appended to ``out/trials.jsonl`` after the artefacts, so the journal never names
    a trial the dataset lacks. A new log replaces an old journal (as it replaces the
    artefacts); :meth:`resumed` continues one.
    """

    def __init__(self, progress: Progress, out: Path | None, meta: dict[str, Any],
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
    def resumed(cls, progress: Progress, out: Path, journal: Journal, records: list[dict[str, Any]]) -> TrialLog:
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

    # -- hooks ---------------------------------------------------------------------------
    def trial(self, number: int, record: dict[str, Any], trial: Trial, pilco: PilcoSession | None) -> None:
        rec = dict(record, trial=len(self.records), session_trial=record["trial"], session=number)
        self._append(rec, pilco)

    def policy(self, number: int, tag: str, policy: Policy, info: dict[str, Any]) -> None:
        if tag == "final" and self.out is not None:  # the policy to operate with
            save_policy(self.out / "policy.npz", policy, len(self.records) - 1)

    def ended(self, outcome: Outcome) -> None:
        trial = next((r["trial"] for r in self.records if r.get("session") == outcome.number
                      and r.get("session_trial") == outcome.handover_trial), None)
        using = f"the policy of trial {trial}" if trial is not None else "the policy at hand"
        self.progress(f"session {outcome.number} ended ({outcome.result}): operating with {using}")

    # -- operation (adapt) ----------------------------------------------------------------
    def operation(self, pilco: PilcoSession, traj: dict[str, np.ndarray], **extra: Any) -> dict[str, Any]:
        """Record a trial of operation with the session's policy (not learning data)."""
        cost, solved = pilco.trial_cost(traj["states_true"]), pilco.is_solved(traj["states_true"])
        rec = {"trial": len(self.records), "kind": "operate", "steps": int(traj["actions"].shape[0]),
               "data_points": pilco.dataset.n, "model_seconds": 0.0, "policy_seconds": 0.0, "total_cost": cost,
               "solved": solved, "sigma_pi": pilco.sigma_pi, "time": float(traj["times"][0]),
               "true_sigma": float(traj["noise_sigma"][-1, 0]), **extra}
        self._append(rec, None)
        return rec

    def _append(self, rec: dict[str, Any], pilco: PilcoSession | None) -> None:
        rec["elapsed_seconds"] = self.elapsed
        self.records.append(rec)
        if self.out is not None and pilco is not None:  # saved before the progress line: a printed trial is on disk
            save_dataset(self.out / "dataset.npz", pilco.dataset, self.meta)
            save_policy_and_model(pilco, self.out, rec["trial"])
        if self.journal is not None:
            self.journal.append(rec)
        self.progress(describe_trial(rec))


def save_policy(path: Path, policy: Policy, trial: int) -> None:
    arrays, meta = policy.to_arrays()
    save_artifact(path, "policy", arrays, dict(meta, trial=trial))


def save_policy_and_model(session: PilcoSession, out: Path, trial: int) -> None:
    save_policy(out / "policy.npz", session.policy, trial)
    if session.model is not None:
        arrays, meta = session.model_arrays()
        save_artifact(out / "model.npz", "gp_model", arrays, dict(meta, trial=trial))


def load_model(path: Path) -> GPPosterior:
    """The GP model of a ``gp_model`` artefact (as :func:`save_policy_and_model` writes it)."""
    return posterior_from_arrays(load_artifact(path, "gp_model")[0])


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
          progress: Progress = lambda s: None, system_cls: type[SimulatedSystem] = SimulatedSystem,
          resume: bool = False, hooks: SessionHooks | None = None,
          ) -> tuple[PilcoSession, SimulatedSystem, TrialLog]:
    """One learning session of ``trials`` policy trials (default: the scenario's max_trials),
    seeded from ``seed``; returns the session (its policy: the one handed over), the
    simulated system and the trial log.

    ``resume``: continue the run journalled in ``out`` (:func:`resume_run`) up to ``trials``
    policy trials in all. ``hooks``: more hooks for the session (e.g. a progress display).
    """
    if out is None:
        if resume:
            raise ValueError("resume needs the output directory of the run to continue")
        return _learn(scn, seed, trials, out, progress, system_cls, resume, hooks)
    with DirectoryLock(out):  # one writer per run directory
        return _learn(scn, seed, trials, out, progress, system_cls, resume, hooks)


def _learn(scn: Scenario, seed: int, trials: int | None, out: Path | None, progress: Progress,
           system_cls: type[SimulatedSystem], resume: bool, hooks: SessionHooks | None,
           ) -> tuple[PilcoSession, SimulatedSystem, TrialLog]:
    settings = SessionSettings.from_scenario(scn, **({} if trials is None else {"max_trials": int(trials)}))
    if resume:
        assert out is not None
        rng, system, log_, start, done = resume_run(scn, seed, out, progress, system_cls)
    else:
        rng = np.random.default_rng(seed)
        start = SessionStart(search_from=initial_policy(scn, rng))  # Eq. (4-1), before the plant's seed
        system = system_cls(scn, np.random.default_rng(rng.integers(2**63)))
        log_ = TrialLog(progress, out, {"scenario": scn.name, "seed": seed},
                        journal={"scenario": scn.name, "seed": seed, "settings": scn.to_dict()})
        done = []
    outcome = SessionRunner(scn, system, MultiHooks(log_, hooks) if hooks else log_, settings).run(
        1, SessionRequest(), start, rng, done)
    assert outcome.pilco is not None
    return outcome.pilco, system, log_


def resume_run(scn: Scenario, seed: int, out: Path, progress: Progress = lambda s: None,
               system_cls: type[SimulatedSystem] = SimulatedSystem,
               ) -> tuple[np.random.Generator, SimulatedSystem, TrialLog, SessionStart, list[DoneTrial]]:
    """Generator, system, log, start and the trials done of the run journalled in ``out``,
    ready for the runner to go on learning.

    The journal's trials are replayed from ``dataset.npz`` (a trial saved there but not yet
    journalled, from a crash between the two, is dropped); the search continues from
    ``policy.npz`` and the GP hyper-parameters, the warm start of the next training, come
    from ``model.npz``. The scenario (but for ``max_trials`` and ``stop_when_solved``) and
    the seed must be the run's. The continuation draws new random numbers (seeded from
    ``seed`` and the trial count), so it is not bit-identical to an uninterrupted run.
    """
    path = out / TRIAL_JOURNAL
    if not path.exists():
        raise FileNotFoundError(f"nothing to resume in {out}: no {TRIAL_JOURNAL} (start the run without resume)")
    journal = Journal(path)
    meta, records = journal.header["meta"], journal.replay()
    if meta.get("seed") != seed:
        raise ValueError(f"{path}: the run used seed {meta.get('seed')}, not {seed}")
    recorded = meta.get("settings", {})
    changed = changed_settings(without_neutral_defaults(recorded),
                               without_neutral_defaults(json.loads(json.dumps(scn.to_dict()))))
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
    start = SessionStart(search_from=policy if policy is not None else initial_policy(scn, rng))
    if (out / "model.npz").exists() and records:
        m = load_model(out / "model.npz")
        start.hyper = GPHyper(m.log_ell, m.log_sf, m.log_sn)
    done = [DoneTrial(rec["kind"], *dataset.trial_observations(tid), cost=float(rec["total_cost"]),
                      solved=bool(rec["solved"]), fresh=bool(rec.get("policy_fresh", False)))
            for rec, tid in zip(records, ids)]
    system = system_cls(scn, np.random.default_rng([seed, len(records), 1]))
    system.clock = sum(int(rec.get("steps", scn.horizon)) for rec in records) * scn.dt
    log_ = TrialLog.resumed(progress, out, journal, records)
    progress(f"resuming {out}: {len(records)} trials done, data {sum(len(d.actions) for d in done)}")
    return rng, system, log_, start, done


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
                 progress: Progress = lambda s: None, resume: bool = False,
                 hooks: SessionHooks | None = None) -> dict[str, Any]:
    """Run one learning session (:func:`learn`) and summarise it for ``summary.json``; the
    wall time includes the earlier invocations of a resumed run."""
    _, _, log_ = learn(scn, seed=seed, trials=trials, out=out, progress=progress, resume=resume, hooks=hooks)
    return summarise(scn, seed, log_.records, log_.elapsed)

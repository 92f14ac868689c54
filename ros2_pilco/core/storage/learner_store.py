"""The learner's data directory: one journal of samples and events, and artefacts.

``<data_dir>/journal.jsonl`` (:class:`~ros2_pilco.core.storage.persistence.Journal`) holds
every recorded sample and the session events (``session_start``, ``trial``, ``policy``,
``model``, ``session_end``); every completed trial is an atomic dataset artefact under
``trials/``, every policy and model an artefact under ``policies/`` and ``models/``. The
directory has one writer (a :class:`DirectoryLock`). :meth:`LearnerStore.resume_state`
replays the journal into what a restarted learner needs to go on.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ros2_pilco.core.gp.model import GPPosterior, posterior_from_arrays
from ros2_pilco.core.learning.runner import DoneTrial
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.prediction.features import StateLayout
from ros2_pilco.core.storage.dataset import Dataset
from ros2_pilco.core.storage.persistence import (
    ArtifactError,
    DirectoryLock,
    Journal,
    load_artifact,
    load_dataset,
    save_artifact,
    save_dataset,
)


@dataclass
class ResumeState:
    """What the journal says about the latest session."""

    samples: int = 0
    session: int = 0
    config: dict[str, Any] = field(default_factory=dict)
    trials: list[dict[str, Any]] = field(default_factory=list)
    policies: list[dict[str, Any]] = field(default_factory=list)
    models: list[dict[str, Any]] = field(default_factory=list)
    ended: dict[str, Any] | None = None


def replay(records: list[dict[str, Any]]) -> ResumeState:
    st = ResumeState()
    for r in records:
        t = r.get("type")
        if t == "sample":
            st.samples += 1
        elif t == "session_start":
            st = ResumeState(samples=st.samples, session=int(r["session"]), config=r)
        elif t in ("trial", "policy", "model") and r.get("session") == st.session:
            {"trial": st.trials, "policy": st.policies, "model": st.models}[t].append(r)
        elif t == "session_end" and r.get("session") == st.session:
            st.ended = r
    return st


def load_trial(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(observations [H+1, D], actions [H, F], meta) of a trial artefact."""
    ds, meta = load_dataset(path)
    if ds.num_trials != 1:
        raise ArtifactError(f"{path}: a trial file holds one trial, this one {ds.num_trials}")
    return (*ds.trial_observations(ds.trial_ids[0]), meta)


class LearnerStore:
    """The data directory of one learner (locked for its lifetime; :meth:`close` releases it).

    ``meta``: the system the data describes (``state_dim``, ``control_dim``, ``dt`` must
    match an existing journal's, else :class:`ArtifactError`). Samples are appended in
    batches of ``batch`` (1: every sample is durable at once); events flush the batch first.
    """

    def __init__(self, root: Path, meta: dict[str, Any], batch: int = 1) -> None:
        self.root = root
        self.lock = DirectoryLock(root)
        for sub in ("trials", "policies", "models"):
            (root / sub).mkdir(parents=True, exist_ok=True)
        self.journal = Journal(root / "journal.jsonl", meta)
        old = self.journal.header.get("meta", {})
        if any(old.get(k) != meta[k] for k in ("state_dim", "control_dim", "dt")):
            self.lock.release()
            raise ArtifactError(f"{root} holds data of another system ({old}); use another one")
        self.batch_size = int(batch)
        self._batch: list[dict[str, Any]] = []
        self._lock = threading.Lock()

    # -- journal ------------------------------------------------------------------------
    def resume_state(self) -> ResumeState:
        return replay(self.journal.replay())

    def sample(self, stamp_ns: int, state: Any, effort: Any) -> None:
        rec = {"type": "sample", "stamp_ns": stamp_ns, "y": state, "u": [] if effort is None else effort}
        with self._lock:
            self._batch.append(rec)
            if len(self._batch) >= self.batch_size:
                self._flush()

    def event(self, record: dict[str, Any]) -> None:
        with self._lock:
            self._flush()
            self.journal.append(dict(record, wall_time=time.time()))

    def flush(self) -> None:
        with self._lock:
            self._flush()

    def _flush(self) -> None:
        if self._batch:
            self.journal.append_many(self._batch)
            self._batch = []

    # -- artefacts ------------------------------------------------------------------------
    def save_trial(self, session: int, trial: int, kind: str, obs: np.ndarray, actions: np.ndarray, dt: float,
                   meta: dict[str, Any]) -> str:
        """One trial (observations [H+1, D], actions [H, F]) as an atomic dataset artefact."""
        path = f"trials/s{session:03d}_t{trial:03d}_{kind}.npz"
        ds = Dataset(obs.shape[1], actions.shape[1], dt)
        ds.add_trial(obs, actions)
        save_dataset(self.root / path, ds, meta)
        return path

    def load_trial(self, path: str) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        return load_trial(self.root / path)

    def save_policy(self, session: int, tag: str, policy: Policy, after: int, **extra: Any) -> None:
        arrays, meta = policy.to_arrays()
        path = f"policies/s{session:03d}_{tag}.npz"
        save_artifact(self.root / path, "policy", arrays, dict(meta, session=session, after_trials=after))
        self.event({"type": "policy", "session": session, "tag": tag, "after_trials": after, "artifact": path,
                    **{k: v for k, v in extra.items() if v is None or math.isfinite(v)}})

    def load_policy(self, rec: dict[str, Any]) -> Policy:
        return Policy.from_arrays(*load_artifact(self.root / rec["artifact"], "policy"))

    def save_model(self, session: int, tag: str, arrays: dict[str, np.ndarray], meta: dict[str, Any], after: int,
                   seconds: float = 0.0) -> None:
        path = f"models/s{session:03d}_{tag}.npz"
        save_artifact(self.root / path, "gp_model", arrays, dict(meta, session=session, after_trials=after))
        self.event({"type": "model", "session": session, "after_trials": after, "artifact": path,
                    "seconds": seconds, "points": int(arrays["X"].shape[0])})

    def load_model(self, rec: dict[str, Any]) -> tuple[GPPosterior, StateLayout, dict[str, np.ndarray],
                                                       dict[str, Any]]:
        """(posterior, layout, arrays, meta) of a journalled model."""
        arrays, meta = load_artifact(self.root / rec["artifact"], "gp_model")
        lay = StateLayout(int(meta["state_dim"]), tuple(meta["angle_idx"]))
        return posterior_from_arrays(arrays), lay, arrays, meta

    # -- sessions ---------------------------------------------------------------------------
    def done_trials(self, state: ResumeState) -> list[DoneTrial]:
        """The latest session's journalled trials, for the runner to replay."""
        out = []
        for t in state.trials:
            obs, act, _ = self.load_trial(t["artifact"])
            out.append(DoneTrial(t["kind"], obs, act, cost=float(t["cost"]), solved=bool(t.get("solved")),
                                 fresh=bool(t.get("fresh", False)), sigma_estimate=t.get("sigma_estimate")))
        return out

    def earlier_data(self, session: int, state_dim: int, control_dim: int, dt: float) -> Dataset:
        """The trials (no variance trials) sessions before ``session`` recorded, in order, as one dataset."""
        ds = Dataset(state_dim, control_dim, dt)
        for r in self.journal.replay():  # complete lines only: the recorder may be appending
            if r.get("type") == "trial" and int(r.get("session", session)) < session and r.get("kind") != "variance":
                obs, act, _ = self.load_trial(r["artifact"])
                ds.add_trial(obs, act)
        return ds

    def close(self) -> None:
        self.flush()
        self.lock.release()

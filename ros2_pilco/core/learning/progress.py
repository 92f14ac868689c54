"""How far a learning session has come and how long it will take: one estimate for the learner's
status, its Relearn feedback and the terminal's progress bars."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from ros2_pilco.core.learning.runner import (
    DoneTrial,
    Outcome,
    SessionHooks,
    SessionRequest,
    SessionSettings,
    SessionStart,
    Trial,
)
from ros2_pilco.core.policy.search import SearchProgress

NAN = float("nan")


@dataclass
class SessionProgress:
    """A session's progress, kept up to date by :class:`ProgressHooks`.

    ``eta_seconds`` estimates the wall seconds left of the session: what is left of the
    running policy search at its pace so far, plus the learning iterations still to come at
    the mean wall time of those done (model training, search and trial). Unknown (NaN) until
    the first iteration is done or a search reports its pace.
    """

    session: int = 0
    phase: str = "idle"
    trial: int = 0  # the session's trials so far
    policy_trials: int = 0
    max_trials: int = 0
    iteration: int = 0  # of the running policy search
    max_iterations: int = 0
    best_cost: float = NAN  # the running search's lowest predicted cost
    search_eta: float = NAN
    costs: list[float] = field(default_factory=list)
    iteration_seconds: list[float] = field(default_factory=list)
    _iteration_start: float | None = None

    @classmethod
    def resumed(cls, session: int, phase: str, max_trials: int,
                trials: Sequence[tuple[str, float]]) -> SessionProgress:
        """The progress of a session with these journalled ``(kind, cost)`` trials."""
        return cls(session=session, phase=phase, max_trials=max_trials, trial=len(trials),
                   costs=[c for k, c in trials if k != "variance"], policy_trials=sum(k == "policy" for k, _ in trials))

    @property
    def eta_seconds(self) -> float:
        left = max(0, self.max_trials - self.policy_trials)
        per = sum(self.iteration_seconds) / len(self.iteration_seconds) if self.iteration_seconds else NAN
        if self.phase == "optimising_policy":
            rest = self.search_eta + (left - 1) * per if left > 1 else self.search_eta
            return rest if not math.isnan(rest) else NAN
        return left * per if left else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"session": self.session, "phase": self.phase, "trial": self.trial, "policy_trials": self.policy_trials,
                "max_trials": self.max_trials, "iteration": self.iteration, "max_iterations": self.max_iterations,
                "best_cost": self.best_cost, "eta_seconds": self.eta_seconds}


class ProgressHooks(SessionHooks):
    """Keeps a :class:`SessionProgress` and tells ``changed`` after every update."""

    def __init__(self, max_trials: int, changed: Callable[[SessionProgress], None] = lambda p: None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.progress = SessionProgress(max_trials=int(max_trials))
        self.changed = changed
        self.clock = clock

    def started(self, number: int, request: SessionRequest, start: SessionStart, settings: SessionSettings) -> None:
        self.progress = SessionProgress(session=number, phase="starting", max_trials=settings.max_trials)
        self.changed(self.progress)

    def continued(self, number: int, done: Sequence[DoneTrial], settings: SessionSettings) -> None:
        self.progress = SessionProgress.resumed(number, "starting", settings.max_trials,
                                                [(d.kind, d.cost) for d in done])
        self.changed(self.progress)

    def phase(self, number: int, phase: str, trial: int) -> None:
        p = self.progress
        p.session, p.phase, p.trial = number, phase, trial
        if phase == "training_model":
            p._iteration_start = self.clock()
        if phase != "optimising_policy":
            p.iteration, p.search_eta = 0, NAN
        self.changed(p)

    def search_progress(self, number: int, progress: SearchProgress) -> None:
        p = self.progress
        p.iteration, p.max_iterations = progress.iteration, progress.max_iterations
        p.best_cost, p.search_eta = progress.best_cost, progress.eta_seconds
        self.changed(p)

    def trial(self, number: int, record: dict[str, Any], trial: Trial, pilco: Any) -> None:
        p = self.progress
        p.trial = int(record["trial"]) + 1
        if record["kind"] != "variance":
            p.costs.append(float(record["total_cost"]))
        if record["kind"] == "policy":
            p.policy_trials += 1
            if p._iteration_start is not None:
                p.iteration_seconds.append(self.clock() - p._iteration_start)
                p._iteration_start = None
        self.changed(p)

    def ended(self, outcome: Outcome) -> None:
        self.progress.iteration, self.progress.search_eta = 0, NAN
        self.changed(self.progress)


class MultiHooks(SessionHooks):
    """Several front-end hooks in order (e.g. persistence first, then progress)."""

    def __init__(self, *hooks: SessionHooks) -> None:
        self.hooks = hooks

    def started(self, *a: Any) -> None:
        for h in self.hooks:
            h.started(*a)

    def phase(self, *a: Any) -> None:
        for h in self.hooks:
            h.phase(*a)

    def search_progress(self, *a: Any) -> None:
        for h in self.hooks:
            h.search_progress(*a)

    def continued(self, *a: Any) -> None:
        for h in self.hooks:
            h.continued(*a)

    def trial(self, *a: Any) -> None:
        for h in self.hooks:
            h.trial(*a)

    def model(self, *a: Any) -> None:
        for h in self.hooks:
            h.model(*a)

    def policy(self, *a: Any) -> None:
        for h in self.hooks:
            h.policy(*a)

    def verdict(self, *a: Any) -> None:
        for h in self.hooks:
            h.verdict(*a)

    def ended(self, *a: Any) -> None:
        for h in self.hooks:
            h.ended(*a)

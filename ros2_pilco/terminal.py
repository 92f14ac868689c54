"""Progress of long work in a terminal: a live bar with the time left (tqdm) where output is a
terminal, plain lines where it is not (a log file, CI)."""

from __future__ import annotations

import math
import sys
import time
from typing import IO, Any

PLAIN_PERIOD = 15.0  # s between plain progress lines while a policy search runs


def duration(seconds: float) -> str:
    """``1h02m``, ``3m20s``, ``45s``; ``?`` when unknown."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    s = int(round(max(0.0, seconds)))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


def describe(progress: Any) -> str:
    """One line on a session's progress (``core.learning.progress.SessionProgress``)."""
    p = progress
    text = f"session {p.session}: {p.phase.replace('_', ' ')}, policy trial {p.policy_trials}/{p.max_trials}"
    if p.phase == "optimising_policy" and p.max_iterations:
        text += f", search {p.iteration}/{p.max_iterations}, J {p.best_cost:.3f}"
    return text + f", about {duration(p.eta_seconds)} left"


class _BarDisplay:
    """A tqdm bar on ``stream`` (stderr) once there is progress to show, with lines that stay
    written above it; ``tty`` None: whether ``stream`` is a terminal."""

    def __init__(self, stream: IO[str] | None = None, tty: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.bar = None

    def line(self, text: str) -> None:
        """A line that stays (a trial's result, a finished unit)."""
        if self.bar is not None:
            self.bar.write(text, file=sys.stdout)
        else:
            print(text, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class ProgressDisplay(_BarDisplay):
    """Shows :class:`~ros2_pilco.core.learning.progress.SessionProgress` updates and keeps
    other lines (a trial's result) above the bar. ``tty`` None: whether ``stream`` is one.
    Where it is not, a plain line goes out when a policy search starts and every
    ``PLAIN_PERIOD`` while it runs, and with ``phases`` also at every change of phase (when
    no other line tells of the trials)."""

    def __init__(self, stream: IO[str] | None = None, tty: bool | None = None, phases: bool = False) -> None:
        super().__init__(stream, tty)
        self.phases = phases
        self._phase = ""
        self._last_plain = 0.0

    def update(self, progress: Any) -> None:
        if self.tty:
            self._update_bar(progress)
            return
        now = time.monotonic()
        searching = progress.phase == "optimising_policy" and progress.iteration > 0
        phase = "searching" if searching else progress.phase
        changed = phase != self._phase and (self.phases or searching)
        self._phase = phase
        if changed or (searching and now - self._last_plain >= PLAIN_PERIOD):
            self._last_plain = now
            print(describe(progress), file=self.stream, flush=True)

    def _update_bar(self, progress: Any) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=1, file=self.stream, leave=False, dynamic_ncols=True,
                            bar_format="{desc} |{bar}| {postfix}")
        searching = progress.phase == "optimising_policy" and progress.max_iterations
        self.bar.total = progress.max_iterations if searching else max(1, progress.max_trials)
        self.bar.n = progress.iteration if searching else progress.policy_trials
        self.bar.set_description_str(f"session {progress.session} {progress.phase.replace('_', ' ')}", refresh=False)
        post = f"trial {progress.policy_trials}/{progress.max_trials}"
        if searching:
            post += f", J {progress.best_cost:.3f}"
        self.bar.set_postfix_str(post + f", ETA {duration(progress.eta_seconds)}", refresh=False)
        self.bar.refresh()


class UnitsDisplay(_BarDisplay):
    """Progress of a study or sweep: called with a line (the executor's and the units' own),
    and told ``units(done, total, seconds_left)`` after every finished unit. In a terminal the
    lines scroll above a bar of units done with the time left; elsewhere only the lines go
    out (they name the units done and the time left already)."""

    def __call__(self, line: str) -> None:
        self.line(line)

    def units(self, done: int, total: int, seconds_left: float) -> None:
        if not self.tty:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, file=self.stream, leave=False, dynamic_ncols=True, desc="units",
                            bar_format="{desc} {n}/{total} |{bar}| {postfix}")
        self.bar.total, self.bar.n = total, done
        self.bar.set_postfix_str(f"ETA {duration(seconds_left)}", refresh=False)
        self.bar.refresh()

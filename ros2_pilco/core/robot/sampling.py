"""Pure logic of learning on a robot: the learning clock and sample-and-hold of the robot's
stream, settling after a reset, and whether an episode's measured initial state belongs to the
scenario's initial distribution.

No ROS here; the bridge node (``nodes/bridge.py``) wires these to topics and services.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.stats import chi2

#: Confidence of the initial-distribution test (two samples in a thousand from the right
#: distribution are flagged).
INITIAL_STATE_CONFIDENCE = 0.999


#: A timer callback this close before a sample's time takes that sample (timers fire a hair early).
TICK_MARGIN_NS = 2_000_000


def due_samples(now_ns: int, start_ns: int, dt_ns: int, last: int, max_catch_up: int) -> range:
    """Learning-clock indices k whose time ``start + k dt`` has come and that are newer than ``last``.

    A timer callback that runs late takes every sample it owes (each from the robot state held
    at that sample's own time, :class:`History`), up to the newest ``max_catch_up``; older ones
    are left out, a gap the recorder sees.
    """
    k = (int(now_ns) - int(start_ns) + TICK_MARGIN_NS) // int(dt_ns)
    return range(max(int(last) + 1, k - int(max_catch_up) + 1), k + 1)


class History:
    """Time-tagged values, oldest first; :meth:`at` holds the newest one at or before a time
    (sample-and-hold). Times never decrease (a value tagged earlier than the last is tagged
    with the last time)."""

    def __init__(self, maxlen: int) -> None:
        self._items: deque[tuple[int, Any]] = deque(maxlen=int(maxlen))

    def add(self, t_ns: int, value: Any) -> None:
        if self._items and t_ns < self._items[-1][0]:
            t_ns = self._items[-1][0]
        self._items.append((int(t_ns), value))

    def at(self, t_ns: int) -> tuple[int, Any] | None:
        """(time, value) of the newest entry at or before ``t_ns``, or None."""
        for item in reversed(self._items):
            if item[0] <= t_ns:
                return item
        return None

    def mean_over(self, t0_ns: int, t1_ns: int) -> np.ndarray | None:
        """Time average over [t0, t1] of the (numeric) value held at each instant; None if nothing
        was held at t0. A held command that changed during a control step is weighted by how
        long each value was in force."""
        start = self.at(t0_ns)
        if start is None or t1_ns <= t0_ns:
            return None if start is None else np.asarray(start[1], dtype=float)
        total = np.zeros_like(np.asarray(start[1], dtype=float))
        t, value = t0_ns, np.asarray(start[1], dtype=float)
        for ti, vi in self._items:
            if ti <= t0_ns:
                continue
            if ti >= t1_ns:
                break
            total += value * (ti - t)
            t, value = ti, np.asarray(vi, dtype=float)
        total += value * (t1_ns - t)
        return total / (t1_ns - t0_ns)

    def newest(self) -> tuple[int, Any] | None:
        return self._items[-1] if self._items else None

    def __len__(self) -> int:
        return len(self._items)


def initial_state_check(y0: np.ndarray, mu0: np.ndarray, sigma0: np.ndarray, noise_std: float,
                        confidence: float = INITIAL_STATE_CONFIDENCE) -> tuple[bool, float]:
    """(within, Mahalanobis distance) of a measured initial state y0 [D].

    A measurement of x0 ~ N(mu0, Sigma0) (Eq. 3-3) with noise N(0, sigma^2 I) (Eq. 3-2) is
    ~ N(mu0, Sigma0 + sigma^2 I); it is within the distribution when its squared distance is
    below the chi-square quantile with D degrees of freedom. A direction of zero variance
    admits only round-off.
    """
    y0, mu0 = np.asarray(y0, dtype=float), np.asarray(mu0, dtype=float)
    d = mu0.size
    cov = np.asarray(sigma0, dtype=float).reshape(d, d) + float(noise_std) ** 2 * np.eye(d)
    scale = max(1.0, float(np.max(np.abs(np.diag(cov)))))
    cov = cov + 1e-12 * scale * np.eye(d)
    r = y0 - mu0
    m2 = float(r @ np.linalg.solve(cov, r))
    if not math.isfinite(m2):
        return False, math.inf
    return m2 <= float(chi2.ppf(confidence, d)), math.sqrt(max(m2, 0.0))


class Settler:
    """Decides when a robot is at rest: over the last ``window`` samples, every checked state
    (tolerance not None) changed by at most its tolerance (max - min)."""

    def __init__(self, tolerance: Sequence[float | None], window: int) -> None:
        if window < 2:
            raise ValueError(f"window must be >= 2 samples, got {window}")
        self.tolerance = tuple(tolerance)
        self.checked = [i for i, t in enumerate(self.tolerance) if t is not None]
        if not self.checked:
            raise ValueError("settling needs a tolerance on at least one state")
        self.window = int(window)
        self.samples: deque[np.ndarray] = deque(maxlen=self.window)

    def clear(self) -> None:
        self.samples.clear()

    def add(self, y: np.ndarray) -> None:
        y = np.asarray(y, dtype=float)
        if y.shape != (len(self.tolerance),):
            raise ValueError(f"state must have {len(self.tolerance)} entries, got {y.shape}")
        self.samples.append(y)

    def spread(self) -> np.ndarray:
        """max - min of every state over the samples so far (NaN before two samples)."""
        if len(self.samples) < 2:
            return np.full(len(self.tolerance), np.nan)
        a = np.asarray(self.samples)
        return a.max(axis=0) - a.min(axis=0)

    @property
    def settled(self) -> bool:
        if len(self.samples) < self.window:
            return False
        s = self.spread()
        return all(s[i] <= self.tolerance[i] for i in self.checked)  # type: ignore[operator]

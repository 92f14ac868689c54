"""Recorded transitions ``(y_t, u_t, y_{t+1})`` per trial and the GP training data built from them.

PILCO learns from *all* data recorded so far (section 3-2, Algorithm 3.1 step 4): every trial
adds ``H`` transitions. The GP training inputs are the observed state with each angle
replaced by its sine and cosine, followed by the action (Eq. 4-11, appendix A-2), e.g. for
the cart-pole ``[x, x_dot, theta_dot, sin theta, cos theta, u]``; the targets are the
increments of *all* original states, ``Delta_t = y_{t+1} - y_t`` (Eq. 3-4).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

from ros2_pilco.core.prediction.features import StateLayout
from ros2_pilco.core.prediction.trig import check_angle_idx, wrap_to_pi


class Transitions(NamedTuple):
    """``n`` recorded transitions; row ``i`` is ``y_prev[i] --u[i]--> y_next[i]``."""

    y_prev: np.ndarray  # [n, D] observed state before the action
    u: np.ndarray  # [n, F] applied (saturated) action
    y_next: np.ndarray  # [n, D] observed state one step later
    trial_id: np.ndarray  # [n] int64
    time: np.ndarray  # [n] float64, time stamp of y_prev within its trial (s)


def input_dim(state_dim: int, control_dim: int, num_angles: int) -> int:
    """Width of a GP training input: ``(D - A) + 2 A + F``."""
    return state_dim + num_angles + control_dim


def gp_inputs(states: np.ndarray, actions: np.ndarray, angle_idx: Sequence[int] = ()) -> np.ndarray:
    """GP inputs ``[non-angle states, sin a_1, cos a_1, ..., u]`` (Eq. 4-11, A-2).

    ``states``: [n, D], ``actions``: [n, F] -> [n, D + A + F] for ``A = len(angle_idx)``;
    non-angle states keep their order, angles follow in ``angle_idx`` order.
    """
    x, u = np.asarray(states, dtype=float), np.asarray(actions, dtype=float)
    if x.ndim != 2 or u.ndim != 2 or x.shape[0] != u.shape[0]:
        raise ValueError(f"states [n, D] and actions [n, F] must share n; got {x.shape}, {u.shape}")
    idx = check_angle_idx(angle_idx, x.shape[1])
    return StateLayout(x.shape[1], idx).gp_inputs(x, u)  # the one definition of the layout


class Dataset:
    """Growing store of transitions, grouped by trial id.

    ``Dataset(state_dim, control_dim, dt=None)``; ``dt`` (s) sets default time stamps
    ``k * dt`` (step index ``k`` if ``dt`` is None). Transitions are kept in insertion order.
    """

    def __init__(self, state_dim: int, control_dim: int, dt: float | None = None) -> None:
        if int(state_dim) < 1 or int(control_dim) < 1:
            raise ValueError(f"state_dim and control_dim must be >= 1, "
                             f"got {state_dim}, {control_dim}")
        if dt is not None and not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0 or None, got {dt!r}")
        self.state_dim, self.control_dim, self.dt = int(state_dim), int(control_dim), dt
        self._chunks: list[Transitions] = []
        self._cache: Transitions | None = None
        self._count: dict[int, int] = {}  # transitions per trial id

    # --- recording -----------------------------------------------------------------
    def add_trial(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        *,
        trial_id: int | None = None,
        times: np.ndarray | None = None,
    ) -> int:
        """Add one trial: ``observations`` [H+1, D], ``actions`` [H, F], optional
        ``times`` [H+1] (s). Returns the trial id (next free id by default)."""
        y = self._finite("observations", observations, 2)
        u = self._finite("actions", actions, 2)
        h = u.shape[0]
        if h < 1 or y.shape != (h + 1, self.state_dim) or u.shape[1] != self.control_dim:
            raise ValueError(f"need observations [H+1, {self.state_dim}] and actions "
                             f"[H, {self.control_dim}] with H >= 1; got {y.shape}, {u.shape}")
        tid = self._new_id() if trial_id is None else self._id(trial_id)
        if tid in self._count:
            raise ValueError(f"trial {tid} already exists; use append_transition to extend it")
        if times is None:
            t = np.arange(h + 1, dtype=float) * (self.dt or 1.0)
        else:
            t = self._finite("times", times, 1)
            if t.shape != (h + 1,):
                raise ValueError(f"times must have shape ({h + 1},), got {t.shape}")
        self._push(Transitions(y[:-1], u, y[1:], np.full(h, tid, dtype=np.int64), t[:-1]))
        return tid

    def append_transition(
        self,
        y_prev: np.ndarray,
        u: np.ndarray,
        y_next: np.ndarray,
        trial_id: int,
        t: float | None = None,
    ) -> None:
        """Record one transition online: ``y_prev`` [D], ``u`` [F], ``y_next`` [D];
        ``t`` defaults to (transitions already in this trial) * dt."""
        a, b = self._finite("y_prev", y_prev, 1), self._finite("y_next", y_next, 1)
        uu = self._finite("u", u, 1)
        if a.shape != (self.state_dim,) or b.shape != a.shape or uu.shape != (self.control_dim,):
            raise ValueError(f"need y_prev, y_next [{self.state_dim}] and u [{self.control_dim}]; "
                             f"got {a.shape}, {uu.shape}, {b.shape}")
        tid = self._id(trial_id)
        if t is None:
            t = self._count.get(tid, 0) * (self.dt or 1.0)
        elif not np.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        self._push(Transitions(a[None], uu[None], b[None], np.array([tid], dtype=np.int64),
                               np.array([float(t)])))

    @classmethod
    def from_transitions(cls, tr: Transitions, dt: float | None = None) -> Dataset:
        """Rebuild a dataset from :meth:`transitions` output (e.g. loaded from disk)."""
        y_prev = cls._finite("y_prev", tr.y_prev, 2)
        u = cls._finite("u", tr.u, 2)
        out = cls(y_prev.shape[1], u.shape[1], dt)
        y_next = cls._finite("y_next", tr.y_next, 2)
        tid = np.asarray(tr.trial_id)
        t = cls._finite("time", tr.time, 1)
        n = y_prev.shape[0]
        if y_next.shape != y_prev.shape or u.shape[0] != n or tid.shape != (n,) or t.shape != (n,):
            raise ValueError(f"inconsistent transition arrays: y_prev {y_prev.shape}, u {u.shape}, "
                             f"y_next {y_next.shape}, trial_id {tid.shape}, time {t.shape}")
        if tid.dtype.kind not in "iu" or (tid < 0).any():
            raise ValueError("trial_id must hold integers >= 0")
        if n:
            out._push(Transitions(y_prev, u, y_next, tid.astype(np.int64), t))
        return out

    # --- views ---------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of transitions."""
        return sum(self._count.values())

    def __len__(self) -> int:
        return self.n

    @property
    def trial_ids(self) -> tuple[int, ...]:
        """Trial ids in order of first appearance."""
        return tuple(self._count)

    @property
    def num_trials(self) -> int:
        return len(self._count)

    def transitions(self) -> Transitions:
        """All transitions, concatenated in insertion order."""
        if self._cache is None:
            d, f = self.state_dim, self.control_dim
            empty = Transitions(np.zeros((0, d)), np.zeros((0, f)), np.zeros((0, d)),
                                np.zeros(0, dtype=np.int64), np.zeros(0))
            parts = [empty, *self._chunks]
            self._cache = Transitions(*(np.concatenate(c, axis=0) for c in zip(*parts)))
            for a in self._cache:
                a.setflags(write=False)  # shared cache: callers must not modify it
            self._chunks = [self._cache] if self.n else []
        return self._cache

    def trial(self, trial_id: int) -> Transitions:
        """The transitions of one trial, in recording order."""
        tid = self._id(trial_id)
        if tid not in self._count:
            raise ValueError(f"no trial {tid}; have {list(self._count)}")
        tr = self.transitions()
        mask = tr.trial_id == tid
        return Transitions(*(a[mask] for a in tr))

    def trial_observations(self, trial_id: int) -> tuple[np.ndarray, np.ndarray]:
        """One trial as recorded: observations [H+1, D] and actions [H, F] (inverse of ``add_trial``)."""
        tr = self.trial(trial_id)
        return np.vstack([tr.y_prev, tr.y_next[-1:]]), np.array(tr.u)

    def select_trials(self, trial_ids: Iterable[int]) -> Dataset:
        """New dataset holding only the given trials (ids kept)."""
        out = Dataset(self.state_dim, self.control_dim, self.dt)
        for tid in trial_ids:
            out._push(self.trial(tid))
        return out

    def training_data(
        self, angle_idx: Sequence[int] = (), *, wrap_angle_increments: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """GP training set ``(X [n, D + A + F], Y [n, D])``: inputs per :func:`gp_inputs`
        (Eq. 4-11), targets ``Y = y_next - y_prev`` for all states (Eq. 3-4).

        ``wrap_angle_increments`` maps angle increments into [-pi, pi) — only needed when
        the observed angles are themselves wrapped (the plants here report them unwrapped).
        """
        tr = self.transitions()
        idx = check_angle_idx(angle_idx, self.state_dim)
        x = gp_inputs(tr.y_prev, tr.u, idx)
        y = tr.y_next - tr.y_prev
        if wrap_angle_increments and idx:
            cols = np.isin(np.arange(self.state_dim), idx)
            y = np.where(cols, wrap_to_pi(y), y)
        return x, y

    # --- internals -------------------------------------------------------------------
    def _push(self, tr: Transitions) -> None:
        self._chunks.append(tr)
        self._cache = None
        ids, first, counts = np.unique(tr.trial_id, return_index=True, return_counts=True)
        for j in np.argsort(first):  # keep first-appearance order of trial ids
            self._count[int(ids[j])] = self._count.get(int(ids[j]), 0) + int(counts[j])

    def _new_id(self) -> int:
        return max(self._count, default=-1) + 1

    @staticmethod
    def _id(trial_id: int) -> int:
        integral = isinstance(trial_id, (int, np.integer)) and not isinstance(trial_id, bool)
        if not integral or trial_id < 0:
            raise ValueError(f"trial_id must be an integer >= 0, got {trial_id!r}")
        return int(trial_id)

    @staticmethod
    def _finite(name: str, a: np.ndarray, ndim: int) -> np.ndarray:
        arr = np.asarray(a)
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
        arr = arr.astype(float)
        if arr.ndim != ndim:
            raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} contains NaN or inf")
        return arr

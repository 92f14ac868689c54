"""The hard actuator limit: |u_k| <= max_effort[k] for every command, whoever computed it.

The limit is fixed when a node starts: the scenario's ``plant.max_effort``, or a start-up
parameter that may tighten it (never loosen it). Nothing received at run time (a policy, a
parameter change, a command) can raise it. The controller clamps every command and refuses a
policy whose saturation limit ``u_max`` (Eq. 3-53) lies above it; the plant node and the
robot bridge clamp every command they apply or forward.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Relative slack when comparing a policy's u_max with the limit (float round trips).
_REL_TOL = 1e-12


class ActuatorLimit:
    """Per-control limits ``max_effort`` [F], all finite and > 0."""

    def __init__(self, max_effort: Sequence[float]) -> None:
        m = np.asarray([float(v) for v in max_effort], dtype=float)
        if m.ndim != 1 or m.size == 0 or not np.all(np.isfinite(m)) or not np.all(m > 0):
            raise ValueError(f"max_effort must be one finite value > 0 per control, got {list(max_effort)}")
        m.setflags(write=False)
        self.max_effort = m

    @classmethod
    def at_start_up(cls, scenario_limit: Sequence[float], given: Sequence[float] | None) -> ActuatorLimit:
        """The scenario's limit, or ``given`` (a start-up parameter) if it is no looser."""
        base = cls(scenario_limit)
        if given is None or list(given) == list(scenario_limit):
            return base
        limit = cls(given)
        if limit.dim != base.dim:
            raise ValueError(f"max_effort must have {base.dim} entries (one per control), got {list(given)}")
        above = [k for k in range(base.dim) if limit.max_effort[k] > base.max_effort[k]]
        if above:
            raise ValueError(f"max_effort {list(given)} is above the scenario's plant.max_effort "
                             f"{base.as_list()} at control(s) {above}: a parameter may only tighten the "
                             "actuator limit; a robot's limit is changed in its scenario file")
        return limit

    @property
    def dim(self) -> int:
        return int(self.max_effort.size)

    def as_list(self) -> list[float]:
        return [float(v) for v in self.max_effort]

    def clamp(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """(u clipped to +-max_effort, whether anything was clipped); u must be [F] and finite."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.dim,) or not np.all(np.isfinite(u)):
            raise ValueError(f"command must be {self.dim} finite numbers, got {u.tolist()}")
        c = np.clip(u, -self.max_effort, self.max_effort)
        return c, bool(np.any(c != u))

    def admits(self, u_max: Sequence[float]) -> str | None:
        """Why a policy saturating at ``u_max`` [F] is not allowed, or None if it is."""
        u = [float(v) for v in u_max]
        if len(u) != self.dim:
            return f"u_max has {len(u)} entries for {self.dim} controls"
        over = [k for k in range(self.dim)
                if not math.isfinite(u[k]) or u[k] > self.max_effort[k] * (1 + _REL_TOL)]
        if over:
            return (f"u_max {u} exceeds the actuator limit max_effort {self.as_list()} "
                    f"at control(s) {over}")
        return None

    def amplitude(self, u_max: float) -> np.ndarray:
        """Per-control amplitude ``min(u_max, max_effort)`` (random commands, Algorithm 3.1 step 1)."""
        return np.minimum(float(u_max), self.max_effort)

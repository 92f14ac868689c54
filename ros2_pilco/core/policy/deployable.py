"""A deployable policy: controller parameters + saturation + input layout (NumPy only).

This is what the controller node runs at every step and what the learner
ships over ``/pilco/policy``: ``u = S(π(features(y)))`` (Eqs. (3-53), (4-11)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ros2_pilco.core.policy import controllers
from ros2_pilco.core.prediction.features import StateLayout
from ros2_pilco.core.prediction.saturation import saturate


@dataclass(frozen=True, eq=False)
class Policy:
    """Controller parameters acting on the input features of a [D] state."""

    params: controllers.ControllerParams
    layout: StateLayout
    u_max: tuple[float, ...]
    sigma_pi: float = 0.0  # sigma_eps,pi the policy was learned for (Eq. 3-49); 0 if unknown

    def __post_init__(self) -> None:
        d, f = controllers.dims(self.params)
        if d != self.layout.feature_dim:
            raise ValueError(f"controller takes {d} inputs but the state layout gives {self.layout.feature_dim}")
        if len(self.u_max) != f:
            raise ValueError(f"u_max has {len(self.u_max)} entries for a {f}-dimensional action")
        if not all(np.isfinite(u) and u > 0 for u in self.u_max):
            raise ValueError(f"u_max must be positive and finite, got {self.u_max}")
        controllers.validate(self.params)
        # RBF/GP controllers in posterior form, once: the run-time step is then one kernel row
        post = None if isinstance(self.params, controllers.LinearParams) else controllers.as_posterior(self.params)
        object.__setattr__(self, "_posterior", post)

    @property
    def action_dim(self) -> int:
        return len(self.u_max)

    def action(self, y: np.ndarray) -> np.ndarray:
        """Saturated action for a measured state y [D] (or a batch [N, D])."""
        u = controllers.act(self.params, self.layout.features(y), posterior=self._posterior)
        return saturate(u, np.asarray(self.u_max))

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, meta) for persistence or a Policy message."""
        arrays = controllers.to_arrays(self.params)
        kind = str(arrays.pop("type"))
        meta = {"controller_type": kind, "state_dim": self.layout.state_dim,
                "angle_idx": list(self.layout.angle_idx), "u_max": list(self.u_max),
                "sigma_pi": float(self.sigma_pi)}
        return {k: np.asarray(v, dtype=float) for k, v in arrays.items()}, meta

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> "Policy":
        """Inverse of :meth:`to_arrays`; every inconsistency raises ``ValueError``."""
        try:
            params = controllers.from_arrays({"type": meta["controller_type"], **arrays})
            lay = StateLayout(int(meta["state_dim"]), tuple(int(i) for i in meta["angle_idx"]))
            return cls(params, lay, tuple(float(u) for u in meta["u_max"]), float(meta.get("sigma_pi", 0.0)))
        except KeyError as exc:
            raise ValueError(f"policy metadata lacks {exc.args[0]!r}") from None

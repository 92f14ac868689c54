"""Which quantities the controller and the GP model see (Eq. (4-11), Appendix A-1).

Angles are replaced by their sine and cosine: the *input features* of a state
``x`` [D] with angles at ``angle_idx`` are ``[x without its angles, sin a_1,
cos a_1, ...]`` ([D + K]). The controller receives these features; the GP model
receives them followed by the action (``[D + K + F]``). Training targets are
the increments of the full original state (Eq. (3-4)).

This module is the single place that defines that layout, for point values
(controller node, monitor node, dataset) and, via :meth:`StateLayout.feature_idx`,
for the Gaussian rollout, which slices the trig-augmented state with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ros2_pilco.core.prediction.trig import augment_point, check_angle_idx


@dataclass(frozen=True)
class StateLayout:
    """State dimension and angle positions; derives every index set from them."""

    state_dim: int
    angle_idx: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {self.state_dim}")
        object.__setattr__(self, "angle_idx", check_angle_idx(self.angle_idx, self.state_dim))

    @property
    def n_angles(self) -> int:
        return len(self.angle_idx)

    @property
    def full_dim(self) -> int:
        """Dimension of the trig-augmented state ``[x, sin a_1, cos a_1, ...]`` (Eq. (A-1))."""
        return self.state_dim + 2 * self.n_angles

    @property
    def feature_dim(self) -> int:
        return self.state_dim + self.n_angles

    @property
    def feature_idx(self) -> np.ndarray:
        """Indices into the augmented state that form the input features (raw angles dropped)."""
        keep = [i for i in range(self.state_dim) if i not in self.angle_idx]
        return np.array(keep + list(range(self.state_dim, self.full_dim)), dtype=int)

    def features(self, x: np.ndarray) -> np.ndarray:
        """Input features of a state [D] or a batch [N, D] -> [..., D + K] (NumPy)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.state_dim:
            raise ValueError(f"state must have {self.state_dim} entries, got shape {x.shape}")
        return augment_point(x, self.angle_idx)[..., self.feature_idx]

    def gp_inputs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """GP model inputs ``[features(x), u]`` (Eq. (4-11)) for [D]/[F] or [N, D]/[N, F]."""
        u = np.asarray(u, dtype=float)
        f = self.features(x)
        if u.ndim != f.ndim or u.shape[:-1] != f.shape[:-1]:
            raise ValueError(f"actions of shape {u.shape} do not match states of shape {np.shape(x)}")
        if not np.all(np.isfinite(u)):
            raise ValueError("actions contain NaN or inf")
        return np.concatenate([f, u], axis=-1)


def layout(state_dim: int, angle_idx: Sequence[int] = ()) -> StateLayout:
    """Shorthand constructor."""
    return StateLayout(int(state_dim), tuple(int(i) for i in angle_idx))

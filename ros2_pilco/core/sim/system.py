"""The scenario's simulated plant as a world to learn in: trials on one simulated clock."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.learning.runner import Trial, TrialSpec
from ros2_pilco.core.learning.session import PilcoSession, measurement_noise
from ros2_pilco.core.sim.plants import plant_from_settings, rollout_trial

PolicyFn = Callable[[np.ndarray, float], np.ndarray]


class SimulatedSystem:
    """The scenario's plant with its measurement noise (Eq. (3-2)), run trial by trial on one
    clock; the :class:`~ros2_pilco.core.learning.runner.TrialRunner` of offline learning."""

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

    def run_trial(self, spec: TrialSpec) -> Trial:
        """A learning session's trial: its controller applied to the measured state."""
        if spec.kind == "variance":
            zero = np.zeros(self.scn.control_dim)
            fn: PolicyFn = lambda y, t: zero  # noqa: E731
        elif spec.kind == "random":
            draw = spec.random_action
            assert draw is not None, "a random trial needs random_action offline"
            fn = lambda y, t: draw()  # noqa: E731
        else:
            policy = spec.policy
            assert policy is not None, f"a {spec.kind} trial needs a policy"
            fn = lambda y, t: policy.action(y)  # noqa: E731
        traj = self.run(fn, spec.steps)
        return Trial(traj["observations"], traj["actions"], truth=traj["states_true"],
                     info={"time": float(traj["times"][0]), "true_sigma": float(traj["noise_sigma"][-1, 0])})


def collect_random(session: PilcoSession, system: SimulatedSystem, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Random-input trials until the dataset holds ``n`` transitions; the first n GP training pairs."""
    while session.dataset.n < n:
        traj = system.run(lambda y, t: session.random_action())
        session.add_trial(traj["observations"], traj["actions"], "random")
    X, Y = session.dataset.training_data(session.layout.angle_idx)
    return X[:n], Y[:n]

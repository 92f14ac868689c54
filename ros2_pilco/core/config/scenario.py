"""Scenario settings: frozen dataclasses loaded from commented YAML with strict checks.

A scenario fixes everything a PILCO / A-PILCO run needs apart from the algorithm itself:
plant, sampling time (10 Hz control, section 4-1), horizon, initial-state distribution
``x0 ~ N(mu0, Sigma0)`` (Eq. 3-3), cost (Eqs. 3-68..3-71, ``sigma_c = 1/4`` in section 4-2),
controller (section 4-1, Eq. 4-1), measurement noise (chapter 6), learning-loop budgets
(Algorithm 3.1), success criterion and A-PILCO settings (chapter 7).

Every value is validated on load: unknown keys, wrong types, NaN/inf, out-of-range values
and inconsistent dimensions raise ``ValueError("<file>: <key.path> <problem>")``.
Float fields also accept the strings ``"pi"`` and ``"-pi"``. The shipped scenarios live in
``ros2_pilco/scenarios/<name>.yaml`` and are found with :mod:`importlib.resources`.
State conventions: cart-pole ``[x, x_dot, theta_dot, theta]``, pendulum ``[theta_dot, theta]``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from ros2_pilco.core.apilco.tracker import TrackerConfig
from ros2_pilco.core.config.strict import INTERNAL, Invalid, build, check, convert, frozen_mapping, parse_cli, to_plain
from ros2_pilco.core.prediction.trig import wrap_to_pi

# parameter names as in ros2_pilco.core.sim.noise: skew alpha (Eq. 6-5), Student-t degrees of
# freedom nu (Eq. 6-7), salt & pepper location a (Eq. 6-10)
_NOISE_PARAMS = {"gaussian": (), "skew_normal": ("alpha",), "student_t": ("nu",),
                 "salt_pepper": ("a",)}
_ALIASES = {"trials": "learning.max_trials", "iterations": "learning.max_trials"}


#: ``plant.model``: a built-in or entry-point name, or ``module:Class`` / ``path/file.py:Class``.
_MODEL = re.compile(r"^(?:[A-Za-z_][A-Za-z0-9_\-]*|[^:\s][^:]*:[A-Za-z_][A-Za-z0-9_]*)$")
RESET_MODES = ("simulated", "routine", "operator")


@dataclass(frozen=True)
class JointSettings:
    """One joint of the plant's ``sensor_msgs/JointState``: which state is its position and
    which its velocity (``null``: the state has no velocity for this joint)."""

    name: str
    position: str
    velocity: str | None = None

    def __post_init__(self) -> None:
        check(bool(self.name), "name", "must not be empty")


@dataclass(frozen=True)
class ResetSettings:
    """How a new episode starts: ``simulated`` (the plant node draws x0 ~ N(mu0, Sigma0),
    Eq. 3-3), ``routine`` (the bridge calls the robot's ``std_srvs/Trigger`` homing
    ``service``, then waits until every checked state stays within ``settle_tolerance`` for
    ``settle_time`` s) or ``operator`` (the bridge waits until a person confirms)."""

    mode: Literal["simulated", "routine", "operator"] = "simulated"
    service: str = ""
    settle_time: float = 1.0
    settle_tolerance: tuple[float | None, ...] = ()  # per state; null: not checked
    timeout: float = 0.0  # s for the homing answer and the settling (routine, default 60) or for the
    # operator's confirmation (operator, default 0); 0: no limit

    @staticmethod
    def _prepare(raw: dict[str, Any]) -> dict[str, Any]:
        if "timeout" not in raw and raw.get("mode") == "routine":
            raw["timeout"] = 60.0
        return raw

    def __post_init__(self) -> None:
        check(self.settle_time > 0, "settle_time", "must be > 0")
        check(self.timeout >= 0, "timeout", "must be >= 0 (0: no limit)")
        for i, tol in enumerate(self.settle_tolerance):
            check(tol is None or tol > 0, f"settle_tolerance[{i}]", "must be > 0 or null (not checked)")
        if self.mode == "routine":
            check(bool(self.service), "service", "is required for reset mode routine (the robot's "
                  "std_srvs/Trigger homing service)")
            check(any(t is not None for t in self.settle_tolerance), "settle_tolerance",
                  "is required for reset mode routine: per state, the largest change over settle_time "
                  "that counts as at rest (null: not checked)")
        else:
            check(not self.service, "service", "is only used by reset mode routine")


@dataclass(frozen=True)
class PlantSettings:
    """The plant as the learning graph sees it: states, joints, actuators, limits, reset.

    ``state_names``: [D]; ``angle_idx``: angle states; ``joints``: where each joint's
    position / velocity sits in the state; ``actuated``: the joint each of the F controls
    drives; ``max_effort``: the hard actuator limit per control, |u_k| <= max_effort[k].
    ``model``: the simulation (an ODE, ``core.plants``) if there is one: a built-in name, a
    ``ros2_pilco.plants`` entry point, ``module:Class`` or ``file.py:Class``; ``null`` for an
    external plant (a robot behind the bridge). ``params``: the model's physical parameters.
    """

    name: str
    state_names: tuple[str, ...]
    control_dim: int = 1
    angle_idx: tuple[int, ...] = ()
    model: str | None = None
    params: Mapping[str, float] = field(default_factory=frozen_mapping)
    joints: tuple[JointSettings, ...] = ()
    actuated: tuple[str, ...] = ()
    max_effort: tuple[float, ...] = ()
    reset: ResetSettings = field(default_factory=ResetSettings)

    @staticmethod
    def _prepare(raw: dict[str, Any]) -> dict[str, Any]:
        """Shorthands: a plant named after a built-in model without ``model`` and ``joints``
        is that model; a built-in model's joints default to its own; ``actuated`` defaults
        to the first ``control_dim`` joints; ``reset.mode`` to simulated with a model, else
        operator."""
        from ros2_pilco.core.sim.plants import PLANTS

        if _names_builtin_model(raw):
            raw["model"] = raw["name"]
        model = raw.get("model")
        if "joints" not in raw and isinstance(model, str) and model in PLANTS:
            cls = PLANTS[model]
            states = raw.get("state_names")
            check(isinstance(states, (list, tuple)) and len(states) == len(cls.state_names), "joints",
                  f"is required: state_names do not match the {model} model's {list(cls.state_names)}")
            raw["joints"] = [{"name": j, "position": states[p], "velocity": None if v is None else states[v]}
                             for j, p, v in zip(cls.joint_names, cls.joint_position_idx, cls.joint_velocity_idx)]
        joints = raw.get("joints")
        if "actuated" not in raw and isinstance(joints, (list, tuple)):
            f = raw.get("control_dim", 1)
            names = [j.get("name") for j in joints if isinstance(j, Mapping)]
            if isinstance(f, int) and len(names) == len(joints) >= f:
                raw["actuated"] = names[:f]
        reset = raw.get("reset")
        if reset is None or (isinstance(reset, Mapping) and "mode" not in reset):
            raw["reset"] = dict(reset or {}, mode="simulated" if model is not None else "operator")
        return raw

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", frozen_mapping(self.params))
        check(bool(self.name), "name", "must not be empty")
        check(len(self.state_names) >= 1, "state_names", "must list at least one state")
        check(len(set(self.state_names)) == len(self.state_names), "state_names", "must be unique")
        check(self.control_dim >= 1, "control_dim", "must be >= 1")
        d = len(self.state_names)
        for i, a in enumerate(self.angle_idx):
            check(0 <= a < d, f"angle_idx[{i}]", f"must be a state index in [0, {d - 1}]")
        check(len(set(self.angle_idx)) == len(self.angle_idx), "angle_idx", "must be unique")
        check(self.model is None or bool(_MODEL.match(self.model)), "model",
              f"must be a model name, module:Class or file.py:Class, got {self.model!r}")
        self._check_joints()
        f = self.control_dim
        check(len(self.actuated) == f, "actuated", f"must name {f} joint(s), one per control")
        names = [j.name for j in self.joints]
        for i, a in enumerate(self.actuated):
            check(a in names, f"actuated[{i}]", f"must be a joint name ({', '.join(names)}), got {a!r}")
        check(len(set(self.actuated)) == len(self.actuated), "actuated", "must be unique")
        check(len(self.max_effort) == f, "max_effort",
              f"must give {f} limit(s), one per control: the actuators' hard limit |u_k| <= max_effort[k]")
        for i, m in enumerate(self.max_effort):
            check(m > 0, f"max_effort[{i}]", "must be > 0")
        r = self.reset
        check(r.mode != "simulated" or self.model is not None, "reset.mode",
              "simulated needs plant.model (the plant node draws x0 from initial_state); a robot resets "
              "with routine or operator")
        check(not r.settle_tolerance or len(r.settle_tolerance) == d, "reset.settle_tolerance",
              f"must have {d} entries (one per state)")

    def _check_joints(self) -> None:
        check(len(self.joints) >= 1, "joints", "must list the plant's joints (name, position, velocity)"
              + ("" if self.model is not None else " for an external plant (no plant.model)"))
        names = [j.name for j in self.joints]
        check(len(set(names)) == len(names), "joints", f"names must be unique, got {names}")
        states = ", ".join(self.state_names)
        used: list[str] = []
        for i, j in enumerate(self.joints):
            check(j.position in self.state_names, f"joints[{i}].position", f"must name a state ({states}), "
                  f"got {j.position!r}")
            check(j.velocity is None or j.velocity in self.state_names, f"joints[{i}].velocity",
                  f"must name a state ({states}) or be null, got {j.velocity!r}")
            used += [j.position] + ([j.velocity] if j.velocity is not None else [])
        dup = sorted({s for s in used if used.count(s) > 1})
        check(not dup, "joints", f"use the state(s) {', '.join(dup)} more than once")
        with_v = [j.velocity is not None for j in self.joints]
        check(all(with_v) or not any(with_v), "joints",
              "either every joint or no joint has a velocity state (sensor_msgs/JointState carries both or "
              "neither)")
        missing = [s for s in self.state_names if s not in used]
        check(not missing, "joints", f"must place every state; {', '.join(missing)} belong(s) to no joint")

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def external(self) -> bool:
        """No simulation model: the plant is a robot behind the bridge."""
        return self.model is None


@dataclass(frozen=True)
class InitialState:
    """``x0 ~ N(mean, cov)`` (Eq. 3-3); YAML may give ``std: [...]`` for a diagonal cov."""

    mean: tuple[float, ...]
    cov: tuple[tuple[float, ...], ...]

    @staticmethod
    def _prepare(raw: dict[str, Any]) -> dict[str, Any]:
        if "std" not in raw:
            return raw
        check("cov" not in raw, "std", "and cov are exclusive; give one of them")
        std = raw.pop("std")
        check(isinstance(std, (list, tuple)), "std", "must be a list of numbers")
        for i, s in enumerate(std):
            ok = isinstance(s, (int, float)) and not isinstance(s, bool) and math.isfinite(s)
            check(ok and s >= 0, f"std[{i}]", "must be a finite number >= 0")
        raw["cov"] = [[float(s) ** 2 if i == j else 0.0 for j in range(len(std))]
                      for i, s in enumerate(std)]
        return raw

    def __post_init__(self) -> None:
        n = len(self.cov)
        check(all(len(r) == n for r in self.cov), "cov", "must be a square matrix")
        s = np.array(self.cov, dtype=float).reshape(n, n)
        check(np.allclose(s, s.T, rtol=1e-10, atol=1e-14), "cov", "must be symmetric")
        if n:
            eig = np.linalg.eigvalsh(s)
            check(eig.min() >= -1e-12 * max(1.0, abs(eig).max()), "cov",
                  f"must be positive semi-definite (smallest eigenvalue {eig.min():.3g})")

    @property
    def mu0(self) -> np.ndarray:
        return np.array(self.mean, dtype=float)  # [D]

    @property
    def sigma0(self) -> np.ndarray:
        return np.array(self.cov, dtype=float).reshape(len(self.cov), len(self.cov))  # [D, D]


@dataclass(frozen=True)
class CostSettings:
    """Saturating cost, Eq. (3-70), ``width`` = sigma_c: ``cartpole`` (tip distance,
    Eqs. 3-69/3-71) or ``target`` with ``T^-1 = diag(weights) / width^2`` on the state, or
    on ``z = [x, sin a_1, cos a_1, ...]`` (appendix A-1) if ``augment_angles``;
    ``null`` targets are don't-care entries and need weight 0."""

    type: Literal["cartpole", "target"]
    width: float = 0.25
    pole_length: float | None = None
    target: tuple[float | None, ...] | None = None
    weights: tuple[float, ...] | None = None
    augment_angles: bool = False

    def __post_init__(self) -> None:
        check(self.width > 0, "width", "must be > 0")
        if self.type == "cartpole":
            check(self.pole_length is not None and self.pole_length > 0, "pole_length",
                  "must be > 0 for the cartpole cost")
            for k in ("target", "weights"):
                check(getattr(self, k) is None, k, "is only used by the target cost")
            check(not self.augment_angles, "augment_angles", "is only used by the target cost")
            return
        check(self.pole_length is None, "pole_length", "is only used by the cartpole cost")
        check(self.target is not None, "target", "is required for the target cost")
        check(self.weights is not None, "weights", "is required for the target cost")
        assert self.target is not None and self.weights is not None
        check(len(self.weights) == len(self.target), "weights", "must match target length")
        check(all(w >= 0 for w in self.weights) and any(w > 0 for w in self.weights),
              "weights", "must be >= 0 with at least one > 0")
        for i, (g, w) in enumerate(zip(self.target, self.weights)):
            check(g is not None or w == 0, f"weights[{i}]", "must be 0 where target is null")


@dataclass(frozen=True)
class ControllerSettings:
    """Policy: linear, RBF or GP controller (section 4-1); init per Eq. (4-1)."""

    type: Literal["linear", "rbf", "gp"]
    u_max: float
    num_basis: int = 10
    noise_std: float = 0.01  # sigma_eps,pi of the GP controller (Eq. 3-49, section 4-4)
    init_weight_std: float = 0.1  # w, y_pi ~ N(0, 0.1^2), Eq. (4-1)
    lengthscale_original: float = 1.0  # section 4-1
    lengthscale_augmented: float = 0.7  # sin/cos dims, section 4-1 / appendix A-1

    def __post_init__(self) -> None:
        check(self.u_max > 0, "u_max", "must be > 0")
        check(self.num_basis >= 1, "num_basis", "must be >= 1")
        for k in ("noise_std", "init_weight_std", "lengthscale_original", "lengthscale_augmented"):
            check(getattr(self, k) > 0, k, "must be > 0")


@dataclass(frozen=True)
class NoiseSettings:
    """Measurement noise (Eq. 3-2, chapter 6); ``schedule``: ``[t, std]`` steps in seconds."""

    kind: Literal["gaussian", "skew_normal", "student_t", "salt_pepper"] = "gaussian"
    std: float = 0.01
    params: Mapping[str, float] = field(default_factory=frozen_mapping)
    schedule: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", frozen_mapping(self.params))
        check(self.kind in _NOISE_PARAMS, "kind", f"must be one of {', '.join(_NOISE_PARAMS)}")
        check(self.std >= 0, "std", "must be >= 0")
        need = _NOISE_PARAMS[self.kind]
        for k in self.params:
            check(k in need, f"params.{k}", f"is not a parameter of {self.kind} noise "
                  f"(expected: {', '.join(need) or 'none'})")
        for k in need:
            check(k in self.params, f"params.{k}", f"is required for {self.kind} noise")
        for i, (t, s) in enumerate(self.schedule):
            check(t >= 0 and s >= 0, f"schedule[{i}]", "must have t >= 0 and std >= 0")
            check(i == 0 or t > self.schedule[i - 1][0], f"schedule[{i}]",
                  "times must be strictly increasing")
        if self.kind == "student_t":
            check(self.params["nu"] > 0, "params.nu", "must be > 0")
        if self.kind == "salt_pepper":  # p = std^2 / (2 a^2) <= 1/2, Eq. (6-10)
            top = max([self.std] + [s for _, s in self.schedule])
            check(self.params["a"] > 0 and self.params["a"] >= top, "params.a",
                  "must be > 0 and >= every std")



POLICY_INPUT_NOISE = ("model", "sigma_pi", "none")
# scipy's L-BFGS-B with the log length-scales bounded; the same without bounds; the PILCO
# toolbox's minimize.m BFGS (unbounded)
POLICY_OPTIMIZERS = ("lbfgsb", "lbfgsb_unbounded", "minimize")

# Settings added with a default that reproduces what ran before they existed. A record made
# without one means the same as one that holds the default: stored results keep their keys
# and a run recorded before can resume (:func:`without_neutral_defaults`).
NEUTRAL_DEFAULTS: dict[tuple[str, str], Any] = {("learning", "policy_optimizer"): "lbfgsb",
                                                ("learning", "policy_jitter"): 0.0}


def without_neutral_defaults(settings: Mapping[str, Any]) -> dict[str, Any]:
    """A scenario's settings (:meth:`Scenario.to_dict`) without the :data:`NEUTRAL_DEFAULTS`
    that hold their default."""
    out = dict(settings)
    for (section, key), default in NEUTRAL_DEFAULTS.items():
        if isinstance(out.get(section), Mapping) and out[section].get(key) == default:
            out[section] = {k: v for k, v in out[section].items() if k != key}
    return out


@dataclass(frozen=True)
class LearningSettings:
    """Learning-loop budgets (Algorithm 3.1); sparse GP above ``max_pseudo_inputs`` points."""

    initial_random_trials: int = 1
    max_trials: int = 15  # policy-learning iterations, each followed by one trial
    stop_when_solved: bool = False
    gp_train_iters: int = 300
    gp_restarts: int = 2
    policy_iters: int = 100
    policy_search_seconds: float = 0.0  # wall-time budget per policy search, best policy kept; 0: none
    policy_flat_iters: int = 0  # a search ends when its predicted cost fell by at most policy_flat_fraction
    policy_flat_fraction: float = 0.001  # of itself over this many iterations; 0: it runs policy_iters
    policy_pad_points: int = 100  # the search's model is padded to a multiple of this many points
    policy_input_noise: str = "model"  # noise on the controller's input in the rollout: model sn²/2, sigma_pi² or none
    policy_optimizer: str = "lbfgsb"  # one of POLICY_OPTIMIZERS
    policy_jitter: float = 0.0  # added to the controller's action variance in the rollout (toolbox: 1e-6)
    max_pseudo_inputs: int = 300
    pseudo_input_iters: int = 0  # FITC likelihood iterations moving the pseudo-inputs; 0: random subset
    policy_restarts: int = 1  # fresh controllers (Eq. 4-1) tried when the optimised one predicts ...
    restart_above: float = 0.95  # ... a mean expected cost per step above this (J > restart_above * H)
    stall_trials: int = 3  # a fresh controller is also tried when this many policy trials in a row, none
    stall_tolerance: float = 0.05  # solved, failed to lower the best earlier trial cost by this fraction
    stall_explore_above: float = 0.5  # a stall whose best trial costs more than this fraction of H runs
    # the fresh controller's search result even when it predicts more (exploration); 1: never
    stall_fresh_starts: int = 1  # fresh controllers searched on a stall; with more than one, each runs
    stall_screen_iters: int = 150  # this many iterations, and the lowest prediction runs the rest

    def __post_init__(self) -> None:
        for k in ("initial_random_trials", "max_trials", "gp_train_iters", "policy_iters",
                  "max_pseudo_inputs"):
            check(getattr(self, k) >= 1, k, "must be >= 1")
        check(self.gp_restarts >= 0, "gp_restarts", "must be >= 0")
        check(math.isfinite(self.policy_search_seconds) and self.policy_search_seconds >= 0,
              "policy_search_seconds", "must be a finite number >= 0 (0: no budget)")
        check(self.policy_flat_iters >= 0, "policy_flat_iters", "must be >= 0 (0: off)")
        check(self.policy_pad_points >= 1, "policy_pad_points", "must be >= 1 (1: no padding)")
        check(0 <= self.policy_flat_fraction < 1, "policy_flat_fraction", "must be in [0, 1)")
        check(self.policy_input_noise in POLICY_INPUT_NOISE, "policy_input_noise",
              f"must be one of {', '.join(POLICY_INPUT_NOISE)}")
        check(self.policy_optimizer in POLICY_OPTIMIZERS, "policy_optimizer",
              f"must be one of {', '.join(POLICY_OPTIMIZERS)}")
        check(math.isfinite(self.policy_jitter) and self.policy_jitter >= 0, "policy_jitter",
              "must be a finite number >= 0")
        check(self.pseudo_input_iters >= 0, "pseudo_input_iters", "must be >= 0")
        check(self.policy_restarts >= 0, "policy_restarts", "must be >= 0")
        check(0 < self.restart_above <= 1, "restart_above", "must be in (0, 1] (a fraction of the cost's maximum)")
        check(self.stall_trials >= 0, "stall_trials", "must be >= 0 (0: off)")
        check(0 <= self.stall_tolerance < 1, "stall_tolerance", "must be in [0, 1) (a fraction of the best cost)")
        check(0 <= self.stall_explore_above <= 1, "stall_explore_above",
              "must be in [0, 1] (a fraction of the cost's maximum; 1: never explore)")
        check(self.stall_fresh_starts >= 1, "stall_fresh_starts", "must be >= 1")
        check(self.stall_fresh_starts == 1 or 1 <= self.stall_screen_iters < self.policy_iters,
              "stall_screen_iters", "must be in [1, policy_iters) when stall_fresh_starts > 1")


@dataclass(frozen=True)
class SuccessSettings:
    """A trial is solved when every checked state stays within ``tolerance`` of ``target``
    over its last ``window`` seconds; ``null`` entries are unchecked; angles wrap mod 2 pi."""

    target: tuple[float | None, ...]
    tolerance: tuple[float | None, ...]
    window: float = 1.0

    def __post_init__(self) -> None:
        check(self.window > 0, "window", "must be > 0")
        check(len(self.tolerance) == len(self.target), "tolerance", "must match target length")
        for i, (g, tol) in enumerate(zip(self.target, self.tolerance)):
            check((g is None) == (tol is None), f"tolerance[{i}]",
                  "must be null exactly where target is null")
            check(tol is None or tol > 0, f"tolerance[{i}]", "must be > 0")
        check(any(g is not None for g in self.target), "target", "must check at least one state")

    def is_solved(self, states: np.ndarray, dt: float, angle_idx: tuple[int, ...] = ()) -> bool:
        """``states``: [T, D] samples of one trial at spacing ``dt``; True if solved."""
        x = np.asarray(states, dtype=float)
        if x.ndim != 2 or x.shape[1] != len(self.target) or not np.isfinite(x).all():
            raise ValueError(f"states must be a finite [T, {len(self.target)}] array, "
                             f"got shape {x.shape}")
        k = int(math.floor(self.window / dt + 1e-9)) + 1  # samples in the last `window` s
        if x.shape[0] < k:
            raise ValueError(f"trajectory has {x.shape[0]} samples, window needs {k}")
        tail = x[-k:]
        for i, (g, tol) in enumerate(zip(self.target, self.tolerance)):
            if g is None:
                continue
            err = tail[:, i] - g
            if i in angle_idx:
                err = wrap_to_pi(err)
            if np.any(np.abs(err) > tol):
                return False
        return True


@dataclass(frozen=True)
class APilcoSettings:
    """A-PILCO (chapter 7): chi^2 test (Eq. 7-4) on an N-sample window, weights w (Eq. 7-5)
    normalised to sum 1; ``decision``: relearn when all / any non-excluded states exceed."""

    enabled: bool = False
    window: int = 30
    confidence: float = 0.99
    weights: tuple[float, ...] = ()  # empty: equal weights on the non-excluded states
    excluded_states: tuple[int, ...] = ()
    decision: Literal["all", "any", "k_of_n"] = "all"
    k: int | None = None  # states that must be out of bounds for decision "k_of_n"
    consecutive: int = 1  # samples in a row the rule must hold before it fires
    variance_trial_duration: float = 50.0  # zero-input variance trial, s
    warm_start_trials: int = 1  # initial trials with the old controller after a change
    confirm_trials: int = 2  # repetitions a relearned policy must pass before it counts (judge_relearned)
    false_alarm_tolerance: float = 0.2  # variance trial's sigma within this of sigma_pi: no relearning
    keep_data: bool = False  # relearning model trained on the earlier sessions' trials too (Section 7-3)
    relearn_fresh_starts: int = 0  # first relearning search: also from this many fresh controllers (Eq. 4-1)

    def __post_init__(self) -> None:
        check(self.variance_trial_duration > 0, "variance_trial_duration", "must be > 0")
        check(self.warm_start_trials >= 0, "warm_start_trials", "must be >= 0")
        check(self.confirm_trials >= 0, "confirm_trials", "must be >= 0")
        check(self.relearn_fresh_starts >= 0, "relearn_fresh_starts", "must be >= 0")
        check(self.false_alarm_tolerance >= 0, "false_alarm_tolerance", "must be >= 0")
        if self.weights:  # else the scenario fills in equal weights once it knows the states
            object.__setattr__(self, "weights", self.tracker().weights)

    def tracker(self) -> TrackerConfig:
        """The chi-squared tracker these settings describe (Eqs. 7-4, 7-5); its rules
        (window, confidence, weights, states, decision) are validated there."""
        return TrackerConfig(window=self.window, confidence=self.confidence, weights=tuple(self.weights),
                             excluded_states=tuple(self.excluded_states), rule=self.decision, k=self.k,
                             consecutive=self.consecutive)


@dataclass(frozen=True)
class Scenario:
    """All settings of one run; ``horizon`` H in steps of ``dt`` seconds."""

    name: str
    plant: PlantSettings
    dt: float
    horizon: int
    initial_state: InitialState
    cost: CostSettings
    controller: ControllerSettings
    success: SuccessSettings
    description: str = ""
    seed: int = 0
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    learning: LearningSettings = field(default_factory=LearningSettings)
    apilco: APilcoSettings = field(default_factory=APilcoSettings)
    source: str = field(default="<dict>", compare=False, repr=False, metadata=INTERNAL)

    @staticmethod
    def _prepare(raw: dict[str, Any]) -> dict[str, Any]:
        plant, ctrl = raw.get("plant"), raw.get("controller")
        if isinstance(plant, Mapping) and "max_effort" not in plant and isinstance(ctrl, Mapping) \
                and (plant.get("model") is not None or _names_builtin_model(plant)) \
                and isinstance(plant.get("control_dim", 1), int):
            # a simulated actuator's limit defaults to the policy's saturation (controller.u_max)
            raw["plant"] = dict(plant, max_effort=[ctrl.get("u_max")] * plant.get("control_dim", 1))
        if "trial_duration" not in raw:
            return raw
        check("horizon" not in raw, "trial_duration", "and horizon are exclusive; give one")
        dur, dt = raw.pop("trial_duration"), convert(float, raw.get("dt"), "dt", None)
        dur = convert(float, dur, "trial_duration", None)
        check(dt > 0, "dt", "must be > 0")
        h = round(dur / dt)
        check(h >= 1 and abs(h * dt - dur) <= 1e-9 * max(1.0, dur), "trial_duration",
              f"must be a positive multiple of dt = {dt}")
        raw["horizon"] = h
        return raw

    def __post_init__(self) -> None:
        check(bool(self.name), "name", "must not be empty")
        check(self.dt > 0, "dt", "must be > 0")
        check(self.horizon >= 1, "horizon", "must be >= 1")
        check(self.seed >= 0, "seed", "must be >= 0")
        for k, m in enumerate(self.plant.max_effort):
            check(self.controller.u_max <= m, "controller.u_max", f"({self.controller.u_max:g}) exceeds "
                  f"plant.max_effort[{k}] ({m:g}): the policy's saturation must stay within the actuator limit")
        d = self.plant.state_dim
        check(len(self.initial_state.mean) == d, "initial_state.mean", f"must have {d} entries")
        check(len(self.initial_state.cov) == d, "initial_state.cov", f"must be {d}x{d}")
        if self.cost.type == "cartpole":
            check(d == 4 and self.plant.angle_idx == (3,), "cost.type", "cartpole needs the "
                  "state [x, x_dot, theta_dot, theta] with plant.angle_idx [3]")
        else:
            dz = d + 2 * len(self.plant.angle_idx) if self.cost.augment_angles else d
            check(len(self.cost.target or ()) == dz, "cost.target", f"must have {dz} entries"
                  + (" ([state, sin, cos per angle])" if self.cost.augment_angles else ""))
        check(len(self.success.target) == d, "success.target", f"must have {d} entries")
        check(self.success.window <= self.horizon * self.dt + 1e-9, "success.window",
              "must not exceed the trial duration")
        a = self.apilco
        if not a.weights:
            keep = [i for i in range(d) if i not in a.excluded_states]
            check(bool(keep), "apilco.excluded_states", "must leave at least one state")
            w = tuple(1.0 / len(keep) if i in keep else 0.0 for i in range(d))
            try:
                object.__setattr__(self, "apilco", dataclasses.replace(a, weights=w))
            except Invalid as e:
                raise Invalid(f"apilco.{e.key}", e.msg) from None
        check(len(self.apilco.weights) == d, "apilco.weights", f"must have {d} entries")
        check(a.variance_trial_duration >= a.window * self.dt, "apilco.variance_trial_duration",
              "must cover at least `window` samples")

    @property
    def state_dim(self) -> int:
        return self.plant.state_dim

    @property
    def control_dim(self) -> int:
        return self.plant.control_dim

    @property
    def angle_idx(self) -> tuple[int, ...]:
        return self.plant.angle_idx

    @property
    def trial_duration(self) -> float:
        """Seconds per trial, ``horizon * dt``."""
        return self.horizon * self.dt

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
        """Build and validate from a plain mapping (as parsed from YAML)."""
        scn = build(cls, data, "", source)
        object.__setattr__(scn, "source", source)
        return scn

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists, floats) that ``from_dict`` accepts; for summary.json."""
        return to_plain(self)

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its plain dict (the read-only mappings inside do not pickle), so a
        scenario travels to worker processes and cluster nodes."""
        return (type(self).from_dict, (self.to_dict(), self.source))

    def with_overrides(self, overrides: Mapping[str, Any]) -> Scenario:
        """Validated copy with overrides given as dotted keys (``"learning.max_trials"``),
        nested dicts (merged) or the alias ``trials``; strings are parsed as YAML (CLI use)."""
        raw = self.to_dict()
        for key, value in overrides.items():
            *parents, leaf = _ALIASES.get(key, key).split(".")
            node = raw
            for p in parents:
                node = node.setdefault(p, {})
                if not isinstance(node, dict):
                    raise ValueError(f"{self.source} (overrides): {key} does not name a section")
            value = parse_cli(value) if isinstance(value, str) else value
            node[leaf] = _merge(node.get(leaf), value)
            if not parents and leaf == "trial_duration":
                raw.pop("horizon", None)
        base = self.source.removesuffix(" (overrides)")
        return Scenario.from_dict(raw, source=f"{base} (overrides)")


def _model_path_from(data: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    """A ``plant.model`` of the form ``file.py:Class`` with a relative path is taken from the
    directory of the scenario file that names it (absolute in the loaded scenario)."""
    plant = data.get("plant")
    model = plant.get("model") if isinstance(plant, dict) else None
    if not isinstance(model, str) or ":" not in model:
        return data
    where, _, cls = model.rpartition(":")
    if not where.endswith(".py") or Path(where).is_absolute():
        return data
    return dict(data, plant=dict(plant, model=f"{(base_dir / where).resolve()}:{cls}"))


def _names_builtin_model(plant: Mapping[str, Any]) -> bool:
    """A ``plant`` section without ``model`` and ``joints`` whose name is a built-in model is
    that model (the short form for the built-in plants)."""
    from ros2_pilco.core.sim.plants import PLANTS

    name = plant.get("name")
    return "model" not in plant and "joints" not in plant and isinstance(name, str) and name in PLANTS


def _merge(old: Any, new: Any) -> Any:
    """Deep-merge mapping ``new`` into mapping ``old``; anything else replaces ``old``."""
    if isinstance(old, dict) and isinstance(new, Mapping):
        out = dict(old)
        for k, v in new.items():
            out[k] = _merge(out.get(k), v)
        return out
    return new


# --- loading ---------------------------------------------------------------------------
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def _scenario_dir() -> Any:
    return resources.files("ros2_pilco") / "scenarios"


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios (``ros2_pilco/scenarios/*.yaml``)."""
    return sorted(p.name[:-5] for p in _scenario_dir().iterdir() if p.name.endswith(".yaml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by bare name (``"cartpole"``) or any YAML file by path.

    A file may start from another scenario with ``extends: <name or path>`` and give only
    what differs; its mappings are merged into the base's, section by section (a relative
    path is taken from the extending file's directory).
    """
    source, data = _read_scenario(name_or_path, seen=())
    return Scenario.from_dict(data, source=source)


#: How many ``extends`` a chain of scenario files may have.
MAX_EXTENDS = 8


def _read_scenario(name_or_path: str | Path, *, seen: tuple[str, ...],
                   relative_to: Path | None = None) -> tuple[str, dict[str, Any]]:
    """(source name, raw mapping with every ``extends`` resolved) of one scenario file."""
    s = str(name_or_path)
    if isinstance(name_or_path, Path) or not _NAME.match(s):
        path = Path(s)
        if relative_to is not None and not path.is_absolute():
            path = relative_to / path
        key, source, base_dir = str(path.resolve()), path.name, path.parent
        text = path.read_text(encoding="utf-8")
    else:
        res = _scenario_dir() / f"{s}.yaml"
        if not res.is_file():
            raise ValueError(f"unknown scenario {s!r}; shipped: {', '.join(list_scenarios())}")
        key, source, base_dir = f"shipped:{s}", f"{s}.yaml", None
        text = res.read_text(encoding="utf-8")
    if key in seen:
        raise ValueError(f"{source}: 'extends' forms a cycle ({' -> '.join([*seen, key])})")
    if len(seen) >= MAX_EXTENDS:
        raise ValueError(f"{source}: more than {MAX_EXTENDS} levels of 'extends'")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{source}: not valid YAML ({e})") from None
    data = {} if data is None else data
    if isinstance(data, dict) and base_dir is not None:
        data = _model_path_from(data, base_dir)
    if not isinstance(data, dict) or "extends" not in data:
        return source, data
    data = dict(data)
    base = data.pop("extends")
    if not isinstance(base, str) or not base:
        raise ValueError(f"{source}: 'extends' must name a scenario or a YAML file, got {base!r}")
    _, raw = _read_scenario(base, seen=(*seen, key), relative_to=base_dir)
    if not isinstance(raw, dict):
        raise ValueError(f"{source}: the scenario it extends ({base!r}) is not a mapping")
    raw = dict(raw)
    for own, other in (("horizon", "trial_duration"), ("trial_duration", "horizon")):
        if own in data:  # the extending file's trial length replaces the base's, however given
            raw.pop(other, None)
    return source, _merge(raw, data)

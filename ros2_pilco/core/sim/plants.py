"""Simulated 'real' plants and trial rollouts (Sections 2-3, 4-2; Eqs. (3-2), (6-1)/(6-2)).

Each plant is a frozen dataclass of its physical parameters with class-level
metadata (state, control and joint names, angle indices) and continuous-time
``derivatives(t, x, u)``. ``simulate_step`` integrates one control period
under a zero-order hold of ``u``; ``rollout_trial`` runs a policy on noisy
observations ``y_t = x_t + eps_t``. NumPy and SciPy only (run-time code).

State conventions (angles measured anti-clockwise from hanging down):
cart-pole [x, x_dot, theta_dot, theta]; second-order [x, x_dot];
first-order [x]; pendulum [theta_dot, theta].

A scenario names its model in ``plant.model`` (:func:`resolve_model`): a built-in name
(``PLANTS``), the name of an entry point in the ``ros2_pilco.plants`` group of an installed
package, ``package.module:Class`` (imported from the Python path) or ``path/to/file.py:Class``.
A user's model is a frozen-dataclass subclass of :class:`Plant` whose fields are its
parameters; the class-level names are optional (the scenario's state names fill them in).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.metadata
import importlib.util
import numbers
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Optional, Sequence

import numpy as np
from scipy.integrate import solve_ivp

_RTOL = 1e-10
_ATOL = 1e-12


@dataclass(frozen=True)
class Plant:
    """Base class: metadata as class variables, parameters as dataclass fields."""

    name: ClassVar[str] = ""
    state_names: ClassVar[tuple[str, ...]] = ()
    control_names: ClassVar[tuple[str, ...]] = ()
    angle_idx: ClassVar[tuple[int, ...]] = ()
    joint_names: ClassVar[tuple[str, ...]] = ()
    joint_position_idx: ClassVar[tuple[int, ...]] = ()  # state index of each joint position
    joint_velocity_idx: ClassVar[tuple[Optional[int], ...]] = ()  # None: no velocity state
    _positive: ClassVar[tuple[str, ...]] = ()  # parameters that must be > 0
    _nonnegative: ClassVar[tuple[str, ...]] = ()  # parameters that must be >= 0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not np.isfinite(v):
                raise ValueError(f"{self.name}: parameter {f.name} must be a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        for k in self._positive:
            if getattr(self, k) <= 0:
                raise ValueError(f"{self.name}: parameter {k} must be > 0, got {getattr(self, k)}")
        for k in self._nonnegative:
            if getattr(self, k) < 0:
                raise ValueError(f"{self.name}: parameter {k} must be >= 0, got {getattr(self, k)}")

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def control_dim(self) -> int:
        return len(self.control_names)

    @property
    def params(self) -> dict[str, float]:
        """Physical parameters as a plain dict."""
        return dataclasses.asdict(self)

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt at time t for state x [D] and control u [F] -> [D]."""
        raise NotImplementedError


@dataclass(frozen=True)
class CartPole(Plant):
    """Cart-pole, Eqs. (4-7)/(4-8): uniform pole of length l on a cart, force input.

    Solving (4-8) [read with the cart acceleration, 2 l θ̈ + 3 ẍ cos θ + 3 g sin θ = 0]
    for θ̈ and substituting into (4-7) gives
    ẍ = (4u - 4bẋ + 2 m2 l θ̇² sin θ + 3 m2 g sin θ cos θ) / (4(m1 + m2) - 3 m2 cos² θ),
    θ̈ = -3 (ẍ cos θ + g sin θ) / (2 l).
    Small oscillations about hanging down: ω² = 3g/(2l) on a fixed cart; with a
    free frictionless cart ω² = 3g(m1 + m2) / (2l(m1 + m2/4)).
    """

    m1: float = 0.5  # cart mass [kg]
    m2: float = 0.5  # pole mass [kg]
    l: float = 0.5  # pole length [m]  # noqa: E741
    b: float = 0.1  # cart friction [N/(m/s)]
    g: float = 9.82  # gravity [m/s^2]

    name: ClassVar[str] = "cartpole"
    state_names: ClassVar[tuple[str, ...]] = ("x", "x_dot", "theta_dot", "theta")
    control_names: ClassVar[tuple[str, ...]] = ("force",)
    angle_idx: ClassVar[tuple[int, ...]] = (3,)
    joint_names: ClassVar[tuple[str, ...]] = ("cart_slider", "pole_hinge")
    joint_position_idx: ClassVar[tuple[int, ...]] = (0, 3)
    joint_velocity_idx: ClassVar[tuple[Optional[int], ...]] = (1, 2)
    _positive: ClassVar[tuple[str, ...]] = ("m1", "m2", "l", "g")
    _nonnegative: ClassVar[tuple[str, ...]] = ("b",)

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        _, xd, thd, th = x
        f = u[0]
        s, c = np.sin(th), np.cos(th)
        m1, m2, l, b, g = self.m1, self.m2, self.l, self.b, self.g
        xdd = (4 * f - 4 * b * xd + 2 * m2 * l * thd**2 * s + 3 * m2 * g * s * c) / (
            4 * (m1 + m2) - 3 * m2 * c**2
        )
        thdd = -3.0 * (xdd * c + g * s) / (2.0 * l)
        return np.array([xd, xdd, thdd, thd])


@dataclass(frozen=True)
class SecondOrderSystem(Plant):
    """G(s) = 1 / (s^2 + s + 1), state [x, x_dot] (Eqs. (4-2)/(4-3)); DC gain 1."""

    name: ClassVar[str] = "second_order"
    state_names: ClassVar[tuple[str, ...]] = ("x", "x_dot")
    control_names: ClassVar[tuple[str, ...]] = ("u",)
    joint_names: ClassVar[tuple[str, ...]] = ("mass_slider",)
    joint_position_idx: ClassVar[tuple[int, ...]] = (0,)
    joint_velocity_idx: ClassVar[tuple[Optional[int], ...]] = (1,)

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.array([x[1], -x[0] - x[1] + u[0]])  # Eq. (4-3)


@dataclass(frozen=True)
class FirstOrderSystem(Plant):
    """ẋ = -x + u, i.e. G(s) = 1 / (1 + s) (Eq. (2-28)); step response 1 - e^{-t}."""

    name: ClassVar[str] = "first_order"
    state_names: ClassVar[tuple[str, ...]] = ("x",)
    control_names: ClassVar[tuple[str, ...]] = ("u",)
    joint_names: ClassVar[tuple[str, ...]] = ("x",)
    joint_position_idx: ClassVar[tuple[int, ...]] = (0,)
    joint_velocity_idx: ClassVar[tuple[Optional[int], ...]] = (None,)

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.array([-x[0] + u[0]])  # Eq. (2-28)


@dataclass(frozen=True)
class Pendulum(Plant):
    """Simple damped pendulum (point mass m at distance l), torque input u.

    m l² θ̈ = u - b θ̇ - m g l sin θ, state [theta_dot, theta], θ = 0 hanging down.
    Defaults m = 1 kg, l = 1 m, b = 0.01 N m s/rad, g = 9.82 m/s²;
    small-oscillation frequency sqrt(g / l).
    """

    m: float = 1.0
    l: float = 1.0  # noqa: E741
    b: float = 0.01
    g: float = 9.82

    name: ClassVar[str] = "pendulum"
    state_names: ClassVar[tuple[str, ...]] = ("theta_dot", "theta")
    control_names: ClassVar[tuple[str, ...]] = ("torque",)
    angle_idx: ClassVar[tuple[int, ...]] = (1,)
    joint_names: ClassVar[tuple[str, ...]] = ("pendulum_hinge",)
    joint_position_idx: ClassVar[tuple[int, ...]] = (1,)
    joint_velocity_idx: ClassVar[tuple[Optional[int], ...]] = (0,)
    _positive: ClassVar[tuple[str, ...]] = ("m", "l", "g")
    _nonnegative: ClassVar[tuple[str, ...]] = ("b",)

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        thd, th = x
        thdd = (u[0] - self.b * thd - self.m * self.g * self.l * np.sin(th)) / (self.m * self.l**2)
        return np.array([thdd, thd])


PLANTS: dict[str, type[Plant]] = {
    cls.name: cls for cls in (CartPole, SecondOrderSystem, FirstOrderSystem, Pendulum)
}


#: Entry-point group under which installed packages register their own simulated plants.
ENTRY_POINT_GROUP = "ros2_pilco.plants"


class _UnknownModel(Exception):
    """No built-in plant or entry point of that name."""


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _load_file(path: Path) -> Any:
    """Import ``path`` (a .py file) as a module registered in ``sys.modules`` (dataclasses need it)."""
    if not path.is_file():
        raise ValueError(f"no such file {path}")
    name = f"ros2_pilco_user_plant_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def resolve_model(model: str) -> type[Plant]:
    """The :class:`Plant` subclass a scenario's ``plant.model`` names (ValueError if none)."""
    try:
        if ":" in model:
            where, _, attr = model.rpartition(":")
            module = _load_file(Path(where)) if where.endswith(".py") else importlib.import_module(where)
            if not hasattr(module, attr):
                raise ValueError(f"{where} has no {attr!r}")
            cls = getattr(module, attr)
        elif model in PLANTS:
            cls = PLANTS[model]
        else:
            eps = _entry_points()
            if model not in eps:
                raise _UnknownModel(f"unknown plant {model!r}; built-in: {', '.join(sorted(PLANTS))}; entry "
                                    f"points ({ENTRY_POINT_GROUP}): {', '.join(sorted(eps)) or 'none installed'}; "
                                    "or give module:Class or file.py:Class")
            cls = eps[model].load()
    except _UnknownModel as exc:
        raise ValueError(str(exc)) from None
    except ValueError as exc:
        raise ValueError(f"plant model {model!r}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - an import error in the user's module, shown in one line
        raise ValueError(f"plant model {model!r} could not be loaded: {type(exc).__name__}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, Plant) and dataclasses.is_dataclass(cls)):
        raise ValueError(f"plant model {model!r} must be a dataclass subclass of ros2_pilco.core.sim.plants.Plant "
                         f"(its fields the parameters, with derivatives(t, x, u)), got {cls!r}")
    return cls


def make_plant(name: str, **params: float) -> Plant:
    """Build a plant from a model name (see :func:`resolve_model`); unknown names or parameters raise ValueError."""
    return _instantiate(resolve_model(name), name, params)


def _instantiate(cls: type[Plant], label: str, params: dict[str, float]) -> Plant:
    allowed = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError(f"unknown parameters {unknown} for plant {label!r}; allowed: {sorted(allowed)}")
    try:
        return cls(**params)
    except TypeError as exc:
        raise ValueError(f"plant {label!r}: {exc}") from None


def plant_from_settings(model: str | None, params: dict[str, float], state_names: Sequence[str],
                        control_dim: int, plant_name: str = "") -> Plant:
    """The simulated plant of a scenario's ``plant`` section (``model``, ``params``, D, F).

    A model that declares its own state or control names must have the scenario's D and F;
    one that declares none gets the scenario's names.
    """
    if model is None:
        raise ValueError(f"plant {plant_name!r} is external (plant.model is null): it runs on a robot behind "
                         "the bridge (ros2-pilco-bridge), not in simulation")
    cls = resolve_model(model)
    d, f = len(state_names), int(control_dim)
    if cls.state_names and len(cls.state_names) != d:
        raise ValueError(f"plant model {model!r} has {len(cls.state_names)} states {list(cls.state_names)}; "
                         f"the scenario's plant.state_names has {d}")
    if cls.control_names and len(cls.control_names) != f:
        raise ValueError(f"plant model {model!r} takes {len(cls.control_names)} controls; the scenario's "
                         f"plant.control_dim is {f}")
    if not (cls.name and cls.state_names and cls.control_names):
        names = {"name": cls.name or plant_name or model, "state_names": tuple(cls.state_names or state_names),
                 "control_names": tuple(cls.control_names or (f"u{k}" for k in range(f))),
                 "__module__": cls.__module__, "__qualname__": cls.__qualname__, "__doc__": cls.__doc__}
        cls = type(cls.__name__, (cls,), names)
    return _instantiate(cls, model, dict(params))


def _as_vector(v: Any, n: int, what: str) -> np.ndarray:
    a = np.atleast_1d(np.asarray(v, dtype=float))
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains NaN or inf: {a}")
    return a


def simulate_step(plant: Plant, x: np.ndarray, u: np.ndarray, dt: float, t: float = 0.0) -> np.ndarray:
    """State after holding u [F] constant for dt seconds from x [D] at time t -> [D]."""
    x = _as_vector(x, plant.state_dim, "state")
    u = _as_vector(u, plant.control_dim, "control")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    sol = solve_ivp(
        plant.derivatives, (t, t + dt), x, method="DOP853", args=(u,), rtol=_RTOL, atol=_ATOL
    )
    if not sol.success:
        raise RuntimeError(f"integration of {plant.name} failed: {sol.message}")
    return sol.y[:, -1]


def rollout_trial(
    plant: Plant,
    policy_fn: Callable[[np.ndarray, float], Any],
    x0: np.ndarray,
    H: int,
    dt: float,
    noise: Any,
    rng: Optional[np.random.Generator],
    t0: float = 0.0,
    schedule: Any = None,
) -> dict[str, np.ndarray]:
    """Run one trial of H control steps on the simulated plant.

    At t_k = t0 + k dt the policy sees y_k = x_k + eps_k (Eqs. (3-2)/(6-2)) and
    returns u_k = policy_fn(y_k, t_k) [F], held over [t_k, t_k + dt).
    ``noise``: a noise model with ``sample(rng, dim, sigma=None)`` or None (no noise);
    ``schedule``: optional object with ``sigma_at(t)`` overriding the noise σ over time.
    Returns states_true [H+1, D], observations [H+1, D], actions [H, F],
    times [H+1], noise_sigma [H+1, D] (σ used at each sample; 0 without noise).
    """
    if int(H) != H or H < 0:
        raise ValueError(f"H must be a non-negative integer, got {H}")
    H = int(H)
    if noise is not None and rng is None:
        raise ValueError("rng is required when noise is given")
    if schedule is not None and noise is None:
        raise ValueError("a noise schedule needs a noise model")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive and finite, got {dt}")
    d, f = plant.state_dim, plant.control_dim
    x = _as_vector(x0, d, "x0")
    times = t0 + dt * np.arange(H + 1)
    states = np.empty((H + 1, d))
    obs = np.empty((H + 1, d))
    actions = np.empty((H, f))
    sig_used = np.zeros((H + 1, d))
    for k in range(H + 1):
        states[k] = x
        if noise is None:
            eps = np.zeros(d)
        else:
            sigma = None if schedule is None else schedule.sigma_at(times[k])
            eps = np.asarray(noise.sample(rng, d, sigma=sigma), dtype=float)
            sig_used[k] = np.broadcast_to(noise.sigma if sigma is None else sigma, (d,))
        obs[k] = x + eps
        if k == H:
            break
        u = _as_vector(policy_fn(obs[k].copy(), float(times[k])), f, "policy output")
        actions[k] = u
        x = simulate_step(plant, x, u, dt, t=float(times[k]))
    return {
        "states_true": states,
        "observations": obs,
        "actions": actions,
        "times": times,
        "noise_sigma": sig_used,
    }

"""Tests for ros2_pilco.core.sim.plants: simulated plants, ZOH integration and trial rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from ros2_pilco.core.sim.noise import NoiseSchedule, make_noise
from ros2_pilco.core.sim.plants import (
    PLANTS,
    CartPole,
    make_plant,
    rollout_trial,
    simulate_step,
)


def _integrate(plant, x0, u, dt, steps):
    xs = [np.asarray(x0, dtype=float)]
    for k in range(steps):
        xs.append(simulate_step(plant, xs[-1], u, dt, t=k * dt))
    return np.array(xs)


def _cartpole_energy(p: CartPole, x: np.ndarray) -> np.ndarray:
    """Independent reference: kinetic + potential energy of cart and uniform pole."""
    xd, thd, th = x[..., 1], x[..., 2], x[..., 3]
    kin = 0.5 * (p.m1 + p.m2) * xd**2 + 0.5 * p.m2 * p.l * xd * thd * np.cos(th) + p.m2 * p.l**2 * thd**2 / 6
    return kin - 0.5 * p.m2 * p.g * p.l * np.cos(th)


def _cartpole_momentum(p: CartPole, x: np.ndarray) -> np.ndarray:
    return (p.m1 + p.m2) * x[..., 1] + 0.5 * p.m2 * p.l * x[..., 2] * np.cos(x[..., 3])


def test_metadata_is_consistent():
    for name, cls in PLANTS.items():
        p = cls()
        assert p.name == name
        assert p.state_dim == len(p.state_names) and p.control_dim == 1
        assert len(p.joint_names) == len(p.joint_position_idx) == len(p.joint_velocity_idx)
        assert all(0 <= i < p.state_dim for i in p.angle_idx)
        assert p.derivatives(0.0, np.zeros(p.state_dim), np.zeros(1)).shape == (p.state_dim,)
    assert CartPole().state_names == ("x", "x_dot", "theta_dot", "theta") and CartPole.angle_idx == (3,)
    assert make_plant("pendulum").angle_idx == (1,)
    assert CartPole().params == {"m1": 0.5, "m2": 0.5, "l": 0.5, "b": 0.1, "g": 9.82}


def test_cartpole_hanging_and_upright_are_equilibria():
    p = make_plant("cartpole")
    np.testing.assert_allclose(p.derivatives(0, np.zeros(4), np.zeros(1)), 0.0, atol=1e-15)
    np.testing.assert_allclose(p.derivatives(0, np.array([0.3, 0, 0, np.pi]), np.zeros(1)), 0.0, atol=1e-14)
    np.testing.assert_allclose(_integrate(p, np.zeros(4), [0.0], 0.1, 10), 0.0, atol=1e-15)


def test_cartpole_equations_of_motion_residual():
    """The explicit accelerations satisfy Eqs. (4-7) and (4-8) at random states."""
    rng = np.random.default_rng(0)
    p = make_plant("cartpole", m1=0.7, m2=0.3, l=0.6, b=0.2)
    for _ in range(20):
        x, u = rng.standard_normal(4) * 2, rng.standard_normal(1) * 5
        _, xdd, thdd, _ = p.derivatives(0, x, u)
        _, xd, thd, th = x
        r1 = (p.m1 + p.m2) * xdd + 0.5 * p.m2 * p.l * thdd * np.cos(th)
        r1 -= 0.5 * p.m2 * p.l * thd**2 * np.sin(th) + u[0] - p.b * xd
        r2 = 2 * p.l * thdd + 3 * xdd * np.cos(th) + 3 * p.g * np.sin(th)
        assert abs(r1) < 1e-12 and abs(r2) < 1e-12


@pytest.mark.parametrize(
    "m1,omega2",
    [
        (1e9, 3 * 9.82 / (2 * 0.5)),  # (almost) fixed cart: 3g / (2l)
        (0.5, 3 * 9.82 * 1.0 / (2 * 0.5 * (0.5 + 0.125))),  # free cart: 3g(m1+m2) / (2l(m1+m2/4))
    ],
)
def test_cartpole_small_oscillation_frequency(m1, omega2):
    p = make_plant("cartpole", m1=m1, b=0.0)
    th0 = 1e-4
    xs = _integrate(p, [0.0, 0.0, 0.0, th0], [0.0], 0.05, 60)
    t = 0.05 * np.arange(61)
    np.testing.assert_allclose(xs[:, 3] / th0, np.cos(np.sqrt(omega2) * t), atol=1e-5)


def test_cartpole_conserves_energy_and_momentum_without_friction():
    p = make_plant("cartpole", b=0.0)
    xs = _integrate(p, [0.0, 0.3, 4.0, 2.0], [0.0], 0.1, 50)  # large swings, 5 s
    e = _cartpole_energy(p, xs)
    assert np.abs(e - e[0]).max() < 1e-8 * abs(e[0])
    mom = _cartpole_momentum(p, xs)
    assert np.abs(mom - mom[0]).max() < 1e-9


def test_cartpole_work_energy_balance_with_constant_force():
    """b = 0, constant u: E(T) - E(0) = u (x(T) - x(0))."""
    p = make_plant("cartpole", b=0.0)
    xs = _integrate(p, [0.0, 0.0, 0.0, 0.5], [2.0], 0.1, 20)
    e = _cartpole_energy(p, xs)
    np.testing.assert_allclose(e - e[0], 2.0 * (xs[:, 0] - xs[0, 0]), atol=1e-9)


def test_cartpole_friction_dissipates_energy():
    p = make_plant("cartpole", b=0.5)
    e = _cartpole_energy(p, _integrate(p, [0.0, 1.0, 3.0, 1.0], [0.0], 0.1, 30))
    assert np.all(np.diff(e) < 0)


def test_second_order_step_response():
    p = make_plant("second_order")
    xs = _integrate(p, [0.0, 0.0], [1.0], 0.5, 60)
    t = 0.5 * np.arange(61)
    wd = np.sqrt(3) / 2
    ref = 1 - np.exp(-t / 2) * (np.cos(wd * t) + np.sin(wd * t) / np.sqrt(3))  # 1/(s^2+s+1) step
    np.testing.assert_allclose(xs[:, 0], ref, atol=1e-9)
    np.testing.assert_allclose(xs[-1], [1.0, 0.0], atol=1e-5)  # steady state 1 (DC gain 1)


def test_first_order_step_response():
    p = make_plant("first_order")
    xs = _integrate(p, [0.0], [1.0], 0.1, 50)
    t = 0.1 * np.arange(51)
    np.testing.assert_allclose(xs[:, 0], 1 - np.exp(-t), atol=1e-10)


def test_pendulum_oscillation_and_energy():
    p = make_plant("pendulum", b=0.0)
    th0 = 1e-4
    xs = _integrate(p, [0.0, th0], [0.0], 0.05, 60)
    t = 0.05 * np.arange(61)
    np.testing.assert_allclose(xs[:, 1] / th0, np.cos(np.sqrt(p.g / p.l) * t), atol=1e-5)
    big = _integrate(p, [1.0, 2.5], [0.0], 0.1, 50)
    e = 0.5 * p.m * p.l**2 * big[:, 0] ** 2 - p.m * p.g * p.l * np.cos(big[:, 1])
    assert np.abs(e - e[0]).max() < 1e-8 * abs(e[0])
    # constant torque u balances gravity at sin(theta) = u / (m g l)
    q = make_plant("pendulum")
    th = np.arcsin(0.5)
    np.testing.assert_allclose(q.derivatives(0, np.array([0.0, th]), np.array([0.5 * 9.82])), 0.0, atol=1e-14)


def test_make_plant_validation():
    with pytest.raises(ValueError, match="unknown plant 'cartpol'"):
        make_plant("cartpol")
    with pytest.raises(ValueError, match=r"unknown parameters \['mass'\]"):
        make_plant("cartpole", mass=1.0)
    with pytest.raises(ValueError, match="m1 must be > 0"):
        make_plant("cartpole", m1=-1.0)
    with pytest.raises(ValueError, match="b must be >= 0"):
        make_plant("pendulum", b=-0.1)
    with pytest.raises(ValueError, match="finite number"):
        make_plant("cartpole", l=float("nan"))
    with pytest.raises(ValueError, match=r"unknown parameters \['b'\]"):
        make_plant("first_order", b=1.0)


def test_simulate_step_validation():
    p = make_plant("cartpole")
    with pytest.raises(ValueError, match="state"):
        simulate_step(p, np.zeros(3), [0.0], 0.1)
    with pytest.raises(ValueError, match="control"):
        simulate_step(p, np.zeros(4), [np.nan], 0.1)
    with pytest.raises(ValueError, match="dt"):
        simulate_step(p, np.zeros(4), [0.0], 0.0)


def test_rollout_zero_order_hold_and_observations():
    p = make_plant("cartpole")
    seen = []

    def policy(y, t):
        seen.append((y.copy(), t))
        return [np.sin(3 * t) * 5]

    noise = make_noise("gaussian", [0.01, 0.02, 0.03, 0.04])
    x0 = np.array([0.0, 0.0, 0.0, 0.1])
    out = rollout_trial(p, policy, x0, 15, 0.1, noise, np.random.default_rng(4), t0=2.0)
    assert out["states_true"].shape == (16, 4) and out["observations"].shape == (16, 4)
    assert out["actions"].shape == (15, 1) and out["times"].shape == (16,)
    np.testing.assert_allclose(out["times"], 2.0 + 0.1 * np.arange(16))
    for k in range(15):  # ZOH: each step integrates the true state with the held action
        nxt = simulate_step(p, out["states_true"][k], out["actions"][k], 0.1)
        np.testing.assert_allclose(out["states_true"][k + 1], nxt, rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(seen[k][0], out["observations"][k])  # the policy sees y, not x
        assert seen[k][1] == pytest.approx(out["times"][k])
    rng = np.random.default_rng(4)
    eps = np.array([noise.sample(rng, 4) for _ in range(16)])
    np.testing.assert_allclose(out["observations"] - out["states_true"], eps, atol=1e-15)
    np.testing.assert_allclose(out["noise_sigma"], np.tile([0.01, 0.02, 0.03, 0.04], (16, 1)))


def test_rollout_without_noise_and_with_schedule():
    p = make_plant("first_order")
    out = rollout_trial(p, lambda y, t: [1.0], np.zeros(1), 10, 0.1, None, None)
    np.testing.assert_array_equal(out["observations"], out["states_true"])
    np.testing.assert_allclose(out["states_true"][:, 0], 1 - np.exp(-0.1 * np.arange(11)), atol=1e-10)
    sched = NoiseSchedule.parse("0.01,0.5:0.2")
    out = rollout_trial(
        p, lambda y, t: [0.0], np.zeros(1), 10, 0.1, make_noise("gaussian", 0.01), np.random.default_rng(0),
        schedule=sched,
    )
    np.testing.assert_allclose(out["noise_sigma"][:, 0], [0.01] * 5 + [0.2] * 6)


def test_rollout_validation():
    p = make_plant("cartpole")
    noise = make_noise("gaussian", 0.01)
    with pytest.raises(ValueError, match="rng"):
        rollout_trial(p, lambda y, t: [0.0], np.zeros(4), 5, 0.1, noise, None)
    with pytest.raises(ValueError, match="policy output"):
        rollout_trial(p, lambda y, t: [0.0, 1.0], np.zeros(4), 5, 0.1, None, None)
    with pytest.raises(ValueError, match="policy output"):
        rollout_trial(p, lambda y, t: [np.nan], np.zeros(4), 5, 0.1, None, None)
    with pytest.raises(ValueError, match="x0"):
        rollout_trial(p, lambda y, t: [0.0], np.zeros(2), 5, 0.1, None, None)
    with pytest.raises(ValueError, match="H"):
        rollout_trial(p, lambda y, t: [0.0], np.zeros(4), -1, 0.1, None, None)


# --- a user's own model: file.py:Class, module:Class, entry point ------------------------------
USER_PLANT = '''
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ros2_pilco.core.sim.plants import Plant


@dataclass(frozen=True)
class Leaky(Plant):
    """x' = -a x + b u (no class-level names: the scenario gives them)."""

    a: float = 2.0
    b: float = 0.5
    _positive: ClassVar[tuple[str, ...]] = ("a",)

    def derivatives(self, t, x, u):
        return np.array([-self.a * x[0] + self.b * u[0]])


@dataclass(frozen=True)
class Named(Leaky):
    name: ClassVar[str] = "named"
    state_names: ClassVar[tuple[str, ...]] = ("p", "q")
    control_names: ClassVar[tuple[str, ...]] = ("u",)


class NotAPlant:
    pass
'''


def _user_module(tmp_path, name="user_plants"):
    path = tmp_path / f"{name}.py"
    path.write_text(USER_PLANT)
    return path


def test_a_model_from_a_file_gets_the_scenarios_names_and_integrates_its_own_ode(tmp_path):
    from ros2_pilco.core.sim.plants import plant_from_settings

    path = _user_module(tmp_path)
    p = plant_from_settings(f"{path}:Leaky", {"a": 1.0}, ["level"], 1, "tank")
    assert (p.name, p.state_names, p.control_names, p.params) == ("tank", ("level",), ("u0",), {"a": 1.0, "b": 0.5})
    x1 = simulate_step(p, np.array([0.0]), np.array([2.0]), 0.5)  # x' = -x + 1 from 0: 1 - exp(-t)
    np.testing.assert_allclose(x1, [1.0 - np.exp(-0.5)], rtol=1e-9)
    with pytest.raises(ValueError, match="parameter a must be > 0"):
        plant_from_settings(f"{path}:Leaky", {"a": -1.0}, ["level"], 1)
    with pytest.raises(ValueError, match=r"unknown parameters \['c'\] for plant"):
        plant_from_settings(f"{path}:Leaky", {"c": 1.0}, ["level"], 1)
    with pytest.raises(ValueError, match=r"has 2 states \['p', 'q'\]; the scenario's plant.state_names has 1"):
        plant_from_settings(f"{path}:Named", {}, ["level"], 1)
    with pytest.raises(ValueError, match="must be a dataclass subclass of ros2_pilco.core.sim.plants.Plant"):
        plant_from_settings(f"{path}:NotAPlant", {}, ["level"], 1)
    with pytest.raises(ValueError, match=r"user_plants.py has no 'Missing'"):
        plant_from_settings(f"{path}:Missing", {}, ["level"], 1)
    with pytest.raises(ValueError, match=r"no such file"):
        plant_from_settings(f"{tmp_path / 'nope.py'}:Leaky", {}, ["level"], 1)
    with pytest.raises(ValueError, match=r"is external \(plant.model is null\): it runs on a robot behind the bridge"):
        plant_from_settings(None, {}, ["level"], 1, "tank")


def test_a_model_from_a_module_on_the_python_path_and_an_import_error_in_one_line(tmp_path, monkeypatch):
    _user_module(tmp_path, "my_lab_plants")
    (tmp_path / "broken_plants.py").write_text("import numpy\nraise RuntimeError('calibration file missing')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    p = make_plant("my_lab_plants:Named", a=3.0)
    assert p.name == "named" and p.derivatives(0, np.array([1.0, 0.0]), np.array([0.0]))[0] == -3.0
    with pytest.raises(ValueError, match=r"plant model 'broken_plants:X' could not be loaded: RuntimeError: "
                                         r"calibration file missing"):
        make_plant("broken_plants:X")


def test_an_installed_package_registers_a_model_under_the_entry_point_group(tmp_path, monkeypatch):
    from ros2_pilco.core.sim.plants import ENTRY_POINT_GROUP, resolve_model

    _user_module(tmp_path, "lab_sim")
    info = tmp_path / "lab_sim-1.0.dist-info"  # what `pip install` leaves for a package with entry points
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-sim\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nleaky_tank = lab_sim:Leaky\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    cls = resolve_model("leaky_tank")
    assert cls.__name__ == "Leaky" and make_plant("leaky_tank", a=4.0).params == {"a": 4.0, "b": 0.5}
    with pytest.raises(ValueError, match=r"unknown plant 'leaky'; built-in: .*entry points \(ros2_pilco.plants\): "
                                         r"leaky_tank; or give module:Class"):
        resolve_model("leaky")

"""Scenario loading: shipped YAML files, round trips and every validation error path."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros2_pilco.core.config.scenario import Scenario, list_scenarios, load_scenario

SHIPPED = ("cartpole", "cartpole_rbf", "first_order", "pendulum", "second_order")


def _raw(name: str = "cartpole") -> dict:
    return load_scenario(name).to_dict()


def _write(tmp_path: Path, data: dict, name: str = "my.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data), encoding="utf-8")
    return p


# --- shipped scenarios ---------------------------------------------------------------
def test_list_scenarios_has_the_shipped() -> None:
    assert set(SHIPPED) <= set(list_scenarios())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_round_trip(name: str, tmp_path: Path) -> None:
    s = load_scenario(name)
    assert s.name == name and s.source == f"{name}.yaml"
    assert s.dt == 0.1  # 10 Hz control (section 4-1)
    assert s.initial_state.mu0.shape == (s.state_dim,)
    assert s.initial_state.sigma0.shape == (s.state_dim, s.state_dim)
    again = load_scenario(_write(tmp_path, s.to_dict(), f"{name}_copy.yaml"))
    assert again == s and again.to_dict() == s.to_dict()
    assert Scenario.from_dict(s.to_dict()) == s


def test_shipped_files_are_commented() -> None:
    for name in set(SHIPPED) - {"cartpole_rbf"}:  # it says only what differs from cartpole
        text = (Path(__file__).parents[2] / "ros2_pilco" / "scenarios" / f"{name}.yaml").read_text()
        assert sum(line.lstrip().startswith("#") or " # " in line for line in text.splitlines()) >= 10


def test_cartpole_settings_match_the_thesis() -> None:
    s = load_scenario("cartpole")
    assert s.plant.state_names == ("x", "x_dot", "theta_dot", "theta") and s.angle_idx == (3,)
    assert (s.horizon, s.trial_duration) == (40, pytest.approx(4.0))
    np.testing.assert_array_equal(s.initial_state.mu0, np.zeros(4))
    np.testing.assert_allclose(s.initial_state.sigma0, 0.1**2 * np.eye(4), rtol=1e-15)
    assert (s.cost.type, s.cost.width, s.cost.pole_length) == ("cartpole", 0.25, 0.5)
    assert (s.controller.num_basis, s.controller.u_max, s.controller.noise_std) == (100, 10.0, 0.01)
    assert (s.controller.lengthscale_original, s.controller.lengthscale_augmented) == (1.0, 0.7)
    assert (s.noise.kind, s.noise.std) == ("gaussian", 0.01)
    assert (s.learning.initial_random_trials, s.learning.max_trials) == (1, 15)
    assert s.learning.max_pseudo_inputs == 300
    assert s.success.target == (0.0, None, None, math.pi)
    a = s.apilco
    assert (a.window, a.confidence, a.excluded_states, a.decision) == (30, 0.99, (2,), "all")
    assert a.weights == pytest.approx((1 / 3, 1 / 3, 0.0, 1 / 3))  # Eq. (7-5)
    assert a.variance_trial_duration == 50.0


def test_second_order_settings_match_section_4_2_1() -> None:
    s = load_scenario("second_order")
    assert s.cost.target == (1.0, 0.0) and s.horizon == 40  # Eq. (4-6), 4 s trials
    assert (s.controller.num_basis, s.controller.u_max) == (5, 10.0)
    np.testing.assert_allclose(s.initial_state.sigma0, 0.01 * np.eye(2))  # Eq. (4-4)


def test_scenario_is_frozen() -> None:
    s = load_scenario("cartpole")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.dt = 0.2  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.plant.params["l"] = 1.0  # type: ignore[index]


# --- shorthands -------------------------------------------------------------------------
def test_std_shorthand_equals_explicit_cov() -> None:
    raw = _raw()
    raw["initial_state"] = {"mean": [0, 0, 0, 0], "std": [0.1, 0.2, 0.3, 0.4]}
    s = Scenario.from_dict(raw)
    np.testing.assert_allclose(s.initial_state.sigma0, np.diag([0.01, 0.04, 0.09, 0.16]))


def test_trial_duration_gives_horizon() -> None:
    raw = _raw()
    del raw["horizon"]
    raw["trial_duration"] = 2.5  # chapter 4 trials
    assert Scenario.from_dict(raw).horizon == 25


def test_pi_strings_in_float_fields() -> None:
    raw = _raw()
    raw["success"]["target"] = [0.0, None, None, "-pi"]
    assert Scenario.from_dict(raw).success.target[3] == -math.pi


def test_apilco_weights_default_to_equal_on_kept_states() -> None:
    raw = _raw()
    raw["apilco"]["weights"] = []
    assert Scenario.from_dict(raw).apilco.weights == pytest.approx((1 / 3, 1 / 3, 0, 1 / 3))


# --- validation errors --------------------------------------------------------------------
def _set(path: str, value: object):
    def mutate(raw: dict) -> None:
        *parents, leaf = path.split(".")
        node = raw
        for p in parents:
            node = node[p]
        if value is _DELETE:
            del node[leaf]
        else:
            node[leaf] = value
    return mutate


_DELETE = object()
PSD_FAIL = [[0.01, 0.02, 0, 0], [0.02, 0.01, 0, 0], [0, 0, 0.01, 0], [0, 0, 0, 0.01]]

BAD = [
    (_set("bogus", 1), "bogus is not a known key"),
    (_set("cost.widht", 0.3), "cost.widht is not a known key"),
    (_set("dt", _DELETE), "dt is required"),
    (_set("cost.type", _DELETE), "cost.type is required"),
    (_set("dt", "fast"), "dt must be a number"),
    (_set("dt", True), "dt must be a number"),
    (_set("dt", float("nan")), "dt must be finite"),
    (_set("dt", float("inf")), "dt must be finite"),
    (_set("dt", 0.0), "dt must be > 0"),
    (_set("dt", -0.1), "dt must be > 0"),
    (_set("horizon", 0), "horizon must be >= 1"),
    (_set("horizon", 40.0), "horizon must be of type int"),
    (_set("horizon", True), "horizon must be of type int"),
    (_set("trial_duration", 4.0), "trial_duration and horizon are exclusive"),
    (_set("seed", -1), "seed must be >= 0"),
    (_set("name", 3), "name must be of type str"),
    (_set("plant", [1, 2]), "plant must be a mapping"),
    (_set("plant.angle_idx", [4]), "plant.angle_idx[0] must be a state index in [0, 3]"),
    (_set("plant.angle_idx", [3, 3]), "plant.angle_idx must be unique"),
    (_set("plant.state_names", ["x", "x"]), "plant.state_names must be unique"),
    (_set("plant.control_dim", 0), "plant.control_dim must be >= 1"),
    (_set("plant.params", {"l": "long"}), "plant.params.l must be a number"),
    (_set("plant.model", "bad model"), "plant.model must be a model name, module:Class or file.py:Class"),
    (_set("plant.joints", []), "plant.joints must list the plant's joints"),
    (_set("plant.joints", [{"name": "cart", "position": "x", "velocity": "x_dot"}]),
     "plant.joints must place every state; theta_dot, theta belong(s) to no joint"),
    (_set("plant.joints", [{"name": "a", "position": "x", "velocity": "x_dot"},
                           {"name": "a", "position": "theta", "velocity": "theta_dot"}]),
     "plant.joints names must be unique"),
    (_set("plant.joints", [{"name": "a", "position": "x", "velocity": "x_dot"},
                           {"name": "b", "position": "theta", "velocity": "x_dot"}]),
     "plant.joints use the state(s) x_dot more than once"),
    (_set("plant.joints", [{"name": "a", "position": "x", "velocity": "x_dot"},
                           {"name": "b", "position": "pole", "velocity": "theta_dot"}]),
     "plant.joints[1].position must name a state (x, x_dot, theta_dot, theta), got 'pole'"),
    (_set("plant.joints", [{"name": "a", "position": "x", "velocity": "x_dot"},
                           {"name": "b", "position": "theta", "velocity": None}]),
     "plant.joints either every joint or no joint has a velocity state"),
    (_set("plant.joints", [{"name": "a", "position": "x", "speed": "x_dot"}]),
     "plant.joints[0].speed is not a known key"),
    (_set("plant.actuated", ["wheel"]),
     "plant.actuated[0] must be a joint name (cart_slider, pole_hinge), got 'wheel'"),
    (_set("plant.actuated", []), "plant.actuated must name 1 joint(s), one per control"),
    (_set("plant.max_effort", [10.0, 10.0]), "plant.max_effort must give 1 limit(s), one per control"),
    (_set("plant.max_effort", [0.0]), "plant.max_effort[0] must be > 0"),
    (_set("plant.max_effort", [5.0]), "controller.u_max (10) exceeds plant.max_effort[0] (5): the policy's "
                                      "saturation must stay within the actuator limit"),
    (_set("plant.reset", {"mode": "teleport"}), "plant.reset.mode must be one of simulated, routine, operator"),
    (_set("plant.reset", {"mode": "routine", "settle_tolerance": [0.1] * 4}), "plant.reset.service is required for "
                                                                              "reset mode routine"),
    (_set("plant.reset", {"mode": "routine", "service": "/home"}), "plant.reset.settle_tolerance is required for "
                                                                   "reset mode routine"),
    (_set("plant.reset", {"mode": "routine", "service": "/home", "settle_tolerance": [0.1]}),
     "plant.reset.settle_tolerance must have 4 entries"),
    (_set("plant.reset", {"mode": "operator", "service": "/home"}), "plant.reset.service is only used by reset mode "
                                                                    "routine"),
    (_set("plant.reset", {"mode": "operator", "settle_time": 0.0}), "plant.reset.settle_time must be > 0"),
    (_set("initial_state.mean", [0, 0, 0]), "initial_state.mean must have 4 entries"),
    (_set("initial_state.mean", [0, 0, 0, float("nan")]), "initial_state.mean[3] must be finite"),
    (_set("initial_state.mean", 0.0), "initial_state.mean must be a list"),
    (_set("initial_state.cov", np.eye(3).tolist()), "initial_state.cov must be 4x4"),
    (_set("initial_state.cov", [[1, 0], [0, 1, 0]]), "initial_state.cov must be a square matrix"),
    (_set("initial_state.cov", PSD_FAIL), "initial_state.cov must be positive semi-definite"),
    (_set("initial_state.cov", [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     "initial_state.cov must be symmetric"),
    (_set("initial_state.std", [0.1] * 4), "initial_state.std and cov are exclusive"),
    (_set("cost.type", "quadratic"), "cost.type must be one of cartpole, target"),
    (_set("cost.width", 0.0), "cost.width must be > 0"),
    (_set("cost.pole_length", None), "cost.pole_length must be > 0"),
    (_set("cost.target", [0, 0, 0, 3.1]), "cost.target is only used by the target cost"),
    (_set("controller.type", "pid"), "controller.type must be one of linear, rbf, gp"),
    (_set("controller.num_basis", 0), "controller.num_basis must be >= 1"),
    (_set("controller.u_max", -1.0), "controller.u_max must be > 0"),
    (_set("controller.noise_std", 0.0), "controller.noise_std must be > 0"),
    (_set("noise.kind", "laplace"), "noise.kind must be one of"),
    (_set("noise.std", -0.01), "noise.std must be >= 0"),
    (_set("noise.params", {"alpha": 3.0}), "noise.params.alpha is not a parameter of gaussian"),
    (_set("noise.schedule", [[10.0, 0.02], [5.0, 0.03]]), "noise.schedule[1] times must be strictly"),
    (_set("noise.schedule", [[10.0, 0.02, 1.0]]), "noise.schedule[0] must have 2 entries"),
    (_set("noise.schedule", [[-1.0, 0.02]]), "noise.schedule[0] must have t >= 0"),
    (_set("learning.max_trials", 0), "learning.max_trials must be >= 1"),
    (_set("learning.gp_restarts", -1), "learning.gp_restarts must be >= 0"),
    (_set("learning.policy_search_seconds", -1.0), "learning.policy_search_seconds must be a finite number >= 0"),
    (_set("learning.policy_input_noise", "measured"),
     "learning.policy_input_noise must be one of model, sigma_pi, none"),
    (_set("learning.stop_when_solved", "yes"), "learning.stop_when_solved must be of type bool"),
    (_set("success.target", [0.0, None, None]), "success.tolerance must match target length"),
    (_set("success.tolerance", [0.2, None, 0.1, 0.2]), "success.tolerance[2] must be null exactly"),
    (_set("success.tolerance", [0.2, None, None, -0.2]), "success.tolerance[3] must be > 0"),
    (_set("success.target", [None] * 4), "success.tolerance[0] must be null exactly"),
    (_set("success.window", 5.0), "success.window must not exceed the trial duration"),
    (_set("apilco.confidence", 1.5), "apilco.confidence must be in (0, 1)"),
    (_set("apilco.window", 1), "apilco.window must be >= 2"),
    (_set("apilco.excluded_states", [1]), "apilco.excluded_states entry 1 must index a state with weight 0"),
    (_set("apilco.weights", [1.0, 1.0, 0.0]), "apilco.weights must have 4 entries"),
    (_set("apilco.weights", [1.0, -1.0, 0.0, 1.0]), "apilco.weights must be >= 0"),
    (_set("apilco.decision", "majority"), "apilco.decision must be one of all, any"),
    (_set("apilco.variance_trial_duration", 1.0), "apilco.variance_trial_duration must cover"),
]


@pytest.mark.parametrize("mutate, message", BAD, ids=[m for _, m in BAD])
def test_invalid_values_name_file_and_key(mutate, message: str, tmp_path: Path) -> None:
    raw = _raw()
    mutate(raw)
    path = _write(tmp_path, raw, "broken.yaml")
    with pytest.raises(ValueError) as err:
        load_scenario(path)
    assert str(err.value).startswith("broken.yaml: "), str(err.value)
    assert message in str(err.value), str(err.value)


def test_cartpole_cov_message_exactly(tmp_path: Path) -> None:
    raw = _raw()
    raw["initial_state"]["cov"] = np.eye(2).tolist()
    with pytest.raises(ValueError, match=r"^cartpole\.yaml: initial_state\.cov must be 4x4$"):
        load_scenario(_write(tmp_path, raw, "cartpole.yaml"))


def test_target_cost_errors() -> None:
    raw = _raw("second_order")
    raw["cost"]["target"] = [1.0]
    with pytest.raises(ValueError, match=r"cost\.weights must match target length"):
        Scenario.from_dict(raw)
    raw["cost"]["weights"] = [1.0]
    with pytest.raises(ValueError, match=r"cost\.target must have 2 entries"):
        Scenario.from_dict(raw)
    raw = _raw("second_order")
    raw["cost"]["target"] = [None, 0.0]
    with pytest.raises(ValueError, match=r"cost\.weights\[0\] must be 0 where target is null"):
        Scenario.from_dict(raw)
    raw = _raw("pendulum")
    raw["cost"]["augment_angles"] = False
    with pytest.raises(ValueError, match=r"cost\.target must have 2 entries"):
        Scenario.from_dict(raw)
    raw = _raw("pendulum")
    raw["cost"] = {"type": "cartpole", "width": 0.25, "pole_length": 0.5}
    with pytest.raises(ValueError, match=r"cost\.type cartpole needs the state"):
        Scenario.from_dict(raw)


def test_noise_kind_parameters() -> None:
    raw = _raw()
    raw["noise"].update(kind="student_t", params={})
    with pytest.raises(ValueError, match=r"noise\.params\.nu is required for student_t"):
        Scenario.from_dict(raw)
    raw["noise"].update(kind="salt_pepper", params={"a": 0.015}, schedule=[[10.0, 0.02]])
    with pytest.raises(ValueError, match=r"noise\.params\.a must be > 0 and >= every std"):
        Scenario.from_dict(raw)
    raw["noise"]["params"] = {"a": 0.05}
    assert Scenario.from_dict(raw).noise.params["a"] == 0.05


def test_trial_duration_must_be_multiple_of_dt() -> None:
    raw = _raw()
    del raw["horizon"]
    raw["trial_duration"] = 2.55
    with pytest.raises(ValueError, match=r"trial_duration must be a positive multiple of dt"):
        Scenario.from_dict(raw, source="x.yaml")


def test_file_level_errors(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("dt: [unclosed\n")
    with pytest.raises(ValueError, match=r"^bad\.yaml: not valid YAML"):
        load_scenario(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=r"^bad\.yaml: <top level> must be a mapping"):
        load_scenario(p)
    p.write_text("")
    with pytest.raises(ValueError, match=r"^bad\.yaml: name is required"):
        load_scenario(p)
    with pytest.raises(ValueError, match=r"unknown scenario 'nosuch'; shipped: cartpole"):
        load_scenario("nosuch")
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "missing.yaml")


# --- extends -------------------------------------------------------------------------------
def test_cartpole_rbf_is_cartpole_with_the_classic_controller_and_a_larger_search_budget() -> None:
    base, rbf = _raw("cartpole"), _raw("cartpole_rbf")
    assert rbf["controller"] == {**base["controller"], "type": "rbf", "num_basis": 10}
    assert rbf["learning"] == {**base["learning"], "policy_iters": 600, "stall_fresh_starts": 3,
                               "stall_screen_iters": 150}
    for key in set(base) - {"name", "description", "controller", "learning"}:
        assert rbf[key] == base[key], key


def test_extends_merges_sections_and_resolves_paths_from_the_extending_file(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.yaml").write_text("extends: second_order\nname: base\nhorizon: 20\n")
    child = tmp_path / "child.yaml"
    child.write_text("extends: sub/base.yaml\nname: child\nlearning: {max_trials: 2}\n")
    s = load_scenario(child)
    ref = load_scenario("second_order")
    assert (s.name, s.source, s.horizon, s.learning.max_trials) == ("child", "child.yaml", 20, 2)
    assert s.learning.policy_iters == ref.learning.policy_iters and s.plant == ref.plant


def test_extends_errors_name_the_problem(tmp_path: Path) -> None:
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("extends: b.yaml\nname: a\n")
    b.write_text("extends: a.yaml\nname: b\n")
    with pytest.raises(ValueError, match=r"^a\.yaml: 'extends' forms a cycle"):
        load_scenario(a)
    a.write_text("extends: 3\nname: a\n")
    with pytest.raises(ValueError, match=r"^a\.yaml: 'extends' must name a scenario or a YAML file, got 3"):
        load_scenario(a)
    a.write_text("extends: nosuch\nname: a\n")
    with pytest.raises(ValueError, match=r"unknown scenario 'nosuch'"):
        load_scenario(a)
    b.write_text("- 1\n")
    a.write_text("extends: b.yaml\nname: a\n")
    with pytest.raises(ValueError, match=r"^a\.yaml: the scenario it extends \('b\.yaml'\) is not a mapping"):
        load_scenario(a)
    a.write_text("extends: cartpole\nname: a\ncontroller: {num_basis: 0}\n")
    with pytest.raises(ValueError, match=r"^a\.yaml: controller\.num_basis"):
        load_scenario(a)


# --- overrides ------------------------------------------------------------------------------
def test_with_overrides() -> None:
    s = load_scenario("cartpole")
    o = s.with_overrides({"trials": "3", "seed": 7, "controller.type": "rbf",
                          "noise": {"schedule": [[10.0, 0.02]]}, "learning.policy_iters": "20"})
    assert (o.learning.max_trials, o.seed, o.controller.type) == (3, 7, "rbf")
    assert o.noise.schedule == ((10.0, 0.02),) and o.noise.std == 0.01  # merged, not replaced
    assert o.learning.policy_iters == 20
    assert s.learning.max_trials == 15 and s.seed == 0  # original untouched
    assert s.with_overrides({"trial_duration": 2.5}).horizon == 25
    assert s.with_overrides({}) == s


def test_with_overrides_float_strings() -> None:
    o = load_scenario("cartpole").with_overrides({"noise.std": "2e-2", "dt": "0.05"})
    assert (o.noise.std, o.dt) == (0.02, 0.05)


def test_with_overrides_errors_name_the_key() -> None:
    s = load_scenario("cartpole")
    with pytest.raises(ValueError, match=r"^cartpole\.yaml \(overrides\): learning\.max_trials must be >= 1"):
        s.with_overrides({"trials": 0})
    with pytest.raises(ValueError, match=r"learning\.max_trails is not a known key"):
        s.with_overrides({"learning.max_trails": 3})
    with pytest.raises(ValueError, match=r"dt\.x does not name a section"):
        s.with_overrides({"dt.x": 1})


def test_to_dict_is_plain_json_data() -> None:
    import json

    d = load_scenario("cartpole").to_dict()
    assert json.loads(json.dumps(d)) == d  # lists / floats / None only
    assert "source" not in d and d["horizon"] == 40


# --- behaviour helpers ----------------------------------------------------------------------
def _solved_trajectory(theta_end: float, x_end: float = 0.0) -> np.ndarray:
    t = np.arange(41) * 0.1
    x = np.zeros((41, 4))
    x[:, 0] = np.where(t >= 3.0, x_end, 1.0)
    x[:, 3] = np.where(t >= 3.0, theta_end, 0.0)
    return x


def test_success_criterion_cartpole() -> None:
    s = load_scenario("cartpole")
    ok = lambda tr: s.success.is_solved(tr, s.dt, s.angle_idx)  # noqa: E731
    assert ok(_solved_trajectory(math.pi))
    assert ok(_solved_trajectory(math.pi + 0.19, 0.19))
    assert ok(_solved_trajectory(-math.pi))  # pi + 2k pi
    assert ok(_solved_trajectory(3 * math.pi - 0.1))
    assert not ok(_solved_trajectory(math.pi + 0.21))
    assert not ok(_solved_trajectory(math.pi, 0.25))
    tr = _solved_trajectory(math.pi)
    tr[30, 3] = 0.0  # the first sample of the last second (t = 3.0 s) still counts
    assert not ok(tr)
    tr = _solved_trajectory(math.pi)
    tr[29, 3] = 0.0  # t = 2.9 s is outside the window
    assert ok(tr)
    with pytest.raises(ValueError, match="window needs 11"):
        ok(tr[:5])
    with pytest.raises(ValueError, match="finite"):
        ok(np.full((41, 4), np.nan))


def test_success_criterion_without_angle_wrap() -> None:
    s = load_scenario("second_order")
    x = np.tile([1.05, 0.0], (41, 1))
    assert s.success.is_solved(x, s.dt)
    x[-1, 0] = 1.0 + 2 * math.pi  # not an angle: no wrapping
    assert not s.success.is_solved(x, s.dt)


def test_direct_construction_validates() -> None:
    s = load_scenario("cartpole")
    with pytest.raises(ValueError, match="dt must be > 0"):
        dataclasses.replace(s, dt=-1.0)
    with pytest.raises(ValueError, match="initial_state.mean must have 4 entries"):
        dataclasses.replace(s, initial_state=dataclasses.replace(
            s.initial_state, mean=(0.0,) * 3))
    assert copy.deepcopy(s.to_dict()) == s.to_dict()


# --- plants: joints, actuators, limits, reset, external plants --------------------------------
def _external(**plant) -> dict:
    raw = _raw("second_order")
    raw["plant"] = {"name": "my_axis", "model": None, "state_names": ["x", "x_dot"], "control_dim": 1,
                    "joints": [{"name": "axis_1", "position": "x", "velocity": "x_dot"}],
                    "actuated": ["axis_1"], "max_effort": [10.0], **plant}
    return raw


def test_the_shipped_simulated_plants_spell_out_the_whole_plant_section() -> None:
    for name in set(SHIPPED) - {"cartpole_rbf"}:
        text = (Path(__file__).parents[2] / "ros2_pilco" / "scenarios" / f"{name}.yaml").read_text()
        plant = yaml.safe_load(text)["plant"]
        assert {"model", "joints", "actuated", "max_effort", "reset"} <= set(plant), name
        s = load_scenario(name)
        assert s.plant.model == name and not s.plant.external and s.plant.reset.mode == "simulated"
        assert s.plant.max_effort == (s.controller.u_max,)
    c = load_scenario("cartpole").plant
    assert [(j.name, j.position, j.velocity) for j in c.joints] == [("cart_slider", "x", "x_dot"),
                                                                     ("pole_hinge", "theta", "theta_dot")]
    assert c.actuated == ("cart_slider",)


def test_a_plant_section_naming_a_built_in_model_gets_its_joints_limit_and_reset(tmp_path: Path) -> None:
    raw = _raw("cartpole")
    raw["plant"] = {"name": "cartpole", "state_names": ["x", "x_dot", "theta_dot", "theta"], "angle_idx": [3],
                    "control_dim": 1, "params": {}}
    s = load_scenario(_write(tmp_path, raw))
    ref = load_scenario("cartpole").plant
    assert (s.plant.model, s.plant.joints, s.plant.actuated, s.plant.max_effort, s.plant.reset) == \
        (ref.model, ref.joints, ref.actuated, ref.max_effort, ref.reset)
    raw["plant"]["state_names"] = ["x", "x_dot", "theta"]
    raw["plant"]["angle_idx"] = [2]
    with pytest.raises(ValueError, match=r"plant\.joints is required: state_names do not match the cartpole model"):
        load_scenario(_write(tmp_path, raw))


def test_an_external_plant_needs_no_python_and_resets_by_operator_unless_told(tmp_path: Path) -> None:
    s = load_scenario(_write(tmp_path, _external(), "robot.yaml"))
    assert s.plant.external and s.plant.model is None and s.plant.params == {}
    assert s.plant.reset.mode == "operator" and s.plant.reset.timeout == 0.0
    r = load_scenario(_write(tmp_path, _external(reset={"mode": "routine", "service": "/robot/home",
                                                        "settle_tolerance": [0.01, None]}), "robot2.yaml")).plant.reset
    assert (r.mode, r.service, r.settle_tolerance, r.settle_time, r.timeout) == \
        ("routine", "/robot/home", (0.01, None), 1.0, 60.0)
    two = _external(state_names=["q1", "q2", "q1_dot", "q2_dot"], control_dim=2, max_effort=[10.0, 12.0],
                    joints=[{"name": "j1", "position": "q1", "velocity": "q1_dot"},
                            {"name": "j2", "position": "q2", "velocity": "q2_dot"}], actuated=["j2", "j1"])
    two.update(initial_state={"mean": [0.0] * 4, "std": [0.1] * 4},
               cost={"type": "target", "width": 0.25, "target": [1.0, 0, 0, 0], "weights": [1.0, 0, 0, 0]},
               success={"window": 1.0, "target": [1.0, None, None, None], "tolerance": [0.1, None, None, None]})
    two["apilco"]["weights"] = []
    s = load_scenario(_write(tmp_path, two, "arm.yaml"))
    assert s.plant.actuated == ("j2", "j1") and s.plant.max_effort == (10.0, 12.0)


@pytest.mark.parametrize("plant, message", [
    ({"max_effort": None}, "plant.max_effort must be a list"),
    ({"reset": {"mode": "simulated"}}, "plant.reset.mode simulated needs plant.model"),
    ({"joints": []}, "plant.joints must list the plant's joints (name, position, velocity) for an external plant"),
])
def test_external_plant_errors_say_what_a_robot_must_provide(plant: dict, message: str, tmp_path: Path) -> None:
    raw = _external(**plant)
    if plant.get("max_effort", 0) is None:
        del raw["plant"]["max_effort"]
        message = "plant.max_effort must give 1 limit(s), one per control: the actuators' hard limit"
    with pytest.raises(ValueError) as err:
        load_scenario(_write(tmp_path, raw, "robot.yaml"))
    assert str(err.value).startswith("robot.yaml: ") and message in str(err.value), str(err.value)


def test_a_model_file_is_found_beside_the_scenario_that_names_it(tmp_path: Path) -> None:
    (tmp_path / "models").mkdir()
    raw = _raw("second_order")
    raw["plant"]["model"] = "models/axis.py:Axis"
    s = load_scenario(_write(tmp_path, raw, "axis.yaml"))
    assert s.plant.model == f"{tmp_path / 'models' / 'axis.py'}:Axis"
    (tmp_path / "child.yaml").write_text("extends: axis.yaml\nname: child\n")
    assert load_scenario(tmp_path / "child.yaml").plant.model == s.plant.model
    raw["plant"]["model"] = "my_package.models:Axis"  # a module on the Python path: left as it is
    assert load_scenario(_write(tmp_path, raw, "axis2.yaml")).plant.model == "my_package.models:Axis"


def test_the_robot_scenario_in_docs_robot_md_loads_and_its_quoted_errors_are_real(tmp_path: Path) -> None:
    import re

    text = (Path(__file__).parents[2] / "docs" / "robot.md").read_text()
    block = re.search(r"```yaml\n(# my_cartpole_rig\.yaml\n.*?)```", text, re.S).group(1)
    path = tmp_path / "my_cartpole_rig.yaml"
    path.write_text(block)
    s = load_scenario(path)
    assert s.plant.external and s.plant.max_effort == (8.0,) and s.plant.reset.mode == "routine"
    raw = yaml.safe_load(block)
    raw["plant"]["joints"] = raw["plant"]["joints"][:1] + [{"name": "pole_encoder", "position": "theta"}]
    raw["plant"]["joints"][0]["velocity"] = None
    raw["plant"]["state_names"] = ["x", "theta_dot", "theta"]
    raw["plant"]["angle_idx"] = [2]
    with pytest.raises(ValueError, match=r"plant\.joints must place every state; theta_dot belong\(s\) to no joint"):
        Scenario.from_dict(raw, source="my_cartpole_rig.yaml")
    raw = yaml.safe_load(block)
    raw["controller"]["u_max"] = 10.0
    with pytest.raises(ValueError) as err:
        Scenario.from_dict(raw, source="my_cartpole_rig.yaml")
    quoted = " ".join(re.search(r"`(my_cartpole_rig\.yaml: controller\.u_max.*?)`", text, re.S).group(1).split())
    assert str(err.value) == quoted

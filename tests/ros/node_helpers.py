"""Helpers shared by the node tests: start nodes in /pilco, set parameters, build messages."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.nodes import conversions as conv

NS = "/pilco"


def start_node(ros, kind: str, name: str | None = None, params: dict[str, Any] | None = None,
               params_file: Path | None = None):
    """Start ``ros2_pilco.nodes.<kind>`` in the /pilco namespace with ``-p k:=v`` overrides."""
    args = ["--ros-args", "-r", f"__ns:={NS}"]
    if params_file is not None:
        args += ["--params-file", str(params_file)]
    for k, v in (params or {}).items():
        args += ["-p", f"{k}:={_ros_value(v)}"]
    return ros.start(name or kind, *args, python_module=f"ros2_pilco.nodes.{kind}")


def _ros_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_ros_value(x) for x in v) + "]"
    return str(v)


def set_params(ros, node: str, **values: Any) -> list:
    """SetParameters on ``/pilco/<node>``; returns the list of SetParametersResult."""
    req = SetParameters.Request()
    req.parameters = [Parameter(k.replace("__", "."), value=v).to_parameter_msg() for k, v in values.items()]
    return list(ros.call(SetParameters, f"{NS}/{node}/set_parameters", req).results)


def set_params_atomically(ros, node: str, **values: Any):
    """SetParametersAtomically on ``/pilco/<node>``; returns the single SetParametersResult."""
    req = SetParametersAtomically.Request()
    req.parameters = [Parameter(k.replace("__", "."), value=v).to_parameter_msg() for k, v in values.items()]
    return ros.call(SetParametersAtomically, f"{NS}/{node}/set_parameters_atomically", req).result


def joint_state(names, position, velocity, effort=(), stamp_ns: int = 0) -> JointState:
    msg = JointState(name=list(names), position=[float(v) for v in position],
                     velocity=[float(v) for v in velocity], effort=[float(v) for v in effort])
    msg.header.stamp = conv.stamp_from_ns(stamp_ns)
    return msg


def write_scenario(tmp: Path, name: str = "test", base: str = "cartpole", **overrides: Any) -> Path:
    """A scenario YAML derived from a shipped one with dotted-key ``overrides``."""
    scn = load_scenario(base).with_overrides(overrides) if overrides else load_scenario(base)
    data = scn.to_dict()
    data["name"] = name
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    load_scenario(path)  # validates
    return path


def diag(collector, node_fqn: str) -> list[dict[str, str]]:
    """Values of every DiagnosticStatus named ``node_fqn`` collected so far."""
    out = []
    for arr in collector.snapshot():
        for st in arr.status:
            if st.name == node_fqn:
                out.append(conv.diagnostic_values(st))
    return out


def second_order_scenario(tmp: Path, **overrides: Any) -> Path:
    """The linear G(s) = 1/(s^2+s+1) plant (state [x, x_dot]) as a scenario file."""
    data = load_scenario("cartpole").to_dict()
    data.update(name="second_order_test", description="linear test plant")
    data["plant"] = {"name": "second_order", "state_names": ["x", "x_dot"], "angle_idx": [], "control_dim": 1,
                     "params": {}}
    data["initial_state"] = {"mean": [0.0, 0.0], "cov": [[0.01, 0.0], [0.0, 0.01]]}
    data["cost"] = {"type": "target", "width": 0.5, "target": [1.0, 0.0], "weights": [1.0, 0.0]}
    data["controller"] = dict(data["controller"], u_max=1.0)
    data["success"] = {"window": 1.0, "target": [1.0, None], "tolerance": [0.1, None]}
    data["apilco"] = dict(data["apilco"], weights=[0.5, 0.5], excluded_states=[])
    for k, v in overrides.items():
        node = data
        *parents, leaf = k.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = v
    path = tmp / "second_order_test.yaml"
    path.write_text(yaml.safe_dump(data))
    load_scenario(path)
    return path


def eps_pairs(states, truths) -> np.ndarray:
    """Measurement errors y - x of samples present in both collectors (matched by stamp)."""
    truth = {conv.ns_from_stamp(m.header.stamp): m for m in truths}
    out = []
    for m in states:
        t = truth.get(conv.ns_from_stamp(m.header.stamp))
        if t is not None:
            out.append(np.r_[np.subtract(m.position, t.position), np.subtract(m.velocity, t.velocity)])
    return np.asarray(out)


def second_order_gp(dt: float = 0.1, seed: int = 0):
    """A GP posterior fitted (fixed hyper-parameters) to noise-free transitions of the
    second-order plant; accurate to ~1e-4 on |x|, |x_dot|, |u| <= 1.5 (tests/core/test_residuals.py)."""
    from scipy.linalg import expm

    from ros2_pilco.core.gp.model import GPHyper, posterior

    a = np.array([[0.0, 1.0], [-1.0, -1.0]])
    b = np.array([[0.0], [1.0]])
    m = expm(np.block([[a, b], [np.zeros((1, 3))]]) * dt)
    ad, bd = m[:2, :2], m[:2, 2:]
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5, 1.5, size=(150, 2))
    u = rng.uniform(-1.5, 1.5, size=(150, 1))
    y = x @ (ad - np.eye(2)).T + u @ bd.T
    hyp = GPHyper(np.full((2, 3), np.log(4.0)), np.log(np.std(y, axis=0) * 4), np.full(2, np.log(1e-4)))
    return posterior(np.hstack([x, u]), y, hyp)


def model_msg_for(post, state_dim: int, action_dim: int, angle_idx=(), sigma_pi: float = 0.01,
                  session: int = 1, trial: int = 0):
    arrays = {"X": post.X, "beta": post.beta, "log_ell": post.log_ell, "log_sf": post.log_sf,
              "log_sn": post.log_sn}
    meta = {"state_dim": state_dim, "action_dim": action_dim, "angle_idx": list(angle_idx), "sigma_pi": sigma_pi}
    return conv.model_msg(arrays, meta, session=session, trial=trial)


ROBOT_STATE_TOPIC = "/test_robot/joint_states"  # tests/ros/robot_sim.py
ROBOT_COMMAND_TOPIC = "/test_robot/effort_controller/commands"


def axis_scenario(tmp: Path, name: str = "lab_axis", dt: float = 0.1, **overrides: Any) -> Path:
    """The test robot's linear axis (tests/ros/robot_sim.py) as an external plant: no Python, its
    joint picked out of the robot's JointState, homed by its Trigger service. Dotted-key overrides."""
    text = f"""
name: {name}
description: A linear axis on the lab's test robot, moved from rest to x = 1.
seed: 0
plant:
  name: {name}
  model: null                   # a robot: no simulation
  state_names: [x, x_dot]
  angle_idx: []
  control_dim: 1
  joints:
    - {{name: linear_axis, position: x, velocity: x_dot}}
  actuated: [linear_axis]
  max_effort: [10.0]
  reset:
    mode: routine
    service: /test_robot/home
    settle_time: 0.5
    settle_tolerance: [0.05, 0.1]
    timeout: 20.0
dt: {dt}
trial_duration: 4.0
initial_state: {{mean: [0.0, 0.0], std: [0.1, 0.1]}}
cost: {{type: target, width: 0.25, target: [1.0, 0.0], weights: [1.0, 1.0]}}
controller: {{type: rbf, num_basis: 5, u_max: 10.0}}
noise: {{kind: gaussian, std: 0.01}}
learning:
  initial_random_trials: 1
  max_trials: 8
  gp_train_iters: 200
  gp_restarts: 0
  policy_iters: 50
success: {{window: 1.0, target: [1.0, 0.0], tolerance: [0.1, 0.2]}}
"""
    data = yaml.safe_load(text)
    for k, v in overrides.items():
        node = data
        *parents, leaf = k.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = v
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_scenario(path)
    return path


def bridge_params(scenario: Path, **extra: Any) -> dict[str, Any]:
    """The bridge to the test robot; a stale timeout generous enough for a Python driver on a
    loaded CI machine (its 50 Hz stream has gaps of 0.1-0.2 s when the learner compiles)."""
    return {"scenario": str(scenario), "robot.state_topic": ROBOT_STATE_TOPIC,
            "robot.command_topic": ROBOT_COMMAND_TOPIC, "stale_timeout": 0.5, **extra}

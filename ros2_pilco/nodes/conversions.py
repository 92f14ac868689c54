"""The wire contract of the ros2_pilco nodes: message <-> core conversion and QoS profiles.

Every conversion between a ROS message and a core object lives here, and every one of them
validates its input and raises :class:`ConversionError` (a ``ValueError``) naming the
problem; nodes catch it, count the rejection and log it, so bad input never crashes a node.

Conventions (also documented in the README):

* ``joint_states`` / ``ground_truth`` (``sensor_msgs/JointState``): one entry per joint of
  the plant (:class:`JointMap`, from the scenario's ``plant.joints``), ``position``/``velocity`` from the
  state vector, ``header.stamp`` = simulated time of the sample, an exact multiple of
  ``dt`` (so the sample index is ``stamp / dt``; the plant also publishes it, see
  :func:`sample_index_msg`). ``effort`` holds the command actually applied over the step
  that ENDED at this sample: control ``k`` on joint ``JointMap.actuated[k]``, 0 on
  unactuated joints. An empty ``effort`` marks the first sample of an episode (after a
  reset), where no transition ends.
* ``/clock`` (``rosgraph_msgs/Clock``): the simulated plant's time, the stamp of its newest
  sample; with ``use_sim_time`` every node's clock follows it, so status and diagnostics
  are stamped on the samples' time base.
* ``effort_command`` (``std_msgs/Float64MultiArray``, the ros2_control forward-command
  convention): ``data`` = the F control values, no layout needed. The bridge forwards the
  same message to the robot's command topic.
* ``policy`` / ``model``: ``ros2_pilco_msgs/Policy`` and ``GPModel``, arrays as
  ``NamedArray`` (row-major) in the persistence format (``core.persistence``), at most
  ``MAX_NAMED_ARRAYS`` arrays and ``MAX_POLICY_VALUES`` / ``MAX_MODEL_VALUES`` numbers
  (checked before anything is copied).
* ``plant/reset`` (``ros2_pilco_msgs/ResetEpisode``): the new episode's number, first
  sample index and stamp, measured initial state and whether it is in the initial
  distribution (:func:`fill_reset_response`, :func:`episode_from_response`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros2_pilco_msgs.action import Relearn
from ros2_pilco_msgs.msg import GPModel, LearnerStatus, NamedArray
from ros2_pilco_msgs.msg import Policy as PolicyMsg
from ros2_pilco_msgs.srv import ResetEpisode
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt64MultiArray

from ros2_pilco.core.gp.model import GPPosterior, check_posterior, posterior_from_arrays
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.prediction.features import StateLayout
from ros2_pilco.core.storage.persistence import FORMAT_VERSION

# ------------------------------------------------------------------------------ QoS
#: Measured-state and command streams: reliable (lockstep must not lose a command), depth 10.
SENSOR_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: The learner's recording reader of ``joint_states``: a deep queue, so a briefly busy reader
#: drops nothing.
RECORD_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: The plant's and the bridge's state streams (``joint_states``, ``ground_truth``,
#: ``plant/sample_index``) as written: reliable and transient local with the last 1000 samples,
#: so a reader that asks for transient local on joining (the MCAP recorder, ``ros2 bag record``)
#: still receives the run from its first sample when it joins after the plant started. Volatile
#: readers (controller, monitor, learner) match it and receive only what is new.
STATE_WRITER_QOS = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Policy and model: the last one is kept for late joiners (transient local, depth 1).
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Status and diagnostics topics.
STATUS_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: ``/clock``: best effort, depth 1, as rclpy's and rclcpp's time sources subscribe to it.
CLOCK_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
#: ``learner/recorded``: only the newest acknowledgement matters.
ACK_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
#: The bridge's reader of the robot's JointState: best effort matches both a reliable driver
#: (ros2_control's joint_state_broadcaster) and a best-effort (sensor-data) one; only the
#: newest sample matters.
ROBOT_STATE_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
#: The bridge's writer of the robot's commands: reliable, which both reliable and best-effort
#: readers (a forward command controller) accept.
ROBOT_COMMAND_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)

MODEL_ARRAYS = ("X", "beta", "log_ell", "log_sf", "log_sn")
#: Size caps of incoming Policy / GPModel messages, checked before any array is copied or
#: reshaped. A policy has at most ``MAX_POLICY_BASIS`` basis functions (an RBF or GP
#: controller's precomputed posterior is [n, n]: 32 MB at the cap) and ``MAX_POLICY_VALUES``
#: numbers; a model (mean prediction only, linear in its points) ``MAX_MODEL_VALUES``, e.g.
#: 10^5 points with 16 inputs.
MAX_NAMED_ARRAYS = 16
MAX_ARRAY_RANK = 4
MAX_POLICY_BASIS = 2000
MAX_POLICY_VALUES = 200_000
MAX_MODEL_VALUES = 2_000_000


class ConversionError(ValueError):
    """A message that cannot be converted; the text says what is wrong."""


# ------------------------------------------------------------------------------ time
def stamp_from_ns(ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds (>= 0)."""
    ns = int(ns)
    if ns < 0:
        raise ConversionError(f"time stamp must be >= 0 ns, got {ns}")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ns_from_stamp(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def clock_msg(ns: int) -> Clock:
    """``/clock`` at ``ns`` nanoseconds of simulated time."""
    return Clock(clock=stamp_from_ns(ns))


def dt_ns(dt: float) -> int:
    """The sampling period in integer nanoseconds (stamps are exact multiples of it)."""
    n = int(round(dt * 1e9))
    if n <= 0:
        raise ConversionError(f"dt must be >= 1 ns, got {dt}")
    return n


# ------------------------------------------------------------------------------ joints
@dataclass(frozen=True)
class JointMap:
    """How the state vector [D] and the action [F] map onto JointState entries.

    ``position_idx[j]`` / ``velocity_idx[j]``: state index of joint j's position / velocity
    (``None``: the joint has no velocity state). ``actuated[k]``: joint that carries control
    k's effort; the plants drive their first F joints (cart slider, pendulum hinge, ...).
    """

    joint_names: tuple[str, ...]
    position_idx: tuple[int, ...]
    velocity_idx: tuple[int | None, ...]
    state_dim: int
    control_dim: int
    actuated: tuple[int, ...]

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if n == 0 or len(self.position_idx) != n or len(self.velocity_idx) != n:
            raise ValueError(f"joint map needs one position and velocity index per joint, got {self}")
        used = list(self.position_idx) + [i for i in self.velocity_idx if i is not None]
        if sorted(used) != list(range(self.state_dim)):
            raise ValueError(f"joint positions/velocities {used} must cover states 0..{self.state_dim - 1} once")
        if len(self.actuated) != self.control_dim or not all(0 <= j < n for j in self.actuated):
            raise ValueError(f"actuated joints {self.actuated} invalid for {n} joints, F={self.control_dim}")
        if any(v is None for v in self.velocity_idx) and not all(v is None for v in self.velocity_idx):
            raise ValueError("either every joint or no joint has a velocity state")

    @classmethod
    def for_scenario(cls, scn: Any) -> JointMap:
        """The joint layout of a scenario's ``plant`` (``joints``, ``actuated``, state names)."""
        p = scn.plant
        idx = {n: i for i, n in enumerate(p.state_names)}
        names = tuple(j.name for j in p.joints)
        return cls(names, tuple(idx[j.position] for j in p.joints),
                   tuple(None if j.velocity is None else idx[j.velocity] for j in p.joints),
                   len(p.state_names), int(p.control_dim), tuple(names.index(a) for a in p.actuated))

    @property
    def has_velocity(self) -> bool:
        return self.velocity_idx[0] is not None


@dataclass(frozen=True)
class Sample:
    """One measured sample: state y [D], applied action [F] (None at an episode start)."""

    stamp_ns: int
    state: np.ndarray
    effort: np.ndarray | None

    @property
    def episode_start(self) -> bool:
        return self.effort is None


def joint_state_msg(jm: JointMap, x: np.ndarray, stamp_ns: int, effort: np.ndarray | None) -> JointState:
    """State x [D] (+ the applied action [F] or None at an episode start) -> JointState."""
    x = np.asarray(x, dtype=float)
    if x.shape != (jm.state_dim,) or not np.all(np.isfinite(x)):
        raise ConversionError(f"state must be {jm.state_dim} finite numbers, got {x}")
    msg = JointState()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.name = list(jm.joint_names)
    msg.position = [float(x[i]) for i in jm.position_idx]
    if jm.has_velocity:
        msg.velocity = [float(x[i]) for i in jm.velocity_idx]  # type: ignore[index]
    if effort is not None:
        u = np.asarray(effort, dtype=float)
        if u.shape != (jm.control_dim,) or not np.all(np.isfinite(u)):
            raise ConversionError(f"effort must be {jm.control_dim} finite numbers, got {effort}")
        eff = [0.0] * len(jm.joint_names)
        for k, j in enumerate(jm.actuated):
            eff[j] = float(u[k])
        msg.effort = eff
    return msg


def sample_from_joint_state(jm: JointMap, msg: JointState) -> Sample:
    """JointState -> :class:`Sample`; joints are matched by name (any order).

    Raises ConversionError for missing/unknown/duplicate joint names, wrong array lengths
    or non-finite values.
    """
    names = list(msg.name)
    if len(names) != len(set(names)):
        raise ConversionError(f"duplicate joint names {names}")
    if set(names) != set(jm.joint_names):
        raise ConversionError(f"joint names {names} do not match the plant's {list(jm.joint_names)}")
    n = len(names)
    pos = np.asarray(msg.position, dtype=float)
    vel = np.asarray(msg.velocity, dtype=float)
    eff = np.asarray(msg.effort, dtype=float)
    if pos.shape != (n,):
        raise ConversionError(f"position has {pos.size} entries for {n} joints")
    if jm.has_velocity and vel.shape != (n,):
        raise ConversionError(f"velocity has {vel.size} entries for {n} joints")
    if eff.size not in (0, n):
        raise ConversionError(f"effort has {eff.size} entries for {n} joints (want {n} or 0)")
    order = [names.index(j) for j in jm.joint_names]
    x = np.empty(jm.state_dim)
    for j, src in enumerate(order):
        x[jm.position_idx[j]] = pos[src]
        vi = jm.velocity_idx[j]
        if vi is not None:
            x[vi] = vel[src]
    if not np.all(np.isfinite(x)):
        raise ConversionError(f"state contains NaN or inf: {x.tolist()}")
    u = None
    if eff.size:
        u = np.array([eff[order[j]] for j in jm.actuated])
        if not np.all(np.isfinite(u)):
            raise ConversionError(f"effort contains NaN or inf: {u.tolist()}")
    return Sample(ns_from_stamp(msg.header.stamp), x, u)


def state_from_robot(jm: JointMap, msg: JointState) -> np.ndarray:
    """The state [D] in a robot driver's JointState: the plant's joints picked by name (any
    order, other joints ignored; effort, stamp and frame are not used).

    Raises ConversionError for a missing or duplicate joint, short arrays or non-finite values.
    """
    names = list(msg.name)
    where: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in where and n in jm.joint_names:
            raise ConversionError(f"joint {n!r} given twice")
        where.setdefault(n, i)
    missing = [j for j in jm.joint_names if j not in where]
    if missing:
        raise ConversionError(f"joint state lacks the plant's joint(s) {missing} (it has {names})")
    n = len(names)
    if len(msg.position) != n:
        raise ConversionError(f"position has {len(msg.position)} entries for {n} joints")
    if jm.has_velocity and len(msg.velocity) != n:
        raise ConversionError(f"velocity has {len(msg.velocity)} entries for {n} joints (the plant needs velocities)")
    x = np.empty(jm.state_dim)
    for j, name in enumerate(jm.joint_names):
        x[jm.position_idx[j]] = msg.position[where[name]]
        vi = jm.velocity_idx[j]
        if vi is not None:
            x[vi] = msg.velocity[where[name]]
    if not np.all(np.isfinite(x)):
        raise ConversionError(f"state contains NaN or inf: {x.tolist()}")
    return x


def _uint64_msg(label: str, values: Sequence[int]) -> UInt64MultiArray:
    """A 1-D UInt64MultiArray whose one dimension is labelled with the comma-joined field names."""
    msg = UInt64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=len(values))]
    msg.data = [int(v) for v in values]
    return msg


def sample_index_msg(index: int, episode: int, stamp_ns: int) -> UInt64MultiArray:
    """``plant/sample_index``: data = [sample index k, episode, stamp in ns] of sample k."""
    return _uint64_msg("sample,episode,stamp_ns", (index, episode, stamp_ns))


def recorded_msg(stamp_ns: int, samples: int) -> UInt64MultiArray:
    """``learner/recorded``: data = [stamp in ns of the newest recorded sample, samples recorded].

    A lockstep plant reads it as flow control: it does not run more than
    ``lockstep_max_lag`` samples ahead of the newest acknowledged stamp.
    """
    return _uint64_msg("stamp_ns,samples", (stamp_ns, samples))


def recorded_stamp(msg: UInt64MultiArray) -> int:
    """The acknowledged stamp of a ``learner/recorded`` message (ConversionError if malformed)."""
    if len(msg.data) < 1:
        raise ConversionError("recorded acknowledgement without a stamp")
    return int(msg.data[0])


# ------------------------------------------------------------------------------ commands
def command_msg(u: np.ndarray) -> Float64MultiArray:
    """Action [F] -> Float64MultiArray (data only, ros2_control forward-command style)."""
    msg = Float64MultiArray()
    msg.data = [float(v) for v in np.asarray(u, dtype=float).ravel()]
    return msg


def command_from_msg(msg: Float64MultiArray, control_dim: int) -> np.ndarray:
    """Float64MultiArray -> action [F]; wrong length or NaN/inf raise ConversionError."""
    u = np.asarray(msg.data, dtype=float)
    if u.shape != (control_dim,):
        raise ConversionError(f"command has {u.size} values, the plant takes {control_dim}")
    if not np.all(np.isfinite(u)):
        raise ConversionError(f"command contains NaN or inf: {u.tolist()}")
    return u


# ------------------------------------------------------------------------------ arrays
def named_arrays(arrays: Mapping[str, Any]) -> list[NamedArray]:
    out = []
    for name, a in arrays.items():
        arr = np.asarray(a, dtype=float)
        out.append(NamedArray(name=name, shape=[int(s) for s in arr.shape], data=arr.ravel().tolist()))
    return out


def check_sizes(items: Sequence[NamedArray], what: str, max_values: int) -> None:
    """Refuse more than ``MAX_NAMED_ARRAYS`` arrays, a rank above ``MAX_ARRAY_RANK`` or more than
    ``max_values`` numbers in all, from the lengths alone (nothing is copied)."""
    if len(items) > MAX_NAMED_ARRAYS:
        raise ConversionError(f"{what}: {len(items)} arrays, at most {MAX_NAMED_ARRAYS} are accepted")
    total = 0
    for it in items:
        if len(it.shape) > MAX_ARRAY_RANK:
            raise ConversionError(f"{what}: array {it.name!r} has rank {len(it.shape)}, at most {MAX_ARRAY_RANK}")
        total += len(it.data)
        if total > max_values:
            raise ConversionError(f"{what}: more than {max_values} numbers (size cap of this message type)")


def arrays_from_named(items: Sequence[NamedArray], what: str,
                      max_values: int = MAX_MODEL_VALUES) -> dict[str, np.ndarray]:
    check_sizes(items, what, max_values)
    out: dict[str, np.ndarray] = {}
    for it in items:
        shape = tuple(int(s) for s in it.shape)
        data = np.asarray(it.data, dtype=float)
        if it.name in out:
            raise ConversionError(f"{what}: array {it.name!r} given twice")
        if data.size != math.prod(shape):
            raise ConversionError(f"{what}: array {it.name!r} has {data.size} values for shape {list(shape)}")
        if not np.all(np.isfinite(data)):
            raise ConversionError(f"{what}: array {it.name!r} contains NaN or inf")
        out[it.name] = data.reshape(shape)
    return out


# ------------------------------------------------------------------------------ policy
@dataclass(frozen=True)
class PolicyInfo:
    policy: Policy
    session: int
    trial: int


def policy_msg(policy: Policy, *, session: int, trial: int, stamp_ns: int = 0) -> PolicyMsg:
    """core Policy -> ros2_pilco_msgs/Policy."""
    arrays, meta = policy.to_arrays()
    msg = PolicyMsg()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.format_version = FORMAT_VERSION
    msg.session, msg.trial = int(session), int(trial)
    msg.controller_type = str(meta["controller_type"])
    msg.state_dim, msg.action_dim = int(meta["state_dim"]), int(policy.action_dim)
    msg.u_max = [float(u) for u in meta["u_max"]]
    msg.angle_indices = [int(i) for i in meta["angle_idx"]]
    msg.sigma_pi = float(meta["sigma_pi"])
    msg.arrays = named_arrays(arrays)
    return msg


def _check_header(msg: PolicyMsg | GPModel, what: str, state_dim: int, action_dim: int,
                  angle_idx: Sequence[int] | None) -> None:
    """Format version, D, F, angle indices and sigma_pi shared by Policy and GPModel messages."""
    if msg.format_version != FORMAT_VERSION:
        raise ConversionError(f"{what} format version {msg.format_version} (this node reads {FORMAT_VERSION})")
    if msg.state_dim != state_dim or msg.action_dim != action_dim:
        raise ConversionError(f"{what} is for D={msg.state_dim}, F={msg.action_dim}; "
                              f"the plant has D={state_dim}, F={action_dim}")
    if angle_idx is not None and list(msg.angle_indices) != list(angle_idx):
        raise ConversionError(f"{what} angle indices {list(msg.angle_indices)} differ from the plant's "
                              f"{list(angle_idx)}")
    if not (math.isfinite(msg.sigma_pi) and msg.sigma_pi >= 0):
        raise ConversionError(f"{what} sigma_pi must be finite and >= 0, got {msg.sigma_pi}")


def policy_from_msg(msg: PolicyMsg, state_dim: int, action_dim: int,
                    angle_idx: Sequence[int] | None = None) -> PolicyInfo:
    """ros2_pilco_msgs/Policy -> core Policy, checked against the plant's D, F and angles."""
    _check_header(msg, "policy", state_dim, action_dim, angle_idx)
    if len(msg.u_max) != action_dim:
        raise ConversionError(f"policy u_max has {len(msg.u_max)} entries for F={action_dim}")
    check_sizes(msg.arrays, "policy", MAX_POLICY_VALUES)
    rows = max((int(it.shape[0]) for it in msg.arrays if len(it.shape) == 2), default=0)
    if rows > MAX_POLICY_BASIS:
        raise ConversionError(f"policy: {rows} basis functions, at most {MAX_POLICY_BASIS} are accepted")
    arrays = arrays_from_named(msg.arrays, "policy", MAX_POLICY_VALUES)
    meta = {"controller_type": msg.controller_type, "state_dim": int(msg.state_dim),
            "angle_idx": list(msg.angle_indices), "u_max": list(msg.u_max), "sigma_pi": float(msg.sigma_pi)}
    try:
        pol = Policy.from_arrays(arrays, meta)
    except ValueError as e:
        raise ConversionError(f"invalid policy: {e}") from None
    return PolicyInfo(pol, int(msg.session), int(msg.trial))


# ------------------------------------------------------------------------------ model
@dataclass(frozen=True)
class ModelInfo:
    """A received GP model: mean-prediction posterior (``iK`` is not sent) and its layout."""

    posterior: GPPosterior
    layout: StateLayout
    action_dim: int
    sigma_pi: float
    session: int
    trial: int


def model_msg(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], *, session: int, trial: int,
              stamp_ns: int = 0) -> GPModel:
    """GP model (``PilcoSession.model_arrays()``) -> ros2_pilco_msgs/GPModel.

    Only what the one-step mean needs is sent (``iK`` stays in the learner's artefacts).
    """
    msg = GPModel()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.format_version = FORMAT_VERSION
    msg.session, msg.trial = int(session), int(trial)
    msg.state_dim, msg.action_dim = int(meta["state_dim"]), int(meta["action_dim"])
    msg.angle_indices = [int(i) for i in meta["angle_idx"]]
    msg.sigma_pi = float(meta["sigma_pi"])
    msg.arrays = named_arrays({k: arrays[k] for k in MODEL_ARRAYS})
    return msg


def model_from_msg(msg: GPModel, state_dim: int, action_dim: int,
                   angle_idx: Sequence[int] | None = None) -> ModelInfo:
    """ros2_pilco_msgs/GPModel -> :class:`ModelInfo`; shapes checked against D, F, angles."""
    _check_header(msg, "model", state_dim, action_dim, angle_idx)
    a = arrays_from_named(msg.arrays, "model", MAX_MODEL_VALUES)
    missing = [k for k in MODEL_ARRAYS if k not in a]
    if missing:
        raise ConversionError(f"model lacks arrays {missing}")
    try:
        lay = StateLayout(int(msg.state_dim), tuple(int(i) for i in msg.angle_indices))
        post = posterior_from_arrays(a, with_iK=False)
        e, _, d_in = check_posterior(post, need_iK=False)
    except ValueError as e:
        raise ConversionError(f"invalid model: {e}") from None
    if e != state_dim or d_in != lay.feature_dim + action_dim:
        raise ConversionError(f"model has E={e} outputs and {d_in} inputs; want E={state_dim} and "
                              f"{lay.feature_dim + action_dim} inputs (features + actions)")
    return ModelInfo(post, lay, int(msg.action_dim), float(msg.sigma_pi), int(msg.session), int(msg.trial))


# ------------------------------------------------------------------------------ reset
def reset_message(episode: int, index: int, stamp_ns: int, x0: np.ndarray) -> str:
    """The human-readable text of a reset answer (``ResetEpisode.Response.message``)."""
    return (f"episode {int(episode)} starts at sample {int(index)} ({int(stamp_ns) * 1e-9:.3f} s), "
            f"y0={np.array2string(np.asarray(x0), precision=4, separator=',')}")


def fill_reset_response(resp: ResetEpisode.Response, episode: int, index: int, stamp_ns: int, y0: np.ndarray,
                        within: bool, distance: float, message: str = "") -> ResetEpisode.Response:
    """A successful ResetEpisode answer naming the episode's first sample."""
    resp.success = True
    resp.episode, resp.first_sample = int(episode), int(index)
    resp.first_stamp = stamp_from_ns(stamp_ns)
    resp.initial_state = [float(v) for v in np.asarray(y0, dtype=float)]
    resp.initial_state_in_distribution = bool(within)
    resp.initial_state_distance = float(distance)
    resp.message = message or reset_message(episode, index, stamp_ns, y0)
    return resp


def episode_from_response(resp: ResetEpisode.Response, dt_ns_: int) -> tuple[int, int, int]:
    """(episode, first sample index, first sample stamp in ns) of a successful reset answer;
    ConversionError if the stamp is not the index times dt."""
    stamp = ns_from_stamp(resp.first_stamp)
    if stamp != int(resp.first_sample) * int(dt_ns_):
        raise ConversionError(f"reset answer: first stamp {stamp} ns is not sample {resp.first_sample} x dt")
    return int(resp.episode), int(resp.first_sample), stamp


# ------------------------------------------------------------------------------ diagnostics
def diagnostic_status(name: str, level: bytes, message: str, values: Mapping[str, Any],
                      hardware_id: str = "ros2_pilco") -> DiagnosticStatus:
    """A DiagnosticStatus (``level``: DiagnosticStatus.OK/WARN/ERROR) with ``values`` as
    KeyValue strings (floats with 6 significant digits)."""
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)

    return DiagnosticStatus(level=level, name=name,
                            message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=fmt(v)) for k, v in values.items()])


def diagnostic_values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def policy_in_use(status: DiagnosticStatus) -> tuple[int, int] | None:
    """(session, trial) of the policy a controller's diagnostics say it runs; None if they do not."""
    v = diagnostic_values(status)
    try:
        return int(v["policy_session"]), int(v["policy_trial"])
    except (KeyError, ValueError):
        return None


# ------------------------------------------------------------------ learner progress
def _finite_or_nan(value: float) -> float:
    return float(value) if math.isfinite(value) else float("nan")


def learner_status(progress: Any, stamp: Time, *, data_points: int, model_seconds: float, policy_seconds: float,
                   sigma_pi: float, solved: bool, message: str) -> LearnerStatus:
    """A session's progress (``core.learning.progress.SessionProgress``) -> ros2_pilco_msgs/LearnerStatus."""
    msg = LearnerStatus()
    msg.header.stamp = stamp
    msg.session, msg.trial, msg.phase = int(progress.session), int(progress.trial), str(progress.phase)
    msg.data_points = int(data_points)
    msg.trial_costs = [float(c) for c in progress.costs]
    msg.last_model_seconds, msg.last_policy_seconds = float(model_seconds), float(policy_seconds)
    msg.sigma_pi, msg.solved, msg.message = float(sigma_pi), bool(solved), message
    msg.policy_trials, msg.max_trials = int(progress.policy_trials), int(progress.max_trials)
    searching = progress.phase == "optimising_policy"
    msg.search_iteration = int(progress.iteration) if searching else 0
    msg.search_max_iterations = int(progress.max_iterations) if searching else 0
    msg.best_predicted_cost = _finite_or_nan(progress.best_cost) if searching else float("nan")
    msg.eta_seconds = _finite_or_nan(progress.eta_seconds)
    return msg


def relearn_feedback(progress: Any) -> Relearn.Feedback:
    """A session's progress -> ros2_pilco_msgs/Relearn feedback."""
    fb = Relearn.Feedback()
    fb.session, fb.phase, fb.trial = int(progress.session), str(progress.phase), int(progress.trial)
    fb.policy_trials, fb.max_trials = int(progress.policy_trials), int(progress.max_trials)
    fb.iteration, fb.max_iterations = int(progress.iteration), int(progress.max_iterations)
    fb.best_predicted_cost = _finite_or_nan(progress.best_cost)
    fb.eta_seconds = _finite_or_nan(progress.eta_seconds)
    fb.trial_costs = [float(c) for c in progress.costs]
    return fb


def relearn_result(number: int, outcome: Any, progress: Any, *, cancelled: bool, message: str,
                   tracking_sigma: float) -> Relearn.Result:
    """Session ``number``'s end -> ros2_pilco_msgs/Relearn result (``outcome``: the runner's
    Outcome, None when the session failed or was cancelled)."""
    ok = outcome is not None and outcome.number == number
    result = Relearn.Result(session=int(number), handover_trial=-1, sigma_hat=math.nan,
                            tracking_sigma=float(tracking_sigma), trial_costs=[float(c) for c in progress.costs],
                            message=str(message))
    result.outcome = outcome.result if ok else ("cancelled" if cancelled else "failed")
    if ok:
        result.handed_over = outcome.result in ("solved", "out of trials")
        result.handover_trial = -1 if outcome.handover_trial is None else int(outcome.handover_trial)
        result.sigma_hat = math.nan if outcome.sigma_hat is None else float(outcome.sigma_hat)
        result.tracking_sigma = float(outcome.tracking_sigma)
    return result


"""Plant node: simulates a scenario's system and publishes what a robot driver would.

Publishes the measured state ``y = x + eps`` (Eq. (3-2)) on ``joint_states`` and the true
state on ``ground_truth`` (both ``sensor_msgs/JointState``, stamp = simulated time of the
sample, an exact multiple of dt; ``effort`` = the command applied over the step that ended
at the sample, empty on the first sample of an episode; see ``conversions``), and
``[index, episode, stamp_ns]`` of every sample on ``~/sample_index``. Takes
``effort_command`` (``std_msgs/Float64MultiArray``). The simulated time is also published
on ``/clock`` (``rosgraph_msgs/Clock``, before each sample), so nodes started with
``use_sim_time`` (both launchers set it when the plant is simulated) share the samples' time
base; the plant's own timers run on the steady clock (``runtime.steady_timer``).
Commands are clamped to the hard actuator limit ``max_effort`` (read-only, ``core.limits``;
clamps counted). The model is the scenario's ``plant.model`` (a built-in, an entry point,
``module:Class`` or ``file.py:Class``).

Two clocks: ``realtime`` steps on a timer every dt / real_time_factor wall seconds, holding
the latest command (zero-order hold); ``lockstep`` integrates the next step as soon as a
command for the current sample arrives (fast tests). In both, no command within
``command_timeout`` wall seconds means zero force (logged). ``~/reset``
(ros2_pilco_msgs/ResetEpisode) draws x0 ~ N(mu0, Sigma0) (Eq. (3-3)) and starts a new
episode; its answer names the first sample, its measured state and whether that lies in
the initial distribution (``core.robot.initial_state_check``). In lockstep, a command still in flight for the last
pre-reset sample is discarded, so each step applies the answer to the sample it starts from
(a controller slower than ``command_timeout`` can still leave it one sample behind).
Lockstep flow control: while a recorder (the learner) publishes ``learner/recorded``, the
plant does not step more than ``lockstep_max_lag`` samples ahead of the newest stamp it
acknowledged, so a plant stepping as fast as its controller answers never outruns the
recording (the deep ``joint_states`` writer queue can resend what transport dropped). A
recorder that stops answering for ``lockstep_recorder_timeout`` s is stepped past (logged).

Measurement noise (chapter 6): ``noise.kind`` and ``noise.std`` can be changed at run time;
``noise.schedule`` ("t1:s1,t2:s2") switches sigma at the given times, counted on the
plant's simulated clock since start (``noise.schedule_clock: sim``) or since the last reset
(``reset``); ``noise.std`` holds before the first step (a leading sigma, "s0,t1:s1", replaces it).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from rclpy.node import Node
from ros2_pilco_msgs.srv import ResetEpisode
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt64MultiArray

from ros2_pilco.core.robot.sampling import initial_state_check
from ros2_pilco.core.sim.noise import NOISE_KINDS, NoiseModel, NoiseSchedule, make_noise
from ros2_pilco.core.sim.plants import plant_from_settings, simulate_step
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.params import (
    ParameterError,
    ParamSpec,
    ParamWatcher,
    Values,
    declare,
    declare_max_effort,
    declare_scenario,
)
from ros2_pilco.nodes.runtime import run_node, steady_timer

# scenario noise parameter names -> core.noise keyword names
_NOISE_KEYS = {"skew_normal": {"alpha": "alpha"}, "student_t": {"dof": "nu"}, "salt_pepper": {"location": "a"}}


def build_noise(v: Values) -> tuple[NoiseModel, NoiseSchedule]:
    """Noise model and sigma schedule from the node's ``noise.*`` parameters (ValueError if bad)."""
    kind = v["noise.kind"]
    extra = {core: float(v[f"noise.{name}"]) for name, core in _NOISE_KEYS.get(kind, {}).items()}
    steps = v["noise.schedule"].strip()
    if steps and ":" not in steps.split(",")[0]:  # "s0,t1:s1,...": the leading sigma replaces noise.std
        schedule = NoiseSchedule.parse(steps)
    else:
        schedule = NoiseSchedule.parse(f"{v['noise.std']!r}" + (f",{steps}" if steps else ""))
    model = make_noise(kind, max(schedule.sigmas), **extra)  # validates e.g. salt_pepper a >= sigma
    return model, schedule


class PlantNode(Node):
    def __init__(self) -> None:
        super().__init__("plant")
        scn = declare_scenario(self)
        self.scn = scn
        p = scn.plant
        try:
            self.plant = plant_from_settings(p.model, dict(p.params), p.state_names, p.control_dim, p.name)
        except ValueError as exc:
            raise ParameterError(f"{self.get_fully_qualified_name()}: scenario {scn.name!r}: {exc}") from None
        self.jm = conv.JointMap.for_scenario(scn)
        self.limit = declare_max_effort(self, scn)
        self.dt = scn.dt
        self.dt_ns = conv.dt_ns(scn.dt)
        np_ = dict(scn.noise.params)
        steps = ",".join(f"{t!r}:{s!r}" for t, s in scn.noise.schedule)
        self.specs = [
            ParamSpec("mode", "realtime", "realtime: step every dt/real_time_factor s; lockstep: step when "
                      "the command for the current sample arrives", choices=("realtime", "lockstep")),
            ParamSpec("real_time_factor", 1.0, "simulated seconds per wall second (realtime mode)", 0.01, 100.0),
            ParamSpec("lockstep_max_rate", 0.0, "lockstep: at most this many steps per wall second, so the "
                      "free-running plant leaves CPU to the learner between trials (0: unlimited)", 0.0, 1e6),
            ParamSpec("lockstep_recorder_topic", "learner/recorded", "lockstep: acknowledgements of the "
                      "recorder the plant must not outrun (empty: no flow control)", read_only=True),
            ParamSpec("lockstep_max_lag", 50, "lockstep: samples the plant may run ahead of the recorder's "
                      "newest acknowledged sample", 1, 900),
            ParamSpec("lockstep_recorder_timeout", 5.0, "lockstep: wall seconds to wait for a lagging "
                      "recorder before stepping anyway (0: wait while it exists)", 0.0, 3600.0),
            ParamSpec("command_timeout", 0.5, "wall seconds without a command before zero force is applied "
                      "(0 disables the watchdog)", 0.0, 3600.0),
            ParamSpec("seed", int(scn.seed), "seed of the initial-state and noise generators", 0, 2**31 - 1,
                      read_only=True),
            ParamSpec("noise.kind", scn.noise.kind, "measurement noise family (chapter 6)",
                      choices=tuple(NOISE_KINDS)),
            ParamSpec("noise.std", float(scn.noise.std), "noise sigma (before the first schedule step)", 0.0, 100.0),
            ParamSpec("noise.schedule", steps, "sigma steps 't1:s1,t2:s2' (s); a leading 's0,' replaces "
                      "noise.std; empty: constant noise.std"),
            ParamSpec("noise.schedule_clock", "sim", "schedule times count from plant start (sim) or from the "
                      "last reset (reset), in simulated seconds", choices=("sim", "reset")),
            ParamSpec("noise.alpha", float(np_.get("alpha", 0.0)), "skew_normal shape alpha (Eq. 6-5)", -1e3, 1e3),
            ParamSpec("noise.dof", float(np_.get("nu", 5.0)), "student_t degrees of freedom (Eq. 6-7)", 1e-3, 1e9),
            ParamSpec("noise.location", float(np_.get("a", 0.1)), "salt_pepper location a >= sigma "
                      "(Eq. 6-9)", 1e-9, 1e6),
            ParamSpec("publish_ground_truth", True, "also publish the true state on ground_truth"),
            ParamSpec("publish_clock", True, "publish the simulated time on /clock (off when another "
                      "simulation in the domain owns /clock)", read_only=True),
        ]
        v = declare(self, self.specs)
        self.noise, self.schedule = build_noise(v)
        self.params = ParamWatcher(self, self.specs, v, validate=self._validate, apply=self._apply)
        seeds = np.random.SeedSequence(v["seed"]).spawn(2)
        self.rng_x0, self.rng_noise = (np.random.default_rng(s) for s in seeds)

        self.pub_state = self.create_publisher(JointState, "joint_states", conv.STATE_WRITER_QOS)
        self.pub_truth = self.create_publisher(JointState, "ground_truth", conv.STATE_WRITER_QOS)
        self.pub_index = self.create_publisher(UInt64MultiArray, "~/sample_index", conv.STATE_WRITER_QOS)
        self.pub_clock = self.create_publisher(Clock, "/clock", conv.CLOCK_QOS) if v["publish_clock"] else None
        self.create_subscription(Float64MultiArray, "effort_command", self._on_command, conv.SENSOR_QOS)
        self.create_service(ResetEpisode, "~/reset", self._on_reset)
        self.recorder = None  # subscription to the recorder's acknowledgements
        if v["lockstep_recorder_topic"]:
            self.recorder = self.create_subscription(UInt64MultiArray, v["lockstep_recorder_topic"],
                                                     self._on_recorded, conv.ACK_QOS)
        self.recorded_k: int | None = None  # newest sample index the recorder acknowledged
        self.blocked_since: float | None = None  # wall time a step started waiting for the recorder

        f = scn.control_dim
        self.zero = np.zeros(f)
        self.hold = self.zero.copy()  # command held over the next step (realtime mode)
        self.last_cmd_wall = -math.inf
        self.published_wall = time.monotonic()
        self.watchdog_tripped = False
        self.awaiting = False  # lockstep: the last published sample has not been answered yet
        self.stale = 0  # lockstep: answers to pre-reset samples still to be discarded
        self.k = -1  # index of the last published sample
        self.episode = -1
        self.reset_k = 0
        self.x = np.asarray(scn.initial_state.mu0, dtype=float)
        self.counts = {"samples": 0, "rejected_commands": 0, "clamped_commands": 0, "watchdog_steps": 0,
                       "recorder_waits": 0, "recorder_timeouts": 0}
        self.step_timer = None
        self.pace_timer = None  # lockstep_max_rate: one-shot timer of a deferred step
        self.pending: np.ndarray | None = None
        self.watchdog_timer = steady_timer(self, 0.02, self._watchdog)
        steady_timer(self, 30.0, self._log_counts)
        self._start_episode()
        self._configure_clock()
        self.get_logger().info(
            f"plant {scn.plant.name} from scenario {scn.name!r}: dt={self.dt} s, mode={v['mode']}, "
            f"noise {v['noise.kind']} std={v['noise.std']} schedule={v['noise.schedule']!r} "
            f"({v['noise.schedule_clock']} clock), joints {list(self.jm.joint_names)}, actuator limit "
            f"max_effort={self.limit.as_list()}")

    # ---------------------------------------------------------------- parameters
    def _validate(self, cand: Values, changed: set[str]) -> None:
        if changed & {n for n in cand if n.startswith("noise.")}:
            build_noise(cand)

    def _apply(self, v: Values, changed: set[str]) -> None:
        if any(n.startswith("noise.") for n in changed):
            self.noise, self.schedule = build_noise(v)
        if changed & {"mode", "real_time_factor"}:
            self.pending = None
            self._configure_clock()

    def _configure_clock(self) -> None:
        if self.step_timer is not None:
            self.destroy_timer(self.step_timer)
            self.step_timer = None
        v = self.params.values
        if v["mode"] == "realtime":
            self.step_timer = steady_timer(self, self.dt / v["real_time_factor"], self._tick)

    # ---------------------------------------------------------------- stepping
    def _sigma_now(self) -> float:
        t = self.k * self.dt
        if self.params.values["noise.schedule_clock"] == "reset":
            t -= self.reset_k * self.dt
        return float(self.schedule.sigma_at(t))

    def _publish(self, effort: np.ndarray | None) -> None:
        stamp = self.k * self.dt_ns
        sigma = self._sigma_now()
        eps = self.noise.sample(self.rng_noise, self.jm.state_dim, sigma=sigma)
        self.y = self.x + eps  # the newest measurement (after a reset: the measured x0)
        if self.pub_clock is not None:  # first: a node that stamps on receiving the sample is at its time
            self.pub_clock.publish(conv.clock_msg(stamp))
        self.pub_state.publish(conv.joint_state_msg(self.jm, self.y, stamp, effort))
        if self.params.values["publish_ground_truth"]:
            self.pub_truth.publish(conv.joint_state_msg(self.jm, self.x, stamp, effort))
        self.pub_index.publish(conv.sample_index_msg(self.k, self.episode, stamp))
        self.counts["samples"] += 1
        self.published_wall = time.monotonic()
        self.awaiting = True

    def _advance(self, u: np.ndarray) -> None:
        """Integrate one step with u held (zero-order hold) and publish the new sample."""
        try:
            self.x = simulate_step(self.plant, self.x, u, self.dt, t=self.k * self.dt)
        except (ValueError, RuntimeError) as e:
            self.get_logger().error(f"integration failed ({e}); resetting the plant")
            self._start_episode()
            return
        self.k += 1
        self._publish(u)

    def _start_episode(self) -> np.ndarray:
        i0 = self.scn.initial_state
        self.x = self.rng_x0.multivariate_normal(i0.mu0, i0.sigma0)
        self.episode += 1
        self.k += 1
        self.reset_k = self.k
        self.hold = self.zero.copy()
        self._publish(None)
        return self.x

    def _watchdog_ok(self, now: float) -> bool:
        timeout = self.params.values["command_timeout"]
        ok = timeout <= 0 or now - self.last_cmd_wall <= timeout
        if not ok and not self.watchdog_tripped:
            self.get_logger().warning(f"watchdog: no command for {timeout:g} s, applying zero force")
        elif ok and self.watchdog_tripped:
            self.get_logger().info("watchdog: commands resumed")
        self.watchdog_tripped = not ok
        return ok

    def _tick(self) -> None:  # realtime mode
        ok = self._watchdog_ok(time.monotonic())
        if not ok:
            self.counts["watchdog_steps"] += 1
        self._advance(self.hold if ok else self.zero)

    def _watchdog(self) -> None:  # lockstep mode: step with zero force after the timeout
        if self.params.values["mode"] != "lockstep":
            return
        if self.pending is not None:  # the command is here; the step waits for pacing or the recorder
            self._step_if_allowed()
            return
        timeout = self.params.values["command_timeout"]
        now = time.monotonic()
        if timeout > 0 and now - self.published_wall > timeout:
            if not self.watchdog_tripped:
                self.get_logger().warning(f"watchdog: no command for {timeout:g} s, applying zero force")
            self.watchdog_tripped = True
            self.counts["watchdog_steps"] += 1
            self.stale = 0  # an answer that late is assumed lost
            self._advance(self.zero)

    # ---------------------------------------------------------------- callbacks
    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            u = conv.command_from_msg(msg, self.jm.control_dim)
        except conv.ConversionError as e:
            self.counts["rejected_commands"] += 1
            self.get_logger().warning(f"rejected command #{self.counts['rejected_commands']}: {e}",
                                      throttle_duration_sec=2.0)
            return
        u, clamped = self.limit.clamp(u)
        if clamped:
            self.counts["clamped_commands"] += 1
            self.get_logger().warning(f"command clamped to the actuator limit max_effort {self.limit.as_list()} "
                                      f"(#{self.counts['clamped_commands']})", throttle_duration_sec=5.0)
        self.last_cmd_wall = time.monotonic()
        if self.params.values["mode"] == "lockstep":
            if self.stale > 0:  # answers a sample of the previous episode
                self.stale -= 1
                self.get_logger().debug("discarded a command answering a pre-reset sample")
                return
            if self.watchdog_tripped:
                self.get_logger().info("watchdog: commands resumed")
                self.watchdog_tripped = False
            self.awaiting = False
            self.pending = u
            self._step_if_allowed()
        else:
            self.hold = u

    def _step_if_allowed(self) -> None:
        """Lockstep: take the pending step unless pacing or the recorder holds it back."""
        if self.pending is None or self.pace_timer is not None:
            return
        rate = self.params.values["lockstep_max_rate"]
        wait = self.published_wall + 1.0 / rate - time.monotonic() if rate > 0 else 0.0
        if wait > 0:  # too early: step when the pacing period is over
            self.pace_timer = steady_timer(self, wait, self._paced_step)
            return
        if self._recorder_behind():
            return  # stepped by _on_recorded, or by _watchdog on a timeout
        u, self.pending = self.pending, None
        self._advance(u)

    def _recorder_behind(self) -> bool:
        """True while a live recorder has not acknowledged the samples up to k - max_lag."""
        v = self.params.values
        if self.recorder is None or self.recorded_k is None or self.k - self.recorded_k <= v["lockstep_max_lag"]:
            self.blocked_since = None
            return False
        if self.recorder.get_publisher_count() == 0:  # the recorder has gone: no flow control until one acks
            self.recorded_k = self.blocked_since = None
            return False
        now = time.monotonic()
        if self.blocked_since is None:
            self.blocked_since = now
            self.counts["recorder_waits"] += 1
            return True
        timeout = v["lockstep_recorder_timeout"]
        if timeout > 0 and now - self.blocked_since > timeout:
            self.counts["recorder_timeouts"] += 1
            self.get_logger().warning(
                f"recorder {self.recorder.topic_name} {self.k - self.recorded_k} samples behind for "
                f"{timeout:g} s: stepping anyway", throttle_duration_sec=10.0)
            self.blocked_since = None
            return False
        return True

    def _on_recorded(self, msg: UInt64MultiArray) -> None:
        try:
            k = conv.recorded_stamp(msg) // self.dt_ns
        except conv.ConversionError as e:
            self.get_logger().warning(f"ignored a recorder acknowledgement: {e}", throttle_duration_sec=10.0)
            return
        self.recorded_k = k  # the newest answer (a restarted plant's stamps start again at 0)
        if self.pending is not None and self.params.values["mode"] == "lockstep":
            self._step_if_allowed()

    def _paced_step(self) -> None:
        if self.pace_timer is not None:
            self.destroy_timer(self.pace_timer)
            self.pace_timer = None
        self._step_if_allowed()

    def _on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        timeout = self.params.values["command_timeout"]
        answering = timeout <= 0 or time.monotonic() - self.last_cmd_wall < timeout
        if self.params.values["mode"] == "lockstep" and self.awaiting and answering:
            self.stale = 1  # the answer to the last pre-reset sample is still in flight
        self.pending = None  # a deferred (paced or held) step belongs to the old episode
        self.blocked_since = None
        self._start_episode()
        if self.step_timer is not None:
            self.step_timer.reset()  # a full period before the first step of the new episode
        i0 = self.scn.initial_state
        within, dist = initial_state_check(self.y, i0.mu0, i0.sigma0, self._sigma_now())
        conv.fill_reset_response(response, self.episode, self.k, self.k * self.dt_ns, self.y, within, dist)
        why = f" ({request.reason})" if request.reason else ""
        self.get_logger().debug(f"reset{why}: {response.message}")
        return response

    def _log_counts(self) -> None:
        self.get_logger().debug("plant counters: " + ", ".join(f"{k}={v}" for k, v in self.counts.items())
                               + f", sigma={self._sigma_now():g}")


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, sys.argv if args is None else args)


if __name__ == "__main__":
    sys.exit(main())

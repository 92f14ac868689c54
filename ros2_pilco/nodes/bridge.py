"""Robot bridge: a robot's driver on one side, the learning graph on the other, in place of the
plant node (``ros2 run ros2_pilco bridge``, ``ros2-pilco-bridge``).

Robot side (standard messages, ros2_control conventions): reads the robot's
``sensor_msgs/JointState`` on ``robot.state_topic`` at whatever rate the driver publishes
(best effort; the scenario's joints picked by name, other joints and the driver's measured
effort ignored) and writes ``std_msgs/Float64MultiArray`` on ``robot.command_topic``: the F
efforts of the scenario's ``plant.actuated`` joints in order, as a forward command
controller takes them.

Learning side, the plant node's contract (``conversions``): sample k of the learning clock
(node clock, ROS time, so sim time too) is the robot state held at t_k = t0 + k dt: the newest
one measured by then (``robot.stamp_source``: the driver's header stamp, or when the message
arrived), taken once the first state after t_k has arrived (``core.robot.History``; a timer
callback that runs late still takes each sample it owes at its own time,
``core.robot.due_samples``); it is published on ``joint_states`` with stamp k dt (an exact
multiple of dt) and on ``plant/sample_index``. Its ``effort`` is the command the bridge applied over the step that
ended there: the time average of what it had sent the robot between t_{k-1} and t_k (the
answer to sample k-1, and the command before it for as long as that answer took to arrive;
before its first command the bridge counts the robot's as zero); empty on an episode's first
sample. ``effort_command`` from the controller is forwarded as it arrives, clamped to the
hard actuator limit ``max_effort`` (read-only, ``core.limits``).

A sample for which no new robot state arrived since the previous one is left out (a gap the
recorder sees), never repeated.

Stopping ("stop commanding", ``stop_action``: ``zero`` sends zero effort every dt, ``hold``
sends nothing, so a forward command controller keeps its last command): when the robot state
held at a sample's time is older than ``stale_timeout`` (stale: no sample is published, the
recorder sees the gap, and the first sample after it starts a new episode), when no
``effort_command`` came for ``command_timeout`` s, and when a reset begins. Commands arriving
meanwhile are dropped (counted).

Reset (``plant/reset``, ros2_pilco_msgs/ResetEpisode), by ``reset.mode``: ``routine`` calls
the robot's ``std_srvs/Trigger`` homing service ``reset.service``, then waits until every
checked state changed by at most ``reset.settle_tolerance`` over ``reset.settle_time``
(``core.robot.Settler``); ``operator`` waits until a person confirms on ``~/confirm_reset``
(std_srvs/Trigger; ``ros2-pilco confirm-reset``). No samples are published during a reset;
the next one starts the episode, and the answer names it, with its measured state and
whether that lies in the scenario's initial distribution.

Diagnostics on ``/diagnostics``: counters, reset state, and the latency the bridge adds:
``latency_command_ms_*`` (the controller's command received -> the robot's published),
``latency_sample_ms_*`` (a sample's time t_k -> the sample published, which includes waiting
for the robot's next state) and ``latency_state_ms_*`` (the robot state measured -> published
as a sample; includes the driver's own period and transport).

One thread runs every callback (a single-threaded executor): rclpy's multi-threaded executor
spins its Python wait loop while a callback runs in its pool, and the GIL it holds can starve
the robot-state callbacks for up to a second, which loses states and leaves samples out. A reset
is a coroutine instead: it waits by handing the thread back to the executor (``_turn``), so
robot states, ticks and commands keep flowing while the robot homes or the operator works.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from ros2_pilco_msgs.srv import ResetEpisode
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt64MultiArray
from std_srvs.srv import Trigger

from ros2_pilco.core.robot.sampling import History, Settler, due_samples, initial_state_check
from ros2_pilco.nodes import conversions as conv
from ros2_pilco.nodes.params import (
    ParameterError,
    ParamSpec,
    ParamWatcher,
    declare,
    declare_max_effort,
    declare_scenario,
)
from ros2_pilco.nodes.runtime import DISCOVERY_SETTLE, run_node

RESET_MODES = ("routine", "operator")
STOP_ACTIONS = ("zero", "hold")
MAX_CATCH_UP = 10  # samples a late timer callback still takes (older ones are left out: a gap)
CLOCK_MISMATCH_NS = 1_000_000_000  # a robot stamp further than this from the node's clock is refused
PROMPT_PERIOD = 30.0  # s: the operator's prompt is logged again this often while a reset waits


class ResetFailed(Exception):
    """A reset that could not start a new episode; the text says why."""


class _Turn:
    """Awaitable that gives the executor's thread back once: the coroutine resumes at the
    executor's next wake-up (a robot state, a tick, or its spin slice)."""

    def __await__(self):
        yield


@dataclass
class RobotSample:
    state: np.ndarray  # [D]
    wall_ns: int  # wall clock when the middleware received it


def _stats_ms(values: deque) -> dict[str, float]:
    if not values:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    a = np.asarray(values) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


class BridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("bridge")
        scn = declare_scenario(self)
        self.scn = scn
        self.jm = conv.JointMap.for_scenario(scn)
        self.limit = declare_max_effort(self, scn)
        self.dt_ns = conv.dt_ns(scn.dt)
        r = scn.plant.reset
        mode = r.mode if r.mode in RESET_MODES else "operator"
        d = scn.state_dim
        self.specs = [
            ParamSpec("robot.state_topic", "/joint_states", "the robot driver's sensor_msgs/JointState (read-only)",
                      read_only=True),
            ParamSpec("robot.command_topic", "/effort_controller/commands", "the robot's forward command "
                      "controller, std_msgs/Float64MultiArray of the actuated joints' efforts (read-only)",
                      read_only=True),
            ParamSpec("robot.stamp_source", "header", "when a robot state was measured: header (the driver's "
                      "stamp, on this node's clock; unstamped messages count by receipt) or receipt (when it "
                      "arrived) (read-only)", choices=("header", "receipt"), read_only=True),
            ParamSpec("stale_timeout", max(0.1, 2.0 * scn.dt), "s: a robot state older than this is stale: no "
                      "sample, stop commanding (read-only; default 2 dt, at least 0.1)", 1e-3, 3600.0, read_only=True),
            ParamSpec("command_timeout", 0.5, "s without effort_command before the bridge stops commanding "
                      "(0: never; read-only)", 0.0, 3600.0, read_only=True),
            ParamSpec("stop_action", "zero", "stop commanding means: zero (send zero effort every dt) or hold "
                      "(send nothing: the robot's controller keeps its last command) (read-only)",
                      choices=STOP_ACTIONS, read_only=True),
            ParamSpec("reset.mode", mode, "routine (call reset.service, wait until settled) or operator (wait "
                      "for ~/confirm_reset) (read-only)", choices=RESET_MODES, read_only=True),
            ParamSpec("reset.service", r.service, "routine: the robot's std_srvs/Trigger homing service "
                      "(read-only)", read_only=True),
            ParamSpec("reset.settle_time", float(r.settle_time), "routine: s the state must stay within "
                      "reset.settle_tolerance (read-only)", 1e-3, 3600.0, read_only=True),
            ParamSpec("reset.settle_tolerance", [-1.0 if t is None else float(t) for t in r.settle_tolerance]
                      or [-1.0] * d, "routine: per state, the largest change over settle_time at rest "
                      "(-1: not checked; read-only)", read_only=True),
            ParamSpec("reset.timeout", float(r.timeout), "s for the homing routine and settling, or for the "
                      "operator's confirmation (0: no limit; read-only)", 0.0, 1e6, read_only=True),
            ParamSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", 0.05, 3600.0),
        ]
        v = declare(self, self.specs)
        self.params = ParamWatcher(self, self.specs, v)
        self.stale_ns = int(v["stale_timeout"] * 1e9)
        tol = [None if t < 0 else float(t) for t in v["reset.settle_tolerance"]]
        if len(tol) != d:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter reset.settle_tolerance must have "
                                 f"{d} entries (one per state), got {len(tol)}")
        if v["reset.mode"] == "routine":
            if not v["reset.service"]:
                raise ParameterError(f"{self.get_fully_qualified_name()}: reset.mode routine needs reset.service "
                                     "(the robot's std_srvs/Trigger homing service)")
            if all(t is None for t in tol):
                raise ParameterError(f"{self.get_fully_qualified_name()}: reset.mode routine needs "
                                     "reset.settle_tolerance on at least one state")
            window = int(math.ceil(v["reset.settle_time"] / scn.dt - 1e-9)) + 1
            self.settler: Settler | None = Settler(tol, max(2, window))
        else:
            self.settler = None

        self.robot = History(maxlen=4096)  # RobotSample by node-clock time of measurement (robot.stamp_source)
        self.sent = History(maxlen=256)  # commands sent to the robot by node-clock time
        self.t0_ns = self.get_clock().now().nanoseconds
        self.sent.add(self.t0_ns, np.zeros(self.jm.control_dim))  # nothing sent yet: counted as zero
        self.tick_k = 0  # the newest sample index taken (or left out)
        self.taken_t = -1  # measurement time of the robot state of the last sample taken
        self.k = -1  # index of the last published sample
        self.episode = -1
        self.episode_start = True  # the next published sample starts an episode
        self.last_cmd_wall = time.monotonic()
        self.stale = True
        self.stale_since: float | None = None
        self.timed_out = False
        self.reset_state = "idle"  # idle | stopping | homing | settling | waiting_for_operator | starting
        self.confirmed = threading.Event()
        self.started = threading.Event()
        self.closing = threading.Event()
        self.in_reset = threading.Event()  # a reset callback is running
        self.started_sample: tuple[int, int, np.ndarray] | None = None
        self.counts = {"samples": 0, "robot_states": 0, "rejected_robot_states": 0, "repeated_states": 0,
                       "stale_ticks": 0,
                       "commands_forwarded": 0, "rejected_commands": 0, "dropped_commands": 0,
                       "clamped_commands": 0, "stop_commands": 0, "resets": 0, "resets_failed": 0}
        self.last_error = ""
        self.lat_cmd: deque = deque(maxlen=2000)  # effort_command received -> robot command published
        self.lat_sample: deque = deque(maxlen=2000)  # sample time t_k -> sample published
        self.lat_state: deque = deque(maxlen=2000)  # robot state measured -> published as a sample

        # A coroutine callback holds its group until it returns: the reset (and the homing client
        # it awaits) is in a group of its own, so the robot side never waits for it.
        io, srv = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup()
        self.pub_state = self.create_publisher(JointState, "joint_states", conv.STATE_WRITER_QOS)
        self.pub_index = self.create_publisher(UInt64MultiArray, "plant/sample_index", conv.STATE_WRITER_QOS)
        self.pub_robot = self.create_publisher(Float64MultiArray, v["robot.command_topic"], conv.ROBOT_COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
        self.create_subscription(JointState, v["robot.state_topic"], self._on_robot_state, conv.ROBOT_STATE_QOS,
                                 callback_group=io)
        self.create_subscription(Float64MultiArray, "effort_command", self._on_command, conv.SENSOR_QOS,
                                 callback_group=io)
        self.create_timer(scn.dt, self._tick, callback_group=io)
        self.create_service(ResetEpisode, "plant/reset", self._on_reset, callback_group=srv)
        self.create_service(Trigger, "~/confirm_reset", self._on_confirm, callback_group=srv)
        self.homing = self.create_client(Trigger, v["reset.service"], callback_group=srv) \
            if v["reset.mode"] == "routine" else None
        self.create_timer(v["diagnostics_period"], self._publish_diagnostics, callback_group=srv)
        self.get_logger().info(
            f"bridge for {scn.plant.name!r} (scenario {scn.name!r}): robot state {v['robot.state_topic']} -> "
            f"joint_states every {scn.dt} s, effort_command -> {v['robot.command_topic']} (joints "
            f"{[self.jm.joint_names[j] for j in self.jm.actuated]}), actuator limit max_effort="
            f"{self.limit.as_list()}, reset {v['reset.mode']}"
            + (f" via {v['reset.service']}" if v["reset.mode"] == "routine" else "")
            + f", stop action {v['stop_action']}; waiting for the robot state")

    # ---------------------------------------------------------------- robot side
    def _on_robot_state(self, msg: JointState, info: dict) -> None:
        try:
            y = conv.state_from_robot(self.jm, msg)
        except conv.ConversionError as e:
            self.counts["rejected_robot_states"] += 1
            self.last_error = f"robot state rejected: {e}"
            self.get_logger().warning(f"rejected robot state #{self.counts['rejected_robot_states']}: {e}",
                                      throttle_duration_sec=5.0)
            return
        wall = time.time_ns()
        received = int((info.get("received_timestamp") if isinstance(info, dict) else None) or wall)
        now = self.get_clock().now().nanoseconds
        t = now - max(0, wall - received)  # node-clock time the middleware received it
        if self.params.values["robot.stamp_source"] == "header" and (msg.header.stamp.sec or msg.header.stamp.nanosec):
            stamp = conv.ns_from_stamp(msg.header.stamp)
            if abs(stamp - t) > CLOCK_MISMATCH_NS:
                self.counts["rejected_robot_states"] += 1
                self.last_error = (f"robot state stamped {(stamp - t) * 1e-9:+.3f} s from this node's clock")
                self.get_logger().error(f"{self.last_error}: synchronise the clocks, or set robot.stamp_source "
                                        "receipt", throttle_duration_sec=10.0)
                return
            t = min(stamp, t)  # measured at its stamp, never later than it arrived
        self.robot.add(t, RobotSample(y, received))
        self.counts["robot_states"] += 1
        self._take_due(now)

    def _send(self, u: np.ndarray) -> None:
        self.pub_robot.publish(conv.command_msg(u))
        self.sent.add(self.get_clock().now().nanoseconds, u)

    def _stop_commanding(self, why: str) -> None:
        """Apply ``stop_action`` once: zero effort, or nothing (the robot keeps its last command)."""
        if self.params.values["stop_action"] == "zero":
            self._send(np.zeros(self.jm.control_dim))
            self.counts["stop_commands"] += 1
        self.get_logger().debug(f"stop commanding: {why}")

    # ---------------------------------------------------------------- learning side
    def _on_command(self, msg: Float64MultiArray, info: dict) -> None:
        t0 = time.time_ns()
        try:
            u = conv.command_from_msg(msg, self.jm.control_dim)
        except conv.ConversionError as e:
            self.counts["rejected_commands"] += 1
            self.get_logger().warning(f"rejected command #{self.counts['rejected_commands']}: {e}",
                                      throttle_duration_sec=2.0)
            return
        u, clamped = self.limit.clamp(u)
        if self.reset_state != "idle" or self.stale:
            self.counts["dropped_commands"] += 1  # a reset owns the robot, or its state is unknown
            return
        self._send(u)
        self.counts["commands_forwarded"] += 1
        if clamped:
            self.counts["clamped_commands"] += 1
            self.get_logger().warning(f"command clamped to the actuator limit max_effort {self.limit.as_list()} "
                                      f"(#{self.counts['clamped_commands']})", throttle_duration_sec=5.0)
        self.last_cmd_wall = time.monotonic()
        if self.timed_out:
            self.timed_out = False
            self.get_logger().info("commands resumed")
        received = info.get("received_timestamp") if isinstance(info, dict) else None
        self.lat_cmd.append(max(0.0, (time.time_ns() - int(received or t0)) * 1e-9))

    def _tick(self) -> None:
        self._take_due(self.get_clock().now().nanoseconds)
        if self.stale and self.reset_state in ("idle", "starting"):  # in homing or an operator's reset: theirs
            self._stop_commanding("robot state stale")
        elif self.reset_state == "idle":
            self._watchdog()

    def _take_due(self, now: int) -> None:
        """Take every sample whose time has come, each once the first robot state after its time
        is here (so no state still in transit is missed), or once it is stale."""
        for k in due_samples(now, self.t0_ns, self.dt_ns, self.tick_k, MAX_CATCH_UP):
            t = self.t0_ns + k * self.dt_ns
            newest = self.robot.newest()
            if newest is not None and newest[0] <= t and now - t <= self.stale_ns:
                return  # taken when the next robot state arrives
            self._take(k)
            self.tick_k = k

    def _take(self, k: int) -> bool:
        """Sample k from the robot state held at its time; False if that state is stale."""
        t = self.t0_ns + k * self.dt_ns
        held = self.robot.at(t)
        if held is None or t - held[0] > self.stale_ns:
            self._on_stale(None if held is None else t - held[0])
            return False
        s: RobotSample = held[1]
        if held[0] <= self.taken_t:  # no new measurement since the last sample: left out, not repeated
            self.counts["repeated_states"] += 1
            self.get_logger().warning("no new robot state within a sample period: sample left out (the driver "
                                      "must publish faster than 1/dt)", throttle_duration_sec=10.0)
            return True
        self.taken_t = held[0]
        if self.stale:
            self.stale = False
            self.episode_start = True  # continuity with the samples before the gap is lost
            self.get_logger().info("robot state is fresh again" if self.stale_since is not None
                                   else "robot state received: publishing samples")
        state = self.reset_state
        if state == "settling" and self.settler is not None:
            self.settler.add(s.state)
        if state in ("idle", "starting"):  # no samples while a reset owns the robot
            self._publish_sample(k, t, held[0], s)
            if state == "starting":
                self.started_sample = (self.episode, k, s.state)
                self.reset_state = "idle"  # the controller's answer to this first sample is forwarded
                self.last_cmd_wall = time.monotonic()  # the command timeout counts from here
                self.started.set()
        return True

    def _publish_sample(self, k: int, t: int, held_t: int, s: RobotSample) -> None:
        effort = None
        if self.episode_start:
            self.episode += 1
            self.episode_start = False
        else:
            effort = self.sent.mean_over(t - self.dt_ns, t)
            if effort is None:
                effort = np.zeros(self.jm.control_dim)
        stamp = k * self.dt_ns
        self.pub_state.publish(conv.joint_state_msg(self.jm, s.state, stamp, effort))
        self.pub_index.publish(conv.sample_index_msg(k, self.episode, stamp))
        self.k = k
        self.counts["samples"] += 1
        now = self.get_clock().now().nanoseconds
        self.lat_sample.append(max(0.0, (now - t) * 1e-9))
        self.lat_state.append(max(0.0, (now - held_t) * 1e-9))

    def _on_stale(self, age_ns: int | None) -> None:
        self.counts["stale_ticks"] += 1
        if not self.stale:
            self.stale = True
            self.stale_since = time.monotonic()
            self.last_error = f"robot state stale (newest {age_ns * 1e-9:.3f} s old)" if age_ns is not None \
                else "robot state stale"
            self.get_logger().warning(f"{self.last_error}, stale_timeout {self.params.values['stale_timeout']:g} s: "
                                      "no samples, stop commanding")

    def _watchdog(self) -> None:
        timeout = self.params.values["command_timeout"]
        if timeout <= 0 or time.monotonic() - self.last_cmd_wall <= timeout:
            return
        if not self.timed_out:
            self.timed_out = True
            self.get_logger().warning(f"no effort_command for {timeout:g} s: stop commanding "
                                      f"({self.params.values['stop_action']})")
        self._stop_commanding("command timeout")

    # ---------------------------------------------------------------- reset
    async def _on_reset(self, request: ResetEpisode.Request,
                        response: ResetEpisode.Response) -> ResetEpisode.Response:
        if self.reset_state != "idle":
            response.success = False
            response.message = f"a reset is already in progress ({self.reset_state})"
            return response
        self.reset_state = "stopping"
        self.in_reset.set()
        v = self.params.values
        why = f" ({request.reason})" if request.reason else ""
        self.get_logger().info(f"reset{why}: {v['reset.mode']}")
        self.counts["resets"] += 1
        timeout = float(v["reset.timeout"])
        deadline = time.monotonic() + timeout if timeout > 0 else math.inf
        try:
            self._stop_commanding("reset")
            if v["reset.mode"] == "routine":
                await self._homing(deadline)
            else:
                await self._wait_for_operator(deadline)
            self.started.clear()
            self.episode_start = True
            self.reset_state = "starting"
            if not await self._wait(self.started.is_set, min(deadline, time.monotonic() + 10 * self.scn.dt + 5.0)):
                raise ResetFailed(f"no fresh robot state to start the episode with ({self.last_error})")
            episode, k, y0 = self.started_sample  # type: ignore[misc]
            i0 = self.scn.initial_state
            within, dist = initial_state_check(y0, i0.mu0, i0.sigma0, self.scn.noise.std)
            conv.fill_reset_response(response, episode, k, k * self.dt_ns, y0, within, dist)
            if not within:
                self.get_logger().warning(f"episode {episode} starts outside the initial distribution "
                                          f"(Mahalanobis distance {dist:.2f})")
            self.get_logger().info(f"reset done: {response.message}")
        except ResetFailed as e:
            self.counts["resets_failed"] += 1
            self.last_error = f"reset failed: {e}"
            self.get_logger().error(self.last_error)
            response.success, response.message = False, str(e)
            self.episode_start = True  # whatever the robot did, the stream does not continue the old episode
        finally:
            if self.reset_state != "idle":  # a failed reset: the stream resumes (as a new episode)
                self.last_cmd_wall = time.monotonic()
                self.reset_state = "idle"
            self.in_reset.clear()
        return response

    async def _wait(self, done, deadline: float) -> bool:
        """Let the executor run until ``done()``; False at ``deadline`` (monotonic s)."""
        while not done():
            if self.closing.is_set():
                raise ResetFailed("the bridge is shutting down")
            if time.monotonic() > deadline:
                return False
            await _Turn()
        return True

    async def _homing(self, deadline: float) -> None:
        assert self.homing is not None and self.settler is not None
        self.reset_state = "homing"
        name = self.homing.srv_name
        if not self.homing.service_is_ready():
            if not await self._wait(self.homing.service_is_ready, min(deadline, time.monotonic() + 10.0)):
                raise ResetFailed(f"homing service {name} is not available")
            settled = time.monotonic() + DISCOVERY_SETTLE  # it has just appeared: let it match this client
            await self._wait(lambda: time.monotonic() >= settled, deadline)
        future = self.homing.call_async(Trigger.Request())
        if not await self._wait(future.done, deadline):
            raise ResetFailed(f"homing service {name} did not answer within reset.timeout")
        answer = future.result()
        if answer is None or not answer.success:
            raise ResetFailed(f"homing service {name} failed: {'' if answer is None else answer.message}")
        self.get_logger().info(f"homing: {answer.message or 'done'}; waiting until the state settles")
        self.settler.clear()
        self.reset_state = "settling"
        if not await self._wait(lambda: self.settler.settled, deadline):  # type: ignore[union-attr]
            spread = self.settler.spread()
            raise ResetFailed(f"the state did not settle within reset.timeout (largest change over "
                              f"{self.params.values['reset.settle_time']:g} s: {np.round(spread, 4).tolist()}, "
                              f"tolerance {list(self.settler.tolerance)})")

    async def _wait_for_operator(self, deadline: float) -> None:
        self.confirmed.clear()
        self.reset_state = "waiting_for_operator"
        i0 = self.scn.initial_state
        prompt = (f"reset: waiting for the operator to bring the robot to its initial state (mean "
                  f"{np.round(i0.mu0, 3).tolist()}, std {np.round(np.sqrt(np.diag(i0.sigma0)), 3).tolist()}) and "
                  f"confirm: ros2-pilco confirm-reset --namespace {self.get_namespace()} (or call "
                  f"{self.get_fully_qualified_name()}/confirm_reset)")
        self.get_logger().warning(prompt)
        while not await self._wait(self.confirmed.is_set, min(deadline, time.monotonic() + PROMPT_PERIOD)):
            if time.monotonic() > deadline:
                raise ResetFailed("the operator did not confirm within reset.timeout")
            self.get_logger().warning(prompt)
        self.get_logger().info("reset confirmed by the operator")

    def _on_confirm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.reset_state != "waiting_for_operator":
            response.success = False
            response.message = f"no reset is waiting for confirmation (reset state: {self.reset_state})"
            return response
        self.confirmed.set()
        response.success = True
        response.message = f"confirmed: episode {self.episode + 1} starts at the next sample"
        return response

    def close(self) -> None:
        """A reset in progress ends, answered as failed, in the executor's next turns (run_node
        spins while :meth:`draining`)."""
        self.closing.set()

    def draining(self) -> bool:
        return self.in_reset.is_set()

    # ---------------------------------------------------------------- reporting
    def _publish_diagnostics(self) -> None:
        cmd, sm, st = _stats_ms(self.lat_cmd), _stats_ms(self.lat_sample), _stats_ms(self.lat_state)
        values = {"reset_state": self.reset_state, "episode": self.episode, "sample": self.k,
                  "stale": self.stale, "max_effort": self.limit.as_list(), **self.counts,
                  **{f"latency_command_ms_{k}": v for k, v in cmd.items()},
                  **{f"latency_sample_ms_{k}": v for k, v in sm.items()},
                  **{f"latency_state_ms_{k}": v for k, v in st.items()},
                  "last_error": self.last_error}
        waiting = self.reset_state == "waiting_for_operator"
        level = DiagnosticStatus.WARN if self.stale or waiting or self.timed_out else DiagnosticStatus.OK
        text = ("waiting for the operator to confirm the reset" if waiting else
                "robot state stale" if self.stale else f"{self.reset_state}, episode {self.episode}, "
                f"{self.counts['samples']} samples")
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [conv.diagnostic_status(self.get_fully_qualified_name(), level, text, values)]
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> int:
    return run_node(BridgeNode, sys.argv if args is None else args)


if __name__ == "__main__":
    sys.exit(main())

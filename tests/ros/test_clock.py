"""One clock: the simulated plant publishes /clock, and every launched node stamps on it.

Both launchers start every node with use_sim_time while the simulated plant runs, so the
samples, the tracker and learner status and /diagnostics share the plant's time base (what
`ros2 bag`, Foxglove and PlotJuggler plot by). Periodic status and diagnostics run on steady
timers: they keep coming while a lockstep plant waits and simulated time stands still.
"""

from __future__ import annotations

import bisect
import os
import re
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros2_pilco_msgs.msg import LearnerStatus, TrackerStatus
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, set_params, start_node

DT_NS = conv.dt_ns(load_scenario("cartpole").dt)
LAG = 3  # dt a stamp may trail the latest /clock the test saw (delivery delays, see below)


def clock_ns(collector) -> list[int]:
    return [conv.ns_from_stamp(m.clock) for m in collector.snapshot()]


def test_the_plant_publishes_each_samples_time_on_clock_in_real_time_mode(ros):
    start_node(ros, "plant", params={"real_time_factor": 5.0})
    # /clock's own depth of 1 keeps only the newest tick; this test wants to see every one
    clock = ros.subscribe(Clock, "/clock", QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT))
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.RECORD_QOS)
    states.wait_for(25, timeout=40)
    ros.unsubscribe(states)
    ros.unsubscribe(clock)
    ticks = clock_ns(clock)
    stamps = [conv.ns_from_stamp(m.header.stamp) for m in states.snapshot()]
    assert ticks == sorted(ticks) and all(t % DT_NS == 0 for t in ticks), ticks[:20]
    inside = [s for s in stamps if ticks[0] <= s <= ticks[-1]]
    assert len(inside) >= 15
    missed = [s for s in inside if s not in set(ticks)]
    assert len(missed) <= 1, f"samples whose time never came on /clock: {missed}"  # /clock is best effort


def _pid(output: str, node: str) -> int:
    m = re.search(rf"\[launch\] started {node} \(pid (\d+)\)", output)
    return int(m.group(1)) if m else 0


def test_in_a_lockstep_run_every_stamp_is_within_one_dt_of_the_latest_clock(ros, tmp_path):
    launch = ros.start("launch", "ros2-pilco", "launch", "--lockstep", "--lockstep-rate", "5",
                       "--data-dir", str(tmp_path / "data"), "--param", "learner:auto_start=false")
    for n in ("plant", "controller", "monitor", "learner"):
        ros.wait_for_node(n, timeout=60)
    for n in ("plant", "controller", "monitor", "learner"):
        got = ros.call(GetParameters, f"{NS}/{n}/get_parameters", GetParameters.Request(names=["use_sim_time"]))
        assert got.values[0].bool_value is True, f"{n} does not run on simulated time"
    clock = ros.subscribe(Clock, "/clock", conv.CLOCK_QOS)
    topics = {"joint_states": ros.subscribe(JointState, f"{NS}/joint_states", conv.RECORD_QOS),
              "monitor/status": ros.subscribe(TrackerStatus, f"{NS}/monitor/status", conv.STATUS_QOS),
              "learner/status": ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS),
              "/diagnostics": ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)}
    wait_until(lambda: clock_ns(clock) and clock_ns(clock)[-1] >= 20 * DT_NS, 60, "2 s of simulated time")
    t_start = time.monotonic()
    time.sleep(5.0)

    # Simulated time stands still: the controller stops answering and the plant (no command
    # watchdog) waits. Status and diagnostics must keep coming, stamped at the frozen time.
    assert set_params(ros, "plant", command_timeout=0.0)[0].successful
    controller = _pid(launch.output(), "controller")
    os.kill(controller, signal.SIGSTOP)
    try:
        def frozen():
            c = clock.last()
            return c is not None and time.monotonic() - clock.stamps[-1] > 1.5
        wait_until(frozen, 20, "/clock to stand still")
        t_freeze, frozen_ns = time.monotonic(), clock_ns(clock)[-1]
        time.sleep(4.0)
        t_thaw = time.monotonic()
    finally:
        os.kill(controller, signal.SIGCONT)
    wait_until(lambda: clock_ns(clock)[-1] > frozen_ns, 20, "/clock to move on after the pause")
    assert set_params(ros, "plant", command_timeout=0.5)[0].successful
    time.sleep(2.0)
    t_end = time.monotonic()
    for col in (clock, *topics.values()):
        ros.unsubscribe(col)

    ticks, tick_at = clock_ns(clock), list(clock.stamps)

    def stamped(name: str) -> list[tuple[float, int]]:
        col = topics[name]
        return [(r, conv.ns_from_stamp(m.header.stamp)) for m, r in zip(col.snapshot(), col.stamps)
                if t_start <= r <= t_end]

    def latest_clock(r: float) -> int:
        return ticks[bisect.bisect_right(tick_at, r) - 1]

    # A stamp is the publisher's latest /clock when it published: never ahead of the clock by
    # more than a dt, and behind the clock this test last saw by at most the delivery delay of
    # /clock to the publisher and of the message to the test (LAG dt under a loaded machine). A
    # wall-clock stamp, or one that stopped following /clock, is off by far more.
    for name in topics:
        got = stamped(name)
        assert len(got) >= 5, f"{name}: only {len(got)} messages"
        off = [(round((s - latest_clock(r)) / DT_NS, 2), s) for r, s in got
               if not -LAG * DT_NS <= s - latest_clock(r) <= DT_NS]
        assert not off, f"{name}: stamps more than one dt ahead of or {LAG} dt behind the latest /clock " \
                        f"({DT_NS} ns per dt), in dt: {off[:10]}"
    # during the pause: no step, and still learner status and monitor diagnostics at their 1 s period
    paused = [t for t, r in zip(ticks, tick_at) if t_freeze <= r <= t_thaw]
    assert all(t == frozen_ns for t in paused), paused
    learner = [s for r, s in stamped("learner/status") if t_freeze <= r <= t_thaw]
    monitor = [s for m, r in zip(topics["/diagnostics"].snapshot(), topics["/diagnostics"].stamps)
               if t_freeze <= r <= t_thaw and any(st.name == f"{NS}/monitor" for st in m.status)
               for s in [conv.ns_from_stamp(m.header.stamp)]]
    assert len(learner) >= 3 and len(monitor) >= 3, (learner, monitor)
    assert set(learner) == {frozen_ns} and set(monitor) == {frozen_ns}, (learner, monitor, frozen_ns)
    assert launch.stop(signal.SIGINT, timeout=40) == 0, launch.output()[-4000:]

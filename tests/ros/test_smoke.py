"""Harness smoke test: real processes, real DDS, one of our own message types crossing over."""

from ros2_pilco_msgs.msg import LearnerStatus


def test_two_processes_exchange_stream_service_and_own_type(ros):
    talker = ros.start("talker", "talker", python_module="tests.ros.peers")
    relay = ros.start("relay", "relay", python_module="tests.ros.peers")
    status = ros.subscribe(LearnerStatus, "relay_status")
    ros.wait_for_node("smoke_talker")
    ros.wait_for_node("smoke_relay")
    # The relay forwards JointState positions (cart position grows by 0.1 per message) and,
    # after its service call over DDS, the talker's answer.
    msgs = status.wait_for(1, timeout=30, where=lambda m: "talker got sigma_pi=0.040 reason=smoke" in m.message)
    first = status.snapshot()[0]
    assert len(first.trial_costs) == 2 and abs(first.trial_costs[1] - 3.14) < 1e-12
    counts = [m.data_points for m in status.snapshot()]
    assert counts == sorted(counts) and counts[-1] >= 5
    assert msgs[-1].phase == "relaying"
    assert relay.stop() == 0, relay.output()
    assert talker.stop() == 0, talker.output()


def test_usr1_prints_stacks_and_a_hanging_shutdown_still_ends_cleanly(ros):
    """`kill -USR1` shows where a node's threads are; Ctrl-C ends the process even when a
    thread never finishes (runtime.EXIT_GRACE after the node closed), with code 0 and a stack
    dump saying why it waited, instead of hanging until someone sends SIGKILL."""
    import signal
    import time

    from ros2_pilco.nodes.runtime import EXIT_GRACE
    from tests.ros.harness import wait_until

    stuck = ros.start("stuck", "stuck", python_module="tests.ros.peers")
    ros.wait_for_node("smoke_stuck")
    wait_until(lambda: "ready" in stuck.output(), 30, "the stuck node's start-up")
    stuck.dump_stacks(wait=0.0)
    wait_until(lambda: "in stuck_forever" in stuck.output(), 10, "a stack dump on SIGUSR1")
    assert stuck.alive() and "shutdown still not finished" not in stuck.output()
    start = time.monotonic()
    assert stuck.stop(signal.SIGINT, timeout=EXIT_GRACE + 30) == 0, stuck.output()
    assert time.monotonic() - start >= EXIT_GRACE - 1.0  # it did wait for the thread first
    out = stuck.output()
    assert "shutdown still not finished" in out and out.count("in stuck_forever") == 2, out[-3000:]


def test_a_second_ctrl_c_ends_a_hanging_shutdown_at_once(ros):
    import signal
    import time

    from ros2_pilco.nodes.runtime import EXIT_GRACE
    from tests.ros.harness import wait_until

    stuck = ros.start("stuck", "stuck", python_module="tests.ros.peers")
    wait_until(lambda: "ready" in stuck.output(), 30, "the stuck node's start-up")
    stuck.proc.send_signal(signal.SIGINT)
    time.sleep(1.0)
    assert stuck.alive()  # waiting for its stuck thread
    start = time.monotonic()
    assert stuck.stop(signal.SIGINT, timeout=EXIT_GRACE + 30) == 0, stuck.output()
    assert time.monotonic() - start < EXIT_GRACE - 2.0, stuck.output()
    assert "second signal 2; exiting now" in stuck.output() and "in stuck_forever" in stuck.output()

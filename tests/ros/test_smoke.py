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

"""`ros2-pilco record` over real DDS: a lockstep run recorded to MCAP and read back by an independent
reader (mcap + mcap-ros2-support), a recorder killed with kill -9, a recorder started after the plant,
and `ros2-pilco plot`."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from ros2_pilco_msgs.msg import LearnerStatus, TrackerStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64MultiArray

from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, second_order_scenario, start_node

EXPECTED_TYPES = {
    f"{NS}/joint_states": "sensor_msgs/msg/JointState",
    f"{NS}/ground_truth": "sensor_msgs/msg/JointState",
    f"{NS}/plant/sample_index": "std_msgs/msg/UInt64MultiArray",
    f"{NS}/effort_command": "std_msgs/msg/Float64MultiArray",
    f"{NS}/policy": "ros2_pilco_msgs/msg/Policy",
    f"{NS}/model": "ros2_pilco_msgs/msg/GPModel",
    f"{NS}/learner/status": "ros2_pilco_msgs/msg/LearnerStatus",
    f"{NS}/learner/recorded": "std_msgs/msg/UInt64MultiArray",
    f"{NS}/monitor/status": "ros2_pilco_msgs/msg/TrackerStatus",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def _stamp(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def read_independently(path: Path):
    """Every message decoded by mcap + mcap-ros2-support alone, through the file's index."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "a recorder stopped by Ctrl-C writes the summary"
        msgs: dict[str, list] = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append((message, decoded))
    return summary, msgs


def test_a_recorded_lockstep_run_reads_back_with_every_topic_and_custom_type(ros, tmp_path):
    scn = second_order_scenario(tmp_path, **{"learning.policy_iters": 5, "learning.gp_restarts": 0,
                                             "horizon": 20})
    out = tmp_path / "run.mcap"
    probe = {"states": ros.subscribe(JointState, f"{NS}/joint_states", conv.RECORD_QOS),
             "index": ros.subscribe(UInt64MultiArray, f"{NS}/plant/sample_index", 10000),
             "status": ros.subscribe(LearnerStatus, f"{NS}/learner/status", 1000),
             "tracker": ros.subscribe(TrackerStatus, f"{NS}/monitor/status", 10000)}
    launch = ros.start("launch", "ros2-pilco", "launch", "--scenario", str(scn), "--lockstep", "--record", str(out),
                       "--data-dir", str(tmp_path / "data"), "--param", "learner:max_trials=1",
                       "--param", "learner:status_period=0.2", "--param", "monitor:retrain.enabled=false")
    probe["status"].wait_for(1, timeout=300, where=lambda m: m.phase in ("operating", "error"))
    assert probe["status"].last().phase == "operating", probe["status"].last().message
    probe["tracker"].wait_for(20, timeout=120, where=lambda m: m.ready)
    assert launch.stop(signal.SIGINT, timeout=60) == 0, launch.output()[-3000:]
    out_text = launch.output()
    assert "[launch] recorder stopped (code 0)" in out_text, out_text[-3000:]
    # the recorder was stopped after the nodes, so it saw their last messages
    order = [line for line in out_text.splitlines() if line.startswith("[launch]") and " stopped (code" in line]
    assert order[-1].startswith("[launch] recorder stopped"), order

    summary, msgs = read_independently(out)
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    for topic, type_name in EXPECTED_TYPES.items():
        assert topics.get(topic) == type_name, (topic, topics)
        assert msgs.get(topic), f"no {topic} messages recorded"
    counts = summary.statistics.channel_message_counts
    by_topic = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
    assert all(by_topic[t] == len(msgs[t]) for t in msgs), "statistics agree with the messages"

    # every sample from the plant's first to its last on all three streams: the recorder joins after
    # the plant has started, and the streams' transient-local history hands it the samples before
    index = [int(d.data[0]) for _, d in msgs[f"{NS}/plant/sample_index"]]
    assert index == list(range(0, index[-1] + 1)), "no sample index missing, from the first"
    dt_ns = int(msgs[f"{NS}/plant/sample_index"][-1][1].data[2]) // index[-1]
    for topic in ("joint_states", "ground_truth"):
        stamps = [_stamp(d) for _, d in msgs[f"{NS}/{topic}"]]
        first, last = stamps[0] // dt_ns, stamps[-1] // dt_ns
        assert stamps == [k * dt_ns for k in range(first, last + 1)], f"{topic}: a sample is missing"
        assert first == 0 and last == index[-1], (topic, first, last)
        assert by_topic[f"{NS}/{topic}"] == index[-1] - first + 1
    stamps = [_stamp(d) for _, d in msgs[f"{NS}/joint_states"]]
    # what the test's own subscriber received is all in the recording
    got = {_stamp(m) for m in probe["states"].snapshot() if _stamp(m) >= stamps[0]}
    assert got and got <= set(stamps), f"{len(got - set(stamps))} received samples not recorded"
    assert set(int(m.data[0]) for m in probe["index"].snapshot() if m.data[0] >= index[0]) <= set(index)

    # custom types decode from the embedded schemas alone
    pol = msgs[f"{NS}/policy"][-1][1]
    assert pol.session == 1 and pol.controller_type and {a.name for a in pol.arrays}
    model = msgs[f"{NS}/model"][-1][1]
    assert {a.name for a in model.arrays} >= set(conv.MODEL_ARRAYS) and model.state_dim == 2
    phases = [d.phase for _, d in msgs[f"{NS}/learner/status"]]
    assert "optimising_policy" in phases and "policy_trial" in phases and phases[-1] == "operating"
    ready = [d for _, d in msgs[f"{NS}/monitor/status"] if d.ready]
    assert ready and all(len(d.chi2) == 2 and d.chi2_lower < d.chi2_upper for d in ready)
    tracked = [_stamp(d) for _, d in msgs[f"{NS}/monitor/status"]]
    seen = [_stamp(m) for m in probe["tracker"].snapshot() if _stamp(m) >= tracked[0]]
    assert seen and set(seen) <= set(tracked), f"monitor statuses not recorded: {sorted(set(seen) - set(tracked))}"

    # rosbag2's conventions: ros2 profile, ros2msg schemas with dependencies, QoS metadata
    with open(out, "rb") as f:
        header = make_reader(f).get_header()
    assert header.profile == "ros2"
    schema = next(s for s in summary.schemas.values() if s.name == "ros2_pilco_msgs/msg/Policy")
    text = schema.data.decode()
    assert schema.encoding == "ros2msg" and "\n" + "=" * 80 + "\nMSG: ros2_pilco_msgs/NamedArray\n" in text
    assert "MSG: std_msgs/Header\n" in text and "MSG: builtin_interfaces/Time\n" in text
    qos = {c.topic: yaml.safe_load(c.metadata["offered_qos_profiles"]) for c in summary.channels.values()}
    assert qos[f"{NS}/policy"][0]["durability"] == "transient_local"
    assert qos[f"{NS}/joint_states"][0]["reliability"] == "reliable"  # (DDS discovery does not carry the depth)
    assert all(c.metadata["topic_type_hash"].startswith("RIHS01_") for c in summary.channels.values())

    # ros2-pilco plot draws the learning curve and the tracking figures from it
    plots = tmp_path / "plots"
    run = subprocess.run([str(Path(sys.prefix) / "bin" / "ros2-pilco"), "plot", str(out), "--out", str(plots)],
                         capture_output=True, text=True, timeout=300, env=ros.env)
    assert run.returncode == 0, run.stdout + run.stderr
    for name in ("learning_curve.png", "sigma_tracking.png", "chi2.png", "cost_over_time.png"):
        assert (plots / name).stat().st_size > 5000, run.stdout
    assert "2 trials of session 1" in run.stdout, run.stdout


def test_a_recorder_killed_with_kill_9_leaves_a_readable_file(ros, tmp_path):
    out = tmp_path / "killed.mcap"
    rec = ros.start("recorder", "ros2-pilco", "record", "-o", str(out), "--flush-period", "0.5")
    wait_until(lambda: "recording every topic" in rec.output(), 30, "recorder up")
    states = ros.subscribe(JointState, f"{NS}/joint_states", conv.RECORD_QOS)
    plant = start_node(ros, "plant", params={"real_time_factor": 5.0})
    wait_until(lambda: f"recording {NS}/joint_states " in rec.output(), 60, "recorder subscribed to the plant")
    states.wait_for(len(states) + 100, timeout=60)
    received = {_stamp(m) for m in states.snapshot()}  # published >= 0.5 s before the kill below
    wait_until(lambda: len(states) >= len(received) + 30, 30, "one more flush period of samples")
    rec.kill()
    assert plant.stop() == 0

    with open(out, "rb") as f, pytest.raises(McapError):  # a killed recorder wrote no summary
        make_reader(f).get_summary()
    # the mcap library's non-seeking reader reads it up to the end of the last chunk written
    recorded, end = [], None
    with open(out, "rb") as f:
        try:
            for _, channel, message, decoded in NonSeekingReader(f, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages(log_time_order=False):
                if channel.topic == f"{NS}/joint_states":
                    recorded.append(_stamp(decoded))
        except EndOfFile as exc:
            end = exc
    assert end is not None, "the file ends without a footer"
    received = {s for s in received if s >= recorded[0]}  # from when the recorder had discovered the plant
    assert len(received) >= 30 and received <= set(recorded), \
        f"{len(received - set(recorded))} samples older than a flush period lost"
    assert recorded == sorted(recorded) and np.all(np.diff(recorded) == np.diff(recorded)[0])

    fixed = tmp_path / "fixed.mcap"
    run = subprocess.run([str(Path(sys.prefix) / "bin" / "ros2-pilco"), "record", "--repair", str(out), "-o",
                          str(fixed)], capture_output=True, text=True, timeout=120, env=ros.env)
    assert run.returncode == 0 and "had no summary" in run.stdout, run.stdout + run.stderr
    with open(fixed, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        counts = reader.get_summary().statistics.channel_message_counts
        channels = reader.get_summary().channels
        js = next(cid for cid, c in channels.items() if c.topic == f"{NS}/joint_states")
        assert counts[js] == len(recorded)


def test_a_recorder_started_after_the_plant_records_the_run_from_its_first_sample(ros, tmp_path):
    index = ros.subscribe(UInt64MultiArray, f"{NS}/plant/sample_index", 10000)
    # 100 samples late, and 900 samples (45 s at 20 samples/s) of the history's depth to spare for
    # the recorder's start-up on a busy machine
    plant = start_node(ros, "plant", params={"real_time_factor": 2.0})
    index.wait_for(100, timeout=120)
    out = tmp_path / "late.mcap"
    rec = ros.start("recorder", "ros2-pilco", "record", "-o", str(out))
    wait_until(lambda: all(f"recording {NS}/{t} " in rec.output() for t in ("joint_states", "plant/sample_index")),
               60, "recorder subscribed to the plant")
    seen = len(index)
    index.wait_for(seen + 50, timeout=60)
    assert rec.stop(signal.SIGINT) == 0, rec.output()[-2000:]
    assert plant.stop() == 0

    _, msgs = read_independently(out)
    recorded = [int(d.data[0]) for _, d in msgs[f"{NS}/plant/sample_index"]]
    assert recorded[0] == 0 and recorded == list(range(len(recorded))), (recorded[:5], rec.output()[-2000:])
    assert len(recorded) >= seen, (len(recorded), seen)
    stamps = [_stamp(d) for _, d in msgs[f"{NS}/joint_states"]]
    assert len(stamps) >= seen and stamps == sorted(stamps) and len(set(np.diff(stamps))) == 1
    by_k = {int(d.data[0]): int(d.data[2]) for _, d in msgs[f"{NS}/plant/sample_index"]}
    assert stamps[0] == by_k[0], "joint_states starts at the plant's first sample too"

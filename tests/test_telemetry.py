"""Telemetry without DDS: rosbag2-style schemas, trials/events derived from status sequences, progress."""

from __future__ import annotations

from mcap_ros2._dynamic import generate_dynamic

from ros2_pilco.telemetry import derive, schemas
from ros2_pilco.telemetry.dashboard import progress


def test_schemas_concatenate_each_dependency_once_after_rosbag2s_delimiter():
    text = schemas.ros2msg_schema("ros2_pilco_msgs/msg/GPModel")
    own = schemas.msg_text("ros2_pilco_msgs", "GPModel")
    assert text.startswith(own)
    delim = "=" * 80 + "\n"
    for dep in ("ros2_pilco_msgs/NamedArray", "std_msgs/Header", "builtin_interfaces/Time"):
        assert text.count(f"{delim}MSG: {dep}\n") == 1, dep
    assert text.count(delim) == 3
    decoders = generate_dynamic("ros2_pilco_msgs/msg/GPModel", text)  # what mcap-ros2-support does with it
    assert "ros2_pilco_msgs/NamedArray" in decoders


def _status(phase, costs=(), session=1, solved=False, message=""):
    return {"session": session, "phase": phase, "trial_costs": list(costs), "solved": solved, "message": message}


def test_trials_and_events_follow_the_learner_status_sequence():
    tr = derive.LearnerTrack()
    seq = [_status("random_trial"), _status("random_trial", [30.0]), _status("training_model", [30.0]),
           _status("optimising_policy", [30.0], message="policy search iteration 25: J = 12.0"),
           _status("policy_trial", [30.0], message="recorded=80 rejected=0; predicted cost 12.500"),
           _status("policy_trial", [30.0, 11.0], message="predicted cost 12.500"),
           _status("policy_trial", [30.0, 11.0], solved=True), _status("operating", [30.0, 11.0], solved=True),
           _status("variance_trial", [], session=2), _status("warm_start_trial", [20.0], session=2)]
    events = [e["event"] for i, s in enumerate(seq) for e in tr.update(float(i), s)]
    assert events == ["solved", "handover", "relearn_start", "variance_trial"]
    assert [(r["session"], r["trial"], r["kind"], r["total_cost"], r["predicted_cost"], r["solved"])
            for r in tr.trials] == [(1, 0, "random", 30.0, None, False), (1, 1, "policy", 11.0, 12.5, True),
                                    (2, 0, "warm_start", 20.0, None, False)]


def test_a_late_joiner_keeps_the_earlier_trials_of_the_session_as_unknown():
    tr = derive.LearnerTrack()
    tr.update(0.0, _status("policy_trial", [30.0, 20.0], message="predicted cost 9.0"))
    tr.update(1.0, _status("policy_trial", [30.0, 20.0, 10.0], message="predicted cost 9.0"))
    assert [r["kind"] for r in tr.trials] == ["unknown", "unknown", "policy"]
    assert tr.trials[-1]["predicted_cost"] == 9.0


def test_monitor_track_reports_rising_trigger_edges_only():
    mt = derive.MonitorTrack()
    base = {"ready": True, "sigma_hat": 0.02, "chi2": [1.0, 2.0], "chi2_lower": 0.5, "chi2_upper": 3.0}
    fired = [e for i, trig in enumerate([False, True, True, False, True])
             for e in mt.update(float(i), dict(base, triggered=trig))]
    assert [e["t"] for e in fired] == [1.0, 4.0]


def test_progress_follows_the_search_then_the_policy_trials_with_the_learners_eta():
    searching = {"phase": "optimising_policy", "search_iteration": 30, "search_max_iterations": 150,
                 "policy_trials": 1, "max_trials": 15, "best_predicted_cost": 12.5, "eta_seconds": 90.0}
    assert progress(searching) == {"fraction": 0.2, "eta_seconds": 90.0,
                                   "label": "policy trial 2 of 15: search iteration 30 of 150, predicted cost 12.500"}
    trial = {"phase": "policy_trial", "search_max_iterations": 0, "policy_trials": 3, "max_trials": 15,
             "eta_seconds": float("nan")}
    assert progress(trial) == {"fraction": 0.2, "label": "policy trial 3 of 15"}
    assert progress({"phase": "operating", "max_trials": 15, "policy_trials": 2}) == {}

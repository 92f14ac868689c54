"""Learner node over real DDS: durable recording across kill -9, busy retrain, one short session."""

from __future__ import annotations

import re
import signal

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from ros2_pilco_msgs.msg import GPModel, LearnerStatus
from ros2_pilco_msgs.msg import Policy as PolicyMsg
from ros2_pilco_msgs.srv import Retrain
from sensor_msgs.msg import JointState

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.storage.learner_store import load_trial
from ros2_pilco.core.storage.persistence import Journal, load_artifact
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, diag, start_node, write_scenario

DT_NS = conv.dt_ns(load_scenario("cartpole").dt)
JM = conv.JointMap.for_scenario(load_scenario("cartpole"))


def _recorded(msg: LearnerStatus) -> int:
    return int(re.search(r"recorded=(\d+)", msg.message).group(1))


def _journal_samples(path) -> list[dict]:
    return [r for r in Journal(path).replay() if r["type"] == "sample"]


def test_a_second_learner_on_the_same_data_dir_exits_with_one_clear_line(ros, tmp_path):
    data = tmp_path / "data"
    first = start_node(ros, "learner", params={"data_dir": str(data), "auto_start": False})
    wait_until(lambda: "no session yet" in first.output(), 60, "first learner up")
    second = start_node(ros, "learner", "learner2", params={"data_dir": str(data), "auto_start": False})
    wait_until(lambda: not second.alive(), 60, "second learner exits")
    assert second.stop() == 2, second.output()
    assert f"data_dir: {data} is in use by another writer (pid {first.proc.pid})" in second.output()
    assert "Traceback" not in second.output()
    assert first.alive() and first.stop() == 0, first.output()
    # the lock went with the first learner: a new one starts on the data
    third = start_node(ros, "learner", "learner3", params={"data_dir": str(data), "auto_start": False})
    wait_until(lambda: "no session yet" in third.output(), 60, "third learner up")
    assert third.stop() == 0, third.output()


def test_recording_survives_kill_9_and_a_torn_line(ros, tmp_path):
    data = tmp_path / "data"
    plant = start_node(ros, "plant", params={"real_time_factor": 5.0})
    published = ros.subscribe(JointState, f"{NS}/joint_states", conv.SENSOR_QOS)
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    published.wait_for(5, timeout=30)  # the probe sees the stream before the learner starts
    learner = start_node(ros, "learner", params={"data_dir": str(data), "auto_start": False,
                                                 "status_period": 0.1})
    last = status.wait_for(1, timeout=30, where=lambda m: _recorded(m) >= 40)[-1]
    learner.kill()  # kill -9 mid-recording
    acknowledged = max(_recorded(m) for m in status.snapshot())
    journal = data / "journal.jsonl"
    before = _journal_samples(journal)
    stamps = [r["stamp_ns"] for r in before]
    assert len(before) >= acknowledged >= _recorded(last), "every sample reported as recorded is on disk"
    assert np.all(np.diff(stamps) == DT_NS), "no sample missing while the learner ran"
    pub = {conv.ns_from_stamp(m.header.stamp): m for m in published.snapshot()}
    seen = [r for r in before if r["stamp_ns"] in pub]  # the probe joined a little later
    assert len(seen) >= 20
    for r in seen:  # the journal holds exactly what was published
        m = pub[r["stamp_ns"]]
        np.testing.assert_array_equal(np.asarray(r["y"]), conv.sample_from_joint_state(JM, m).state)
        assert r["u"] == list(m.effort)[:1]

    with open(journal, "ab") as f:  # a torn last line, as a crash mid-write leaves it
        f.write(b'0badc0de {"type":"sample","stamp_ns":12')
    learner = start_node(ros, "learner", "learner2", params={"data_dir": str(data), "auto_start": False,
                                                             "status_period": 0.1})
    wait_until(lambda: f"{len(before)} samples recorded, no session yet" in learner.output(), 30, "resume log")
    status.wait_for(1, timeout=30, where=lambda m: _recorded(m) >= len(before) + 30)
    assert learner.stop(signal.SIGTERM) == 0, learner.output()
    after = _journal_samples(journal)
    assert after[: len(before)] == before, "old records untouched"
    new = [r["stamp_ns"] for r in after[len(before):]]
    assert len(new) >= 30 and np.all(np.diff(new) == DT_NS) and new[0] > stamps[-1]
    # the core's warning reaches ROS logging (runtime.forward_core_logging)
    assert re.search(r"\[WARN\] \[[\d.]+\] \[ros2_pilco\]: \[ros2_pilco\.core\.storage\.persistence\] .* torn",
                     learner.output()), learner.output()[-3000:]
    assert plant.stop() == 0, plant.output()


def test_busy_retrain_short_session_and_resume_in_operation(ros, tmp_path):
    scn = write_scenario(tmp_path, name="short", horizon=10, **{"learning.max_trials": 1, "apilco.keep_data": False})
    data = tmp_path / "data"
    common = {"scenario": str(scn)}
    learner_params = {**common, "data_dir": str(data), "auto_start": False, "max_trials": 0,
                      "service_timeout": 20.0, "status_period": 0.1, "variance_trial_duration": 1.0}
    learner = start_node(ros, "learner", params=learner_params)
    ctrl = start_node(ros, "controller", params={**common, "diagnostics_period": 0.2})
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    ros.wait_for_service(f"{NS}/learner/retrain")
    first = ros.call(Retrain, f"{NS}/learner/retrain", Retrain.Request(sigma_pi=0.02, reason="test"))
    assert first.accepted and first.session == 1, first.message
    # no plant yet: the session waits for plant/reset, so a second request finds it busy
    second = ros.call(Retrain, f"{NS}/learner/retrain", Retrain.Request(reason="again"))
    assert not second.accepted and second.message.startswith("busy: session 1 "), second.message

    plant = start_node(ros, "plant", params={**common, "mode": "lockstep", "command_timeout": 2.0})
    done = status.wait_for(1, timeout=60, where=lambda m: m.phase == "operating")[-1]
    assert done.session == 1 and done.trial == 1 and done.data_points == 10 and len(done.trial_costs) == 1
    assert abs(done.sigma_pi - 0.02) < 1e-12
    trials = [r for r in Journal(data / "journal.jsonl").replay() if r["type"] == "trial"]
    assert [(r["session"], r["trial"], r["kind"], r["steps"], r["solved"]) for r in trials] == \
        [(1, 0, "random", 10, False)] and np.isfinite(trials[0]["cost"])
    obs, act, meta = load_trial(data / "trials" / "s001_t000_random.npz")
    assert obs.shape == (11, 4) and act.shape == (10, 1) and meta["kind"] == "random"
    assert np.all(np.abs(act) <= load_scenario(scn).controller.u_max) and np.std(act) > 1.0
    # the trial is exactly what was journalled: the reset sample and the next 10 samples
    samples = _journal_samples(data / "journal.jsonl")
    start = next(i for i, r in enumerate(samples) if r["u"] == [] and np.allclose(r["y"], obs[0]))
    np.testing.assert_array_equal([r["y"] for r in samples[start:start + 11]], obs)
    np.testing.assert_array_equal([r["u"] for r in samples[start + 1:start + 11]], act)
    # hand-over: the controller runs the session's policy
    wait_until(lambda: [d for d in diag(diags, f"{NS}/controller") if d["mode"] == "policy"
                        and d["policy_session"] == "1"], 20, "controller in policy mode")

    # an A-PILCO relearn: variance trial (zero input), then a warm-start trial with the old policy
    req = Retrain.Request(sigma_pi=0.03, warm_start_trials=1, variance_trial=True, reason="noise changed")
    assert ros.call(Retrain, f"{NS}/learner/retrain", req).accepted
    done2 = status.wait_for(1, timeout=60, where=lambda m: m.phase == "operating" and m.session == 2)[-1]
    assert done2.trial == 2 and done2.data_points == 10 and abs(done2.sigma_pi - 0.03) < 1e-12
    v_obs, v_act, v_meta = load_trial(data / "trials" / "s002_t000_variance.npz")
    assert v_obs.shape == (31, 4) and np.all(v_act == 0.0)  # 1 s of zero input, but at least apilco.window = 30 steps
    w_obs, w_act, _ = load_trial(data / "trials" / "s002_t001_warm_start.npz")
    old = Policy.from_arrays(*load_artifact(data / "policies" / "s002_start.npz", "policy"))
    np.testing.assert_allclose(w_act, old.action(w_obs[:-1]), rtol=1e-9, atol=1e-9)
    variance = next(r for r in Journal(data / "journal.jsonl").replay() if r["type"] == "trial"
                    and r["session"] == 2 and r["kind"] == "variance")
    assert "sigma_estimate" not in variance  # no model yet: no estimate, sigma_pi stays the requested 0.03
    assert learner.stop() == 0, learner.output()

    # restart on the same directory: the finished session goes straight to operation
    policies = ros.subscribe(PolicyMsg, f"{NS}/policy", conv.LATCHED_QOS)
    learner = start_node(ros, "learner", "learner2", params=learner_params)
    wait_until(lambda: "session 2 (finished) with 2 trials" in learner.output(), 30, "resume log")
    again = status.wait_for(1, timeout=30, where=lambda m: m.phase == "operating" and
                            _recorded(m) > _recorded(done2))[-1]
    assert again.session == 2 and again.trial_costs == done2.trial_costs and again.data_points == 10
    policies.wait_for(1, timeout=20, where=lambda m: m.session == 2)
    for p in (learner, plant, ctrl):
        assert p.stop() == 0, p.output()


def test_with_keep_data_a_relearning_model_also_learns_from_the_earlier_sessions(ros, tmp_path):
    scn = write_scenario(tmp_path, name="keep", horizon=10, **{"learning.max_trials": 1, "apilco.keep_data": True,
                                                               "learning.policy_iters": 3, "learning.gp_restarts": 0})
    data = tmp_path / "data"
    common = {"scenario": str(scn)}
    learner = start_node(ros, "learner", params={**common, "data_dir": str(data), "auto_start": False,
                                                 "max_trials": 1, "status_period": 0.1})
    plant = start_node(ros, "plant", params={**common, "mode": "lockstep", "command_timeout": 2.0})
    ctrl = start_node(ros, "controller", params=common)
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    ros.wait_for_service(f"{NS}/learner/retrain")
    assert ros.call(Retrain, f"{NS}/learner/retrain", Retrain.Request(sigma_pi=0.01, reason="first")).accepted
    status.wait_for(1, timeout=240, where=lambda m: m.phase == "operating" and m.session == 1)
    req = Retrain.Request(sigma_pi=0.03, warm_start_trials=1, reason="noise changed")
    assert ros.call(Retrain, f"{NS}/learner/retrain", req).accepted
    second = status.wait_for(1, timeout=240, where=lambda m: m.phase == "operating" and m.session == 2)[-1]
    # session 1's random and policy trials (10 points each), then this session's warm-start,
    # policy and any confirmation trials (10 each); with keep_data off the first 20 would be missing
    assert len(second.trial_costs) >= 2 and second.data_points == 20 + 10 * len(second.trial_costs), second
    out = learner.output()
    # still a relearning session: its new policy is judged against the old one's warm-start cost
    cost = second.trial_costs[0]
    assert re.search(rf"session 2 trial \d+: the new policy .* the old one \(.*old policy {cost:.3f} under this noise",
                     out), out[-3000:]
    for p in (learner, plant, ctrl):
        assert p.stop() == 0, p.output()


def test_a_variance_trial_at_unchanged_noise_is_a_false_alarm_and_a_real_change_relearns(ros, tmp_path):
    """A retrain whose variance trial finds the policy's own sigma_pi ends without relearning
    (the chi-square rule fired on model error); after a real noise step the same request relearns."""
    from tests.ros.node_helpers import second_order_scenario, set_params

    scn = second_order_scenario(tmp_path, **{"learning.policy_iters": 20, "learning.gp_restarts": 0})
    data = tmp_path / "data"
    common = {"scenario": str(scn)}
    learner = start_node(ros, "learner", params={**common, "data_dir": str(data), "max_trials": 1,
                                                 "status_period": 0.1, "variance_trial_duration": 20.0,
                                                 "service_timeout": 30.0})
    ctrl = start_node(ros, "controller", params=common)
    # unpaced lockstep: the plant's flow control keeps it from outrunning the recording
    start_node(ros, "plant", params={**common, "mode": "lockstep", "command_timeout": 2.0})
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    first = status.wait_for(1, timeout=240, where=lambda m: m.phase == "operating" and m.session == 1)[-1]
    assert first.trial == 2 and abs(first.sigma_pi - 0.01) < 1e-12  # 1 random + 1 policy trial
    # the core's INFO log of the GP training comes out through the node's logger
    assert re.search(r"\[INFO\] \[[\d.]+\] \[pilco\.learner\]: \[ros2_pilco\.core\.gp\.training\] trained 2 GPs",
                     learner.output()), learner.output()[-3000:]

    models = ros.subscribe(GPModel, f"{NS}/model", conv.LATCHED_QOS)
    # the monitor's chi-square rule fired (its sigma_hat 0.03), but the noise is still sigma = 0.01
    req = Retrain.Request(sigma_pi=0.03, warm_start_trials=1, variance_trial=True, reason="model error")
    assert ros.call(Retrain, f"{NS}/learner/retrain", req).accepted
    second = status.wait_for(1, timeout=120, where=lambda m: m.phase == "operating" and m.session == 2)[-1]
    assert second.trial == 1 and abs(second.sigma_pi - 0.01) < 1e-12, second  # only the variance trial
    ends = [r for r in Journal(data / "journal.jsonl").replay() if r["type"] == "session_end"]
    assert ends[-1]["session"] == 2 and ends[-1]["reason"] == "false alarm"
    assert not (data / "trials" / "s002_t001_warm_start.npz").exists()
    # the model goes out again with the residual level the monitor saw (0.03) as its reference
    republished = models.wait_for(1, timeout=20, where=lambda m: m.session == 2)[-1]
    assert abs(republished.sigma_pi - 0.03) < 1e-12 and (data / "models" / "s002_false_alarm.npz").exists()

    # a real change: the plant's sigma steps to 0.04, and the same request relearns, its policy
    # search cut short by a wall-time budget set at run time (spent before the optimiser's first step)
    assert all(r.successful for r in set_params(ros, "plant", **{"noise.std": 0.04}))
    assert all(r.successful for r in set_params(ros, "learner", policy_search_seconds=1e-9))
    assert ros.call(Retrain, f"{NS}/learner/retrain", req).accepted
    status.wait_for(1, timeout=120, where=lambda m: m.session == 3 and m.phase == "warm_start_trial")
    third = status.wait_for(1, timeout=240, where=lambda m: m.phase == "operating" and m.session == 3)[-1]
    assert abs(third.sigma_pi - 0.04) < 0.15 * 0.04, third.sigma_pi
    searches = re.findall(r"policy search: (\d+) iterations, (\d+) evaluations(?: in (\d+) searches)?, [\d.]+ s, "
                          r"predicted cost [\d.]+ -> [\d.]+ \((.*)\)", learner.output())
    assert len(searches) == 2, searches  # session 1, then session 3
    assert int(searches[0][0]) >= 1 and "budget" not in searches[0][3]
    # every search of the relearning step (fresh starts too) spent its budget at its first evaluation
    iterations, evaluations, many, message = searches[1]
    assert (iterations, message) == ("0", "wall-time budget of 1e-09 s spent"), searches
    assert int(evaluations) == int(many or 1), searches
    assert learner.stop() == 0 and ctrl.stop() == 0


def test_an_unpaced_lockstep_plant_never_outruns_the_recording(ros, tmp_path):
    """Lockstep with no rate limit: the plant steps only as fast as the learner records
    (``learner/recorded`` acknowledgements), so the journal has no gap while the learner
    trains, runs its trials and then keeps recording in operation."""
    from tests.ros.node_helpers import second_order_scenario

    scn = second_order_scenario(tmp_path, **{"learning.policy_iters": 20, "learning.gp_restarts": 0})
    data = tmp_path / "data"
    common = {"scenario": str(scn)}
    learner = start_node(ros, "learner", params={**common, "data_dir": str(data), "max_trials": 2,
                                                 "status_period": 0.1})
    ctrl = start_node(ros, "controller", params=common)
    plant = start_node(ros, "plant", params={**common, "mode": "lockstep", "command_timeout": 2.0})
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    done = status.wait_for(1, timeout=240, where=lambda m: m.phase == "operating" and m.session == 1)[-1]
    assert done.trial >= 2, done  # the random trial and at least one policy trial were recorded
    status.wait_for(1, timeout=60, where=lambda m: _recorded(m) >= _recorded(done) + 2000)
    assert learner.stop() == 0, learner.output()
    stamps = np.array([r["stamp_ns"] for r in _journal_samples(data / "journal.jsonl")])
    gaps = np.flatnonzero(np.diff(stamps) != DT_NS)
    assert gaps.size == 0, f"{gaps.size} gaps in {stamps.size} samples, first at {stamps[gaps[:5]]}"
    assert "failed:" not in learner.output(), learner.output()[-3000:]
    for p in (plant, ctrl):
        assert p.stop() == 0, p.output()

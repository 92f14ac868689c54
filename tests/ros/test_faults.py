"""Faults over real DDS: kill -9 of the learner during policy optimisation, plant and
controller crashes; the rest of the system survives and learning resumes without data loss."""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from ros2_pilco_msgs.msg import LearnerStatus
from std_msgs.msg import Float64MultiArray

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.storage.persistence import Journal
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, diag, start_node, write_scenario


def _samples(path) -> list[dict]:
    return [r for r in Journal(path).replay() if r["type"] == "sample"]


def test_learner_kill_9_mid_optimisation_then_plant_and_controller_crashes(ros, tmp_path):
    scn = write_scenario(tmp_path, name="faults", horizon=10,
                         **{"learning.max_trials": 4, "learning.policy_iters": 60,
                            "controller.type": "rbf", "controller.num_basis": 4})
    dt_ns = conv.dt_ns(load_scenario(scn).dt)
    data = tmp_path / "data"
    common = {"scenario": str(scn)}
    learner_params = {**common, "data_dir": str(data), "status_period": 0.1, "stop_when_solved": False,
                      "service_timeout": 30.0}
    # paced, so the free-running plant does not starve the learner (as `ros2-pilco launch --lockstep`)
    plant_params = {**common, "mode": "lockstep", "command_timeout": 2.0, "lockstep_max_rate": 100.0}
    plant = start_node(ros, "plant", params=plant_params)
    ctrl = start_node(ros, "controller", params={**common, "diagnostics_period": 0.2})
    learner = start_node(ros, "learner", params=learner_params)
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    commands = ros.subscribe(Float64MultiArray, f"{NS}/effort_command", conv.SENSOR_QOS)

    # 1. kill -9 while the second policy is being optimised (the first one is in use)
    status.wait_for(1, timeout=180, where=lambda m: m.phase == "optimising_policy" and m.trial >= 2)
    in_use = wait_until(lambda: [d for d in diag(diags, f"{NS}/controller") if d["mode"] == "policy"], 20,
                        "controller in policy mode")[-1]
    learner.kill()
    n_before = len(_samples(data / "journal.jsonl"))
    k0 = len(commands)
    steps0 = int(diag(diags, f"{NS}/controller")[-1]["steps"])
    commands.wait_for(k0 + 50, timeout=30)  # the controller keeps commanding ...
    last = wait_until(lambda: [d for d in diag(diags, f"{NS}/controller") if int(d["steps"]) >= steps0 + 50],
                      20, "controller diagnostics after the kill")[-1]
    assert last["mode"] == "policy" and last["policy_session"] == in_use["policy_session"] \
        and last["policy_trial"] == in_use["policy_trial"], "... with the last good policy"
    assert last["rejected_states"] == "0"

    # 2. restart on the same data directory: nothing recorded is lost, learning resumes
    learner = start_node(ros, "learner", "learner2", params=learner_params)
    wait_until(lambda: f"data: {n_before} samples, session 1 (unfinished)" in learner.output(), 30,
               "resume with every sample")
    status.wait_for(1, timeout=240, where=lambda m: m.phase == "optimising_policy" and m.trial >= 3)
    samples = _samples(data / "journal.jsonl")
    assert len(samples) > n_before
    # Ctrl-C in the middle of the policy search: the learner stops promptly and cleanly
    t0 = time.monotonic()
    assert learner.stop() == 0, learner.output()[-2000:]
    assert time.monotonic() - t0 < 30
    n_mid = len(_samples(data / "journal.jsonl"))
    learner = start_node(ros, "learner", "learner3", params=learner_params)
    wait_until(lambda: f"data: {n_mid} samples, session 1 (unfinished)" in learner.output(), 30,
               "resume after Ctrl-C with every sample")

    # 3. the plant crashes and is restarted; controller and learner survive and learning goes on
    plant.kill()
    assert ctrl.alive() and learner.alive()
    plant = start_node(ros, "plant", "plant2", params=plant_params)
    # 4. the controller crashes too and comes back
    ctrl.kill()
    assert plant.alive() and learner.alive()
    ctrl = start_node(ros, "controller", "controller2", params={**common, "diagnostics_period": 0.2})
    done = status.wait_for(1, timeout=300, where=lambda m: m.phase == "operating")[-1]
    assert done.trial == 5 and len(done.trial_costs) == 5, done  # 1 random + 4 policy trials
    trials = sorted((data / "trials").glob("s001_t*.npz"))
    assert len(trials) == 5
    stamps = [r["stamp_ns"] for r in _samples(data / "journal.jsonl")]
    assert len(stamps) > n_before and all(s % dt_ns == 0 for s in stamps)
    for p in (learner, ctrl, plant):
        assert p.alive(), p.output()[-2000:]
        assert p.stop() == 0, p.output()[-2000:]

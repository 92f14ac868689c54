"""Monitor node over real DDS: chi-square tracking on a known model and the relearn trigger.

Plant (linear second-order system, lockstep) + controller (random input) + monitor, with a
GP model of the plant published by the test, and a fake learner hosted by the test's probe
node: a ``learner/relearn`` action server and a ``learner/status`` publisher.
"""

from __future__ import annotations

import threading

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionServer
from ros2_pilco_msgs.action import Relearn
from ros2_pilco_msgs.msg import GPModel, LearnerStatus, TrackerStatus

from ros2_pilco.core.apilco.tracker import chi2_bounds
from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import (
    NS,
    diag,
    model_msg_for,
    second_order_gp,
    second_order_scenario,
    set_params,
    start_node,
)

N = 30
SIGMA = 0.01


def test_chi2_tracks_known_noise_and_a_sigma_step_triggers_retrain(ros, tmp_path):
    scn = second_order_scenario(tmp_path)
    calls: list[Relearn.Goal] = []
    lock = threading.Lock()

    def fake_relearn(handle) -> Relearn.Result:
        with lock:
            calls.append(handle.request)
        handle.succeed()
        return Relearn.Result(session=2, outcome="solved", handed_over=True)

    ActionServer(ros.node, Relearn, f"{NS}/learner/relearn", fake_relearn)
    learner_status = ros.node.create_publisher(LearnerStatus, f"{NS}/learner/status", conv.STATUS_QOS)
    latched = ros.node.create_publisher(GPModel, f"{NS}/model", conv.LATCHED_QOS)
    latched.publish(model_msg_for(second_order_gp(), 2, 1, sigma_pi=SIGMA))
    status = ros.subscribe(TrackerStatus, f"{NS}/monitor/status", conv.STATUS_QOS)
    diags = ros.subscribe(DiagnosticArray, "/diagnostics", conv.STATUS_QOS)
    common = {"scenario": str(scn)}
    monitor = start_node(ros, "monitor", params={**common, "window": N, "confidence": 0.99,
                                                 "retrain.enabled": False, "retrain.cooldown": 600.0})
    ros.wait_for_node("monitor")
    wait_until(lambda: "model received: session 1 trial 0" in monitor.output(), 20, "model at the monitor")
    ctrl = start_node(ros, "controller", params={**common, "mode": "random"})
    plant = start_node(ros, "plant", params={**common, "mode": "lockstep", "command_timeout": 1.0,
                                             "noise.std": SIGMA})

    # phase 1: sigma = sigma_pi, chi2 ~ N - 1 per state and sigma_hat ~ sigma (Eqs. 7-4, 7-5)
    ready = status.wait_for(1500, timeout=120, where=lambda m: m.ready)
    chi2 = np.array([m.chi2 for m in ready])
    lo, hi = chi2_bounds(N - 1, 0.99)
    assert ready[0].chi2_lower == lo and ready[0].chi2_upper == hi
    # 1500 overlapping windows ~ 50 independent ones per state; sd of chi2_29 is 7.6, inflated
    # ~1.5x because successive normalised residuals are correlated: the bounds are ~3.5 SE
    assert np.all(np.abs(chi2.mean(axis=0) / (N - 1) - 1) < 0.25), chi2.mean(axis=0)
    sigma_hat = np.array([m.sigma_hat for m in ready])
    assert abs(np.sqrt(np.mean(sigma_hat**2)) / SIGMA - 1) < 0.1, np.mean(sigma_hat)
    times = np.array([m.update_time_ms for m in ready])
    assert np.median(times) < 20.0
    print(f"monitor update time: median {np.median(times):.3f} ms, p99 {np.percentile(times, 99):.3f} ms")

    # phase 2: the noise quadruples -> all decision states above the upper bound -> retrain call.
    # The rule also fires when every decision state is below the lower bound, which at constant
    # noise happens by chance (rarely: once in a 1,500-sample phase 1 in CI); so the noise steps
    # first and retrain is enabled only once the windows hold the new noise.
    n_step = len(status)
    assert set_params(ros, "plant", noise__std=4 * SIGMA)[0].successful
    status.wait_for(n_step + 2 * N, timeout=30)
    assert set_params(ros, "monitor", **{"retrain.enabled": True})[0].successful
    # warming up: while the learner reports no policy in operation, the monitor sends no goal
    learner_status.publish(LearnerStatus(phase="optimising_policy"))
    wait_until(lambda: [v for v in diag(diags, f"{NS}/monitor") if v["last_relearn_answer"].startswith(
        "warming up: the learner is optimising_policy")], 20, "warming up on the monitor's diagnostics")
    assert not calls
    learner_status.publish(LearnerStatus(phase="operating"))
    wait_until(lambda: len(calls) >= 1, 30, "relearn goal")
    req = calls[0]
    assert req.reason.startswith("A-PILCO: chi2 above")
    # one 30-sample window (2 states, lag-1 correlated residuals): sd of sigma_hat ~ 12 %
    assert abs(req.sigma_pi / (4 * SIGMA) - 1) < 0.45, req.sigma_pi
    assert req.warm_start_trials == load_scenario(scn).apilco.warm_start_trials == 2 and not req.variance_trial
    trig = [m for m in status.snapshot()[n_step:] if m.triggered][0]  # the first trigger after the step
    assert trig.chi2[0] > hi and trig.chi2[1] > hi and all(trig.decision_states)
    wait_until(lambda: [v for v in diag(diags, f"{NS}/monitor") if v["last_relearn_answer"] == "session 2: solved"],
               20, "the goal's result on the monitor's diagnostics")
    # cooldown: the rule keeps firing but no second call; the tracked sigma follows the new noise
    n = len(status)
    post = status.wait_for(n + 1500, timeout=120)[n:]
    assert len(calls) == 1 and all(m.triggered for m in post[-50:])
    assert abs(np.sqrt(np.mean([m.sigma_hat**2 for m in post])) / (4 * SIGMA) - 1) < 0.1
    d = wait_until(lambda: [v for v in diag(diags, f"{NS}/monitor") if int(v["triggers"]) > 0], 10,
                   "monitor diagnostics")[-1]
    assert d["retrain_calls"] == "1" and d["model_ready"] == "True" and d["jax_loaded"] == "False"
    # a malformed model is rejected; the monitor keeps tracking with the good one
    bad = model_msg_for(second_order_gp(), 2, 1, sigma_pi=SIGMA, session=9)
    bad.arrays[1].data = bad.arrays[1].data[:-1]
    latched.publish(bad)
    wait_until(lambda: "model session 9 trial 0 rejected" in monitor.output(), 10, "model rejection")
    n = len(status)
    assert all(m.model_ready for m in status.wait_for(n + 20, timeout=20)[n:])
    for p in (plant, ctrl, monitor):
        assert p.stop() == 0, p.output()

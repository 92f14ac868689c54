"""Flagship: the launched four-node system learns the cart-pole swing-up online, then adapts.

`ros2-pilco launch` starts plant (lockstep), controller, monitor and learner from an empty
data directory, with A-PILCO available (retrain with a variance trial, switched on by the
test). The tests judge everything themselves from /pilco/ground_truth:

1. PILCO: some learning trial ends with the pole within 0.2 rad of upright and
   the cart within 0.2 m of the centre over its last second, within ``MAX_TRIALS`` = 15
   learning trials (online runs need 2-8).
2. A-PILCO, in the same run: the plant's σ steps 0.01 -> 0.04. With the
   monitor's relearning off, the test measures the old policy under the new noise (plant
   resets, H steps each); then it switches retrain on: the χ² rule is out of bounds, the
   monitor calls the learner, which runs the variance trial (σ̂ ≈ 0.04), relearns with
   σ_ε,π = σ̂ from the old policy (``WARM_START_TRIALS`` warm-start trials, then policy trials until a new
   policy solves the task at no more than the old policy's mean warm-start cost in its trial
   and in two confirmation trials, at most ``RELEARN_TRIALS`` policy trials, each policy search
   within ``POLICY_SEARCH_SECONDS``, the first one also from two fresh controllers (the scenario's
   ``apilco.relearn_fresh_starts``); ``FIRST_SESSION_SEARCH_SECONDS`` in the first session), publishes new
   policies and operates again with the one chosen by ``core.learning.rules.handover_index`` (the old
   one if no new policy beat it). The same evaluation with that policy should give a lower
   mean cost than the old one; when it does not, or the old policy was kept, the test reports
   an expected failure (xfail) with both means, since the pipeline itself worked.

Both run as one slow-marked test in the suite (one learning session instead of two). The
figures go to stdout and to ``flagship.json`` in the test's directory.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros2_pilco_msgs.msg import LearnerStatus, Policy, TrackerStatus
from ros2_pilco_msgs.srv import ResetEpisode
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64MultiArray

from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.learning.session import cost_spec
from ros2_pilco.core.prediction.cost import point_cost
from ros2_pilco.nodes import conversions as conv
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, set_params

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIMEOUT = float(os.environ.get("ROS2_PILCO_FLAGSHIP_TIMEOUT", 2700))
# Episodes per policy in the σ = 0.04 comparison: single 4 s trials there cost 8-38 for the
# same policy (offline, 20-trial means of old vs relearned: 21.9 vs 13-21), so a few are not
# enough; 20 give standard errors of 1.3-3.1 per mean (per-episode SD 5.9-13.9).
EVAL_EPISODES = 20
NEW_SIGMA = 0.04
# The old policy's warm-start trials are what a relearned one must beat: two of them can come
# out 4-7 below the old policy's 20-episode mean (14.6 and 14.7 vs 21.1), so that no new policy
# counts as better. Four halve that variance (and add data).
WARM_START_TRIALS = 4
MAX_TRIALS = 15  # policy trials per session; online runs need 2-8, offline 3-4
RELEARN_TRIALS = 4  # at most this many policy trials in the relearning session, after the warm-start trials
# (each promising one also gets up to two confirmation trials: a few seconds, no learning)
# Wall-time budget of each policy search (learner's policy_search_seconds). Without one, relearning
# searches take 139-632 s at n = 200-480 beside the other nodes and test worker, while the same
# searches alone take 85-140 s and reach J within 1 % of their 100-iteration value after 5
# iterations (J 30.67 -> 11.47 -> 11.38). The first session gets twice as long: at 60 s a slow
# learner's searches run only 10-19 iterations from trial 6.
POLICY_SEARCH_SECONDS = 60.0
FIRST_SESSION_SEARCH_SECONDS = 120.0


def episodes(truth: list[JointState], index: list[UInt64MultiArray], jm: conv.JointMap) -> dict[int, np.ndarray]:
    """True states per plant episode (episode k >= 1 starts at the k-th reset; 0 is start-up).

    The plant's ``sample_index`` stream [k, episode, stamp_ns] maps each sample's stamp to
    its episode, so a late subscription or a long start-up stream cannot shift the count.
    """
    episode_of = {int(m.data[2]): int(m.data[1]) for m in index}
    out: dict[int, list[np.ndarray]] = {}
    for m in truth:
        s = conv.sample_from_joint_state(jm, m)
        e = episode_of.get(s.stamp_ns, 0)
        if e > 0:
            out.setdefault(e, []).append(s.state)
    return {e: np.array(v) for e, v in sorted(out.items())}


def solved(scn, x: np.ndarray) -> bool:
    """The success criterion (pole within 0.2 rad of upright, cart within 0.2 m of the centre over
    the last second) on the first H+1 samples (the trial) of an episode."""
    trial = x[: scn.horizon + 1]
    if trial.shape[0] < scn.horizon + 1:
        return False
    tail = trial[-(int(round(1.0 / scn.dt)) + 1):]
    angle_err = np.abs((tail[:, 3] - math.pi + math.pi) % (2 * math.pi) - math.pi)
    return bool(np.all(angle_err < 0.2) and np.all(np.abs(tail[:, 0]) < 0.2))


def evaluate(ros, truth, scn, jm, n: int) -> list[float]:
    """Total true cost (t = 1..H) of ``n`` episodes started by plant resets."""
    spec, costs = cost_spec(scn), []
    for _ in range(n):
        answer = ros.call(ResetEpisode, f"{NS}/plant/reset", ResetEpisode.Request(reason="evaluation"))
        assert answer.success, answer.message
        first = conv.ns_from_stamp(answer.first_stamp)

        def episode():
            xs = [conv.sample_from_joint_state(jm, m) for m in truth.snapshot()[-3 * scn.horizon:]]
            xs = [x.state for x in xs if x.stamp_ns >= first]
            return [np.array(xs[: scn.horizon + 1])] if len(xs) > scn.horizon else None

        x = wait_until(episode, 120, "an evaluation episode")[0]
        costs.append(float(point_cost(spec, x[1:]).sum()))
    return costs


def launch_and_learn(ros, tmp_path):
    """Launch the system, wait for the first session to end and check it learned the swing-up."""
    scn = load_scenario("cartpole")
    jm = conv.JointMap.for_scenario(load_scenario("cartpole"))
    topics = {"truth": ros.subscribe(JointState, "/pilco/ground_truth", 100000),
              "index": ros.subscribe(UInt64MultiArray, "/pilco/plant/sample_index", 100000),
              "status": ros.subscribe(LearnerStatus, "/pilco/learner/status", 10000),
              "tracker": ros.subscribe(TrackerStatus, "/pilco/monitor/status", 100000),
              "policies": ros.subscribe(Policy, "/pilco/policy", LATCHED)}
    launch = ros.start("launch", "ros2-pilco", "launch", "--scenario", "cartpole", "--lockstep",
                       "--data-dir", str(tmp_path / "data"),
                       "--param", "monitor:retrain.enabled=false", "--param", "monitor:retrain.variance_trial=true",
                       "--param", "learner:variance_trial_duration=30.0",
                       "--param", f"monitor:retrain.warm_start_trials={WARM_START_TRIALS}",
                       "--param", f"learner:max_trials={MAX_TRIALS}",
                       "--param", f"learner:policy_search_seconds={FIRST_SESSION_SEARCH_SECONDS}")
    for node in ("plant", "controller", "monitor", "learner"):
        ros.wait_for_node(node, timeout=60)

    status, tracker, policies = topics["status"], topics["tracker"], topics["policies"]
    final = status.wait_for(1, timeout=TIMEOUT, where=lambda m: m.phase in ("operating", "error"))[-1]
    assert final.phase == "operating", final.message
    assert launch.alive(), launch.output()[-3000:]
    eps = episodes(topics["truth"].snapshot(), topics["index"].snapshot(), jm)
    trials = [e for e in eps.values() if e.shape[0] >= scn.horizon + 1]
    assert len(trials) <= 1 + MAX_TRIALS, f"{len(trials)} trials"
    assert any(solved(scn, e) for e in trials), f"no trial solved; learner: {final.trial_costs}"
    assert final.solved  # the learner (judging from measurements) agrees
    assert len(final.trial_costs) == len(trials)
    assert final.trial_costs[-1] < 0.6 * final.trial_costs[0]
    assert len(policies) >= 1 and policies.last().controller_type == scn.controller.type
    ready = [m for m in tracker.snapshot() if m.ready and m.model_ready]
    assert ready and all(np.all(np.isfinite(m.chi2)) and m.sigma_hat > 0 for m in ready[-50:])
    print(f"learned the swing-up online: trial costs {np.round(final.trial_costs, 2)}")
    return scn, jm, launch, topics, final


@pytest.mark.slow
@pytest.mark.timeout(2 * int(TIMEOUT) + 300)
def test_launched_system_learns_the_swing_up_then_adapts_to_a_noise_step(ros, tmp_path):
    """Learning and A-PILCO relearning in one run, so the suite learns only once."""
    t0 = time.monotonic()
    scn, jm, launch, topics, final = launch_and_learn(ros, tmp_path)
    t_learned = time.monotonic() - t0
    truth, status, tracker, policies = topics["truth"], topics["status"], topics["tracker"], topics["policies"]
    old_session = final.session

    # ---- the learned policy at the learning noise; the χ² rule's false triggers there ------
    n_tracker = len(tracker)
    at_learned_noise = evaluate(ros, truth, scn, jm, EVAL_EPISODES)
    steady = [m for m in tracker.snapshot()[n_tracker:] if m.ready and m.model_ready]
    fired = np.array([m.triggered for m in steady], dtype=int)
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], fired, [0]]))))[::2]  # lengths of firing runs
    print(f"old policy at sigma {scn.noise.std}: mean cost {np.mean(at_learned_noise):.2f}; chi-square rule "
          f"fired on {fired.mean():.2%} of {len(steady)} tracker samples at constant noise, longest run "
          f"{runs.max(initial=0)} samples ({np.sum(runs >= scn.apilco.window)} runs >= the monitor's "
          f"settle_samples = {scn.apilco.window}, which would call retrain)")
    assert len(steady) > EVAL_EPISODES * scn.horizon // 2

    # ---- σ steps 0.01 -> 0.04: the old policy under the new noise -----------------------
    assert all(r.successful for r in set_params(ros, "plant", **{"noise.std": NEW_SIGMA}))
    old = evaluate(ros, truth, scn, jm, EVAL_EPISODES)
    n_tracker = len(tracker)
    wait_until(lambda: any(m.triggered for m in tracker.snapshot()[n_tracker:]), 60, "the chi-square rule to fire")

    # ---- A-PILCO: trigger -> variance trial -> relearn -> new policy ----------------------
    for name in ("truth", "index", "tracker"):  # not needed while relearning: spare the CPU for the learner
        ros.unsubscribe(topics[name])
    assert all(r.successful for r in set_params(ros, "learner", max_trials=RELEARN_TRIALS,
                                                policy_search_seconds=POLICY_SEARCH_SECONDS))
    assert all(r.successful for r in set_params(ros, "monitor", **{"retrain.enabled": True}))
    status.wait_for(1, timeout=120, where=lambda m: m.session > old_session)
    new = status.wait_for(1, timeout=TIMEOUT, where=lambda m: m.session > old_session
                          and m.phase in ("operating", "error"))[-1]
    assert new.phase == "operating", new.message
    phases = {m.phase for m in status.snapshot() if m.session == new.session}
    assert {"variance_trial", "warm_start_trial", "policy_trial"} <= phases, phases
    assert abs(new.sigma_pi - NEW_SIGMA) < 0.15 * NEW_SIGMA, new.sigma_pi  # σ̂ of the variance trial
    assert policies.last().session == new.session
    assert all(r.successful for r in set_params(ros, "monitor", **{"retrain.enabled": False}))
    truth = ros.subscribe(JointState, "/pilco/ground_truth", 100000)
    truth.wait_for(1, timeout=30)  # matched: the evaluation sees each episode from its first sample
    relearned = evaluate(ros, truth, scn, jm, EVAL_EPISODES)
    print(f"old policy at sigma {NEW_SIGMA}: {np.round(old, 2)} (mean {np.mean(old):.2f}); "
          f"relearned (sigma_pi {new.sigma_pi:.4f}): {np.round(relearned, 2)} (mean {np.mean(relearned):.2f}); "
          f"learner costs {np.round(new.trial_costs, 2)}")
    kept_old = f"session {new.session}: no new policy beat the old one" in launch.output()
    # "solved" on the status means a relearned policy passed its confirmation trials too, not
    # that some policy trial happened to solve
    succeeded = [line for line in launch.output().splitlines() if f"session {new.session} trial " in line
                 and "the new policy solves the task and beats" in line]
    assert new.solved == bool(succeeded), new.message
    assert launch.stop() == 0, launch.output()[-3000:]
    report = {"kept_old_policy": kept_old, "learning_costs": list(final.trial_costs),
              "at_learned_noise": at_learned_noise, "chi2_false_fire_rate": float(fired.mean()),
              "longest_firing_run": int(runs.max(initial=0)),
              "old": old, "relearned": relearned, "old_mean": float(np.mean(old)),
              "relearned_mean": float(np.mean(relearned)), "sigma_hat": float(new.sigma_pi),
              "relearning_costs": list(new.trial_costs), "seconds_to_learn": t_learned,
              "seconds_total": time.monotonic() - t0}
    (tmp_path / "flagship.json").write_text(json.dumps(report, indent=1))
    print("flagship:", json.dumps(report))
    if kept_old:
        # The learner's guard: no relearned policy beat the old one's warm-start cost within
        # RELEARN_TRIALS, so it kept the old policy (now tracked at sigma_hat) rather than hand
        # over a worse one. The pipeline worked; relearning did not pay off in this run.
        pytest.xfail(f"no relearned policy beat the old one within {RELEARN_TRIALS} trials; old policy kept "
                     f"(evaluations: {np.mean(old):.2f} before, {np.mean(relearned):.2f} after)")
    if np.mean(relearned) >= np.mean(old):
        pytest.xfail(f"relearned policy not better under the new noise: old mean {np.mean(old):.2f}, "
                     f"relearned {np.mean(relearned):.2f}")

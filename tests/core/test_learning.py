"""End-to-end offline learning (Algorithm 3.1) on the second-order system, and the CLI contract."""

import json
import re

import numpy as np
import pytest

from ros2_pilco.cli import main as cli_main
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.storage.persistence import load_artifact, load_dataset


@pytest.mark.slow
def test_second_order_system_reaches_its_target_via_the_cli(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli_main(["learn", "--scenario", "second_order", "--seed", "3", "--trials", "3", "--out", str(out),
                     "--set", "learning.policy_iters=40"])
    assert code == 0
    printed = capsys.readouterr().out
    # one progress line per trial
    assert len(re.findall(r"\[policy\s*\]", printed)) == 3 and re.search(r"\[random\s*\]", printed)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solved"] and summary["first_solved_trial"] is not None
    assert {"ros2_pilco", "python", "numpy", "scipy", "jax", "cpu"} <= set(summary["versions"])
    assert len(summary["costs"]) == 4 and summary["costs"][-1] < summary["costs"][0] / 2
    assert (out / "learning_curve.png").stat().st_size > 1000
    data, _ = load_dataset(out / "dataset.npz")
    assert data.n == 4 * 40 and data.num_trials == 4
    arrays, meta = load_artifact(out / "policy.npz", "policy")
    policy = Policy.from_arrays(arrays, meta)
    # the shipped policy drives the true plant to x = 1 (checked independently of the run)
    from ros2_pilco.core.sim.plants import make_plant, rollout_trial

    traj = rollout_trial(make_plant("second_order"), lambda y, t: policy.action(y), np.zeros(2), 40, 0.1,
                         None, None)
    assert abs(traj["states_true"][-1, 0] - 1.0) < 0.1


def test_the_summary_names_the_processor_and_its_vector_extension(tmp_path):
    from ros2_pilco.core.storage.provenance import cpu_description

    x86 = tmp_path / "x86"
    x86.write_text("processor\t: 0\nmodel name\t: Intel(R)  Xeon(R) Gold\nflags\t\t: fpu sse4_2 avx avx2\n\n"
                   "processor\t: 1\nmodel name\t: other\nflags\t\t: avx512f\n")
    assert cpu_description(x86) == "Intel(R) Xeon(R) Gold, avx2"  # the first processor's block only
    arm = tmp_path / "arm"
    arm.write_text("processor\t: 0\nFeatures\t: fp asimd evtstrm\n")
    assert cpu_description(arm).endswith(", asimd")
    assert cpu_description(tmp_path / "missing")  # no cpuinfo: what platform says, never empty


def test_learn_rejects_bad_scenario_with_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ndt: -1\n")
    assert cli_main(["learn", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.yaml" in capsys.readouterr().err


def test_handover_prefers_the_last_success_then_the_cheapest_or_in_relearning_the_last_eligible_policy():
    from ros2_pilco.core.learning.rules import handover_index

    assert handover_index([]) is None
    # a first session: every policy is eligible
    assert handover_index([(False, 30.0, True), (False, 12.0, True), (False, 20.0, True)]) == 1
    assert handover_index([(True, 9.0, True), (False, 5.0, True), (True, 11.0, True), (False, 4.0, True)]) == 2
    # relearning: only a policy that beat the old one in all its trials may replace it
    assert handover_index([(False, 30.0, False), (False, 12.0, True), (False, 9.0, False)], relearning=True) == 1
    assert handover_index([(False, 10.0, True), (False, 14.0, True), (False, 31.0, False)], relearning=True) == 1
    assert handover_index([(False, 10.0, True), (True, 14.0, True), (False, 9.0, True)], relearning=True) == 1
    assert handover_index([(False, 30.0, False), (False, 16.0, False)], relearning=True) is None  # keep the old one


def test_a_relearned_policy_succeeds_only_at_no_more_than_the_old_policys_cost():
    from ros2_pilco.core.learning.rules import relearn_success

    assert relearn_success(True, 14.0, [15.0, 16.0]) and not relearn_success(True, 16.0, [15.0, 16.0])
    assert not relearn_success(False, 1.0, [15.0])
    assert relearn_success(True, 40.0, [])  # no warm-start trials: solved is enough
    # judged over several trials: every one solved, the mean cost no more than the old policy's
    assert relearn_success([True, True, True], [10.0, 20.0, 14.0], [15.0, 16.0])
    assert not relearn_success([True, False, True], [10.0, 11.0, 12.0], [15.0])
    assert not relearn_success([True, True], [10.0, 30.0], [15.0])


def _scripted(results):
    """run_trial for judge_relearned that replays (solved, cost) pairs and records the kinds."""
    kinds, it = [], iter(results)

    def run_trial(kind):
        kinds.append(kind)
        return next(it)

    return run_trial, kinds


def test_a_relearned_policy_must_pass_its_confirmation_trials():
    from ros2_pilco.core.learning.rules import Verdict, judge_relearned

    old = [15.0, 16.0]  # the old policy's warm-start trials: mean 15.5
    run, kinds = _scripted([(True, 9.0), (True, 12.0), (True, 11.0)])
    assert judge_relearned(run, old, 2) == Verdict(True, pytest.approx(32.0 / 3), True)
    assert kinds == ["policy", "confirm", "confirm"]
    # a lucky first trial: the first confirmation costs so much that the mean passes the old cost
    run, kinds = _scripted([(True, 8.0), (False, 35.0), (True, 9.0)])
    assert judge_relearned(run, old, 2) == Verdict(False, pytest.approx(21.5), False)
    assert kinds == ["policy", "confirm"]
    # cheaper than the old policy every time, but one trial does not solve the task: eligible only
    run, kinds = _scripted([(True, 10.0), (False, 14.0), (True, 9.0)])
    assert judge_relearned(run, old, 2) == Verdict(False, pytest.approx(11.0), True)
    # solved each time, but the mean drifts above the old policy's cost
    run, kinds = _scripted([(True, 14.0), (True, 18.0), (True, 9.0)])
    assert judge_relearned(run, old, 2) == Verdict(False, pytest.approx(16.0), False)
    # a policy dearer than the old one is not repeated; nor is anything outside a relearning session
    run, kinds = _scripted([(False, 30.0)])
    assert judge_relearned(run, old, 2) == Verdict(False, 30.0, False) and kinds == ["policy"]
    run, kinds = _scripted([(True, 30.0)])
    assert judge_relearned(run, [], 2) == Verdict(True, 30.0, True) and kinds == ["policy"]
    run, kinds = _scripted([(True, 9.0)])
    assert judge_relearned(run, old, 0) == Verdict(True, 9.0, True) and kinds == ["policy"]


def test_a_policy_search_predicting_near_maximal_cost_restarts_from_fresh_controllers(caplog, monkeypatch):
    """learning.restart_above / policy_restarts: the search is run again from fresh controllers
    (Eq. 4-1) when its result predicts more than restart_above * H, and the best result is kept;
    the step's seconds, iterations and evaluations are those of all its searches."""
    import logging
    import re

    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.session import PilcoSession
    from ros2_pilco.core.policy import search
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("second_order").with_overrides({"learning.policy_iters": 3, "learning.gp_train_iters": 20,
                                                        "learning.gp_restarts": 0})
    session = PilcoSession(scn, rng=np.random.default_rng(0))
    collect_random(session, SimulatedSystem(scn, np.random.default_rng(1)), 40)
    session.train_model()
    start = session.policy
    plain = session.optimise_policy()
    assert plain["restarts"] == 0  # 3 iterations already predict far below the maximum
    assert plain["predicted_cost"] < 0.95 * scn.horizon
    assert plain["searches"] == 1
    session.scenario = scn.with_overrides({"learning.restart_above": 1e-9, "learning.policy_restarts": 2})
    session.policy = start
    ran = []
    real = search.optimise_policy
    monkeypatch.setattr(search, "optimise_policy", lambda *a, **k: ran.append(real(*a, **k)) or ran[-1])
    with caplog.at_level(logging.INFO, logger="ros2_pilco.core.learning.session"):
        again = session.optimise_policy()
    fresh = [float(v) for v in re.findall(r"from a fresh controller: ([-\d.]+)", caplog.text)]
    assert again["restarts"] == 2 and len(fresh) == 2
    assert again["predicted_cost"] == pytest.approx(min([plain["predicted_cost"], *fresh]), abs=1e-3)
    assert len(ran) == again["searches"] == 3
    assert again["evaluations"] == sum(r.evaluations for r in ran) > max(r.evaluations for r in ran)
    assert again["iterations"] == sum(r.iterations for r in ran)
    assert again["seconds"] == pytest.approx(sum(r.seconds for r in ran))


def _session_with_trial_costs(scn, costs, solved=()):
    """A session whose policy trials have these costs (records as add_trial writes them)."""
    from ros2_pilco.core.learning.session import PilcoSession

    session = PilcoSession(scn, rng=np.random.default_rng(0))
    session.trials = [{"trial_id": 0, "kind": "random", "steps": 40, "cost": 40.0, "solved": False}]
    session.trials += [{"trial_id": i + 1, "kind": "policy", "steps": 40, "cost": c, "solved": i in solved}
                       for i, c in enumerate(costs)]
    return session


def _stalled_session_with_a_model(scn):
    """A second-order session stalled at 0.6 H, with a model from 40 random steps and one
    policy search already run (the continued controller gets a head start on a fresh one)."""
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    session = _session_with_trial_costs(scn, [0.6 * scn.horizon] * 4)
    assert session.stalled()
    collect_random(session, SimulatedSystem(scn, np.random.default_rng(1)), 40)
    session.train_model()
    session.optimise_policy()
    return session


def _stalled_search(session, caplog):
    """One policy search of a stalled session: (result, continued and fresh predictions from its log)."""
    import logging
    import re

    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ros2_pilco.core.learning.session"):
        res = session.optimise_policy()
    continued, fresh = map(float, re.search(r"predicted cost ([-\d.]+); restart 1 from a fresh controller: "
                                            r"([-\d.]+)", caplog.text).groups())
    return res, continued, fresh


def test_learning_counts_as_stalled_only_after_stall_trials_without_progress_or_success():
    """learning.stall_trials (3) / stall_tolerance (0.05), on an online session's trial costs
    that stay at 25.6-26.4 from policy trial 7 on."""
    from ros2_pilco.core.config.scenario import load_scenario

    scn = load_scenario("cartpole")
    stuck = [38.73, 30.39, 28.80, 28.28, 27.52, 26.08, 25.56, 26.14, 25.65, 25.65, 26.10]
    verdicts = [_session_with_trial_costs(scn, stuck[:n]).stalled() for n in range(1, len(stuck) + 1)]
    # each trial improved by > 5 % on the best before the last three, until 25.56, 26.14, 25.65
    # against the best before them, 26.08 (needs < 24.78)
    assert verdicts == [False] * 8 + [True] * 3
    assert not _session_with_trial_costs(scn, stuck, solved={2}).stalled()  # something was solved
    assert not _session_with_trial_costs(scn, stuck[:8] + [20.0, 25.0, 26.0]).stalled()  # 20 is progress
    off = scn.with_overrides({"learning.stall_trials": 0})
    assert not _session_with_trial_costs(off, stuck).stalled()
    # only policy trials count: warm-start and confirmation trials are someone else's policy / repeats
    s = _session_with_trial_costs(scn, [30.0, 30.0, 30.0, 30.0])
    assert s.stalled()
    s.trials[1]["kind"] = "warm_start"
    assert not s.stalled()


def test_a_stalled_session_also_searches_from_a_fresh_controller_and_keeps_the_better(caplog):
    import logging
    import re

    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("second_order").with_overrides({"learning.policy_iters": 3, "learning.gp_train_iters": 20,
                                                        "learning.gp_restarts": 0, "learning.stall_explore_above": 1.0})
    session = _session_with_trial_costs(scn, [30.0, 30.0, 30.0])
    collect_random(session, SimulatedSystem(scn, np.random.default_rng(1)), 40)
    session.train_model()
    start = session.policy
    plain = session.optimise_policy()
    assert plain["restarts"] == 0 and not session.stalled()  # three policy trials: none before them to compare
    session.trials += [{"trial_id": 9, "kind": "policy", "steps": 40, "cost": 29.5, "solved": False}]
    assert session.stalled()
    session.policy = start
    with caplog.at_level(logging.INFO, logger="ros2_pilco.core.learning.session"):
        again = session.optimise_policy()
    assert "learning stalled (last policy trial costs [30.0, 30.0, 29.5])" in caplog.text, caplog.text
    fresh = [float(v) for v in re.findall(r"from a fresh controller: ([-\d.]+)", caplog.text)]
    assert again["restarts"] == 1 and len(fresh) == 1  # once per search, not policy_restarts times over
    assert again["predicted_cost"] == pytest.approx(min(plain["predicted_cost"], fresh[0]), abs=1e-3)
    session.scenario = scn.with_overrides({"learning.policy_restarts": 0})  # restarts off: none
    session.policy = start
    assert session.optimise_policy()["restarts"] == 0


def test_with_sigma_pi_changes_the_gp_controllers_noise_but_not_what_it_does():
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.session import initial_policy, with_sigma_pi

    scn = load_scenario("cartpole")
    old = initial_policy(scn, np.random.default_rng(3))
    new = with_sigma_pi(old, 0.041)
    assert new.sigma_pi == 0.041 and old.sigma_pi == 0.01
    np.testing.assert_allclose(np.exp(new.params.log_sn), 0.041)
    x = np.random.default_rng(4).normal(size=(40, 4))
    np.testing.assert_allclose(new.action(x), old.action(x), atol=1e-8)


def test_a_stall_above_the_explore_fraction_runs_the_fresh_controllers_result(caplog):
    """learning.stall_explore_above (0.5 of H): a session stuck at a high cost explores with the
    fresh controller's search result even when the continued controller predicts less."""
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.sim.system import SimulatedSystem

    scn = load_scenario("second_order").with_overrides({"learning.policy_iters": 3, "learning.gp_train_iters": 20,
                                                        "learning.gp_restarts": 0})
    h = scn.horizon
    assert _session_with_trial_costs(scn, [0.6 * h] * 4).explore_on_stall()
    assert not _session_with_trial_costs(scn, [0.6 * h, 0.6 * h, 0.45 * h, 0.6 * h]).explore_on_stall()
    never = scn.with_overrides({"learning.stall_explore_above": 1.0})
    assert not _session_with_trial_costs(never, [0.99 * h] * 4).explore_on_stall()

    session = _stalled_session_with_a_model(scn)
    outcomes = set()
    for _ in range(4):
        res, continued, fresh = _stalled_search(session, caplog)
        assert res["predicted_cost"] == pytest.approx(fresh, abs=1e-3)  # the fresh one, better or not
        assert res["explored"] == (fresh >= continued)
        assert ("explores with the fresh controller" in caplog.text) == res["explored"]
        outcomes.add(res["explored"])
        assert res["fresh"]  # better or not, the fresh controller's result is the policy now
    assert True in outcomes  # the exploring branch ran (the fresh controller predicted more)
    # the trial that runs it is marked, and the stall count starts anew after it
    system = SimulatedSystem(scn, np.random.default_rng(2))
    traj = system.run(lambda y, t: session.policy.action(y))
    session.add_trial(traj["observations"], traj["actions"], "confirm")  # not a policy trial: not marked
    assert not session.trials[-1]["fresh"]
    session.add_trial(traj["observations"], traj["actions"], "policy")
    assert session.trials[-1]["fresh"] and not session.stalled()
    session.add_trial(traj["observations"], traj["actions"], "policy")
    assert not session.trials[-1]["fresh"]  # consumed by the one trial that ran it


def test_a_stall_screens_several_fresh_controllers_and_runs_the_rest_from_the_lowest(caplog, monkeypatch):
    """learning.stall_fresh_starts / stall_screen_iters: on a stall each of that many fresh
    controllers runs the screening iterations; the one predicting least runs the rest of
    policy_iters, and that result then competes with the continued search as a single one does."""
    import logging
    import re

    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.policy import search

    scn = load_scenario("second_order").with_overrides({
        "learning.policy_iters": 4, "learning.gp_train_iters": 20, "learning.gp_restarts": 0,
        "learning.stall_explore_above": 1.0, "learning.stall_fresh_starts": 3, "learning.stall_screen_iters": 1})
    session = _stalled_session_with_a_model(scn)
    caplog.clear()
    ran = []
    real = search.optimise_policy
    monkeypatch.setattr(search, "optimise_policy", lambda *a, **k: ran.append(real(*a, **k)) or ran[-1])
    with caplog.at_level(logging.INFO, logger="ros2_pilco.core.learning.session"):
        res = session.optimise_policy()
    monkeypatch.undo()
    screened = [float(v) for v in re.findall(r"fresh controller \d of 3 after 1 iterations: predicted cost ([-\d.]+)",
                                             caplog.text)]
    assert len(screened) == 3, caplog.text
    continued, fresh = map(float, re.search(r"predicted cost ([-\d.]+); restart 1 from a fresh controller: "
                                            r"([-\d.]+)", caplog.text).groups())
    assert fresh <= min(screened) + 1e-3  # the rest of the iterations only lowered the screened best
    assert res["restarts"] == 1 and res["searches"] == 2  # the continued search and the screened one
    assert len(ran) == 5  # continued; three screens; the rest of the lowest
    assert res["iterations"] == sum(r.iterations for r in ran)
    assert res["evaluations"] == sum(r.evaluations for r in ran)
    assert res["predicted_cost"] == pytest.approx(min(continued, fresh), abs=1e-3)
    assert res["fresh"] == (fresh < continued)
    # a search that is no stall restart (here: none at all) screens nothing
    session.scenario = session.scenario.with_overrides({"learning.stall_trials": 0})
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ros2_pilco.core.learning.session"):
        assert session.optimise_policy()["restarts"] == 0
    assert "after 1 iterations" not in caplog.text


def test_the_screened_fresh_searches_share_one_wall_time_budget(monkeypatch):
    """With learning.policy_search_seconds > 0 the screens and the continuation of a stall's
    screened search get what the earlier ones left of one budget, not a budget each."""
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.policy import search as policy_search

    scn = load_scenario("second_order").with_overrides({
        "learning.policy_iters": 4, "learning.gp_train_iters": 20, "learning.gp_restarts": 0,
        "learning.stall_explore_above": 1.0, "learning.stall_fresh_starts": 3, "learning.stall_screen_iters": 1,
        "learning.policy_search_seconds": 1e-4})
    session = _stalled_session_with_a_model(scn)
    calls = []

    def spy(*args, **kwargs):
        res = real(*args, **kwargs)
        calls.append((kwargs["max_seconds"], res.seconds))
        return res

    real = policy_search.optimise_policy
    monkeypatch.setattr(policy_search, "optimise_policy", spy)  # the session imports it at each call
    res = session.optimise_policy()
    assert res["restarts"] == 1 and len(calls) == 5  # the continued search, three screens, the continuation
    assert calls[0][0] == calls[1][0] == 1e-4  # the continued search and the first screen: the whole budget
    for i in range(2, 5):
        spent = sum(sec for _, sec in calls[1:i])
        assert calls[i][0] == pytest.approx(max(1e-4 - spent, 1e-9))
    assert calls[4][0] < 1e-4


def test_the_stall_count_restarts_after_a_trial_that_ran_a_fresh_controller():
    from ros2_pilco.core.config.scenario import load_scenario

    scn = load_scenario("cartpole")
    s = _session_with_trial_costs(scn, [30.0] * 6)
    assert s.stalled()
    s.trials[4]["fresh"] = True  # policy trial 4 ran a fresh controller: only trials 5, 6 came after it
    assert not s.stalled()
    s.trials.append({"trial_id": 7, "kind": "policy", "steps": 40, "cost": 30.0, "solved": False, "fresh": False})
    assert s.stalled()  # three continued trials after it, none better by 5 %


def test_the_first_relearning_search_also_runs_from_fresh_controllers_and_keeps_the_lowest(caplog):
    """apilco.relearn_fresh_starts: in a relearning session's first policy search only, the
    search from the policy at hand is joined by that many searches from fresh controllers
    (Eq. 4-1), and the lowest predicted cost wins; the trial that runs a fresh winner is marked."""
    import logging
    import re

    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.session import PilcoSession
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("second_order").with_overrides({"learning.policy_iters": 3, "learning.gp_train_iters": 20,
                                                        "learning.gp_restarts": 0, "apilco.relearn_fresh_starts": 2})
    session = PilcoSession(scn, rng=np.random.default_rng(0))
    system = SimulatedSystem(scn, np.random.default_rng(1))
    collect_random(session, system, 40)
    session.train_model()
    start = session.policy
    assert session.relearn_fresh_starts(False) == 0  # a first session: none
    assert session.optimise_policy()["fresh_starts"] == 0
    session.scenario = scn.with_overrides({"learning.policy_iters": 40})
    session.policy = start
    session.optimise_policy()
    trained = session.policy  # far ahead of a fresh controller given 3 iterations
    session.scenario = scn
    outcomes = set()
    for seed, at_hand in enumerate([start, start, trained, trained]):
        session.policy, session.rng = at_hand, np.random.default_rng(100 + seed)
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="ros2_pilco.core.learning.session"):
            res = session.optimise_policy(relearning=True)
        fresh = [float(v) for v in re.findall(r"fresh controller \d of 2: predicted cost ([-\d.]+)", caplog.text)]
        assert res["fresh_starts"] == 2 and len(fresh) == 2, caplog.text
        continued = float(re.search(r"fresh controller 1 of 2: predicted cost [-\d.]+ \(best so far ([-\d.]+)",
                                    caplog.text).group(1))
        assert res["predicted_cost"] == pytest.approx(min(continued, *fresh), abs=1e-3)
        assert res["fresh"] == (min(fresh) < continued)
        outcomes.add(res["fresh"])
    assert outcomes == {True, False}  # both branches ran: a fresh controller won, and the policy at hand won
    session.policy = start
    session.optimise_policy(relearning=True)
    traj = system.run(lambda y, t: session.policy.action(y))
    session.add_trial(traj["observations"], traj["actions"], "policy")
    assert session.relearn_fresh_starts(True) == 0  # later searches continue from the winner
    assert session.optimise_policy(relearning=True)["fresh_starts"] == 0
    with pytest.raises(ValueError, match="relearn_fresh_starts"):
        scn.with_overrides({"apilco.relearn_fresh_starts": -1})


def test_a_stalled_session_does_not_explore_with_a_fresh_result_predicting_near_the_maximum(caplog):
    """A fresh controller whose search still predicts more than restart_above * H never left
    the flat part of the saturating cost: running it would explore nothing (RBF-10 seed 1 ran
    one predicting 39.99 of 40 and measured 39.99), so the better of the two predictions runs."""
    from ros2_pilco.core.config.scenario import load_scenario

    scn = load_scenario("second_order").with_overrides({"learning.policy_iters": 3, "learning.gp_train_iters": 20,
                                                        "learning.gp_restarts": 0, "learning.restart_above": 1e-9})
    session = _stalled_session_with_a_model(scn)
    assert session.explore_on_stall()
    for _ in range(3):
        res, continued, fresh = _stalled_search(session, caplog)
        assert not res["explored"] and "explores" not in caplog.text
        assert res["predicted_cost"] == pytest.approx(min(continued, fresh), abs=1e-3)
        assert res["fresh"] == (fresh < continued)

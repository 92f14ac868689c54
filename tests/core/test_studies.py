"""Thesis studies as commands (controller-choice, noise-*, apilco-vs-pilco) and the report.

The --quick variants run through ``ros2_pilco.cli.main`` on the second-order system; the
assertions are properties (noise effects, no skewness trend, exact noise statistics,
resumption from the cache, costs recomputed by hand), not fixed numbers.
"""

import csv
import json
import math

import numpy as np
import pytest

from ros2_pilco.cli import main as cli_main
from ros2_pilco.experiments.common import evaluate_policy, trend


@pytest.fixture(scope="module", autouse=True)
def _compile_cache(tmp_path_factory):
    """One JAX compilation cache for the module: the studies share compiled policy searches."""
    mp = pytest.MonkeyPatch()
    mp.setenv("ROS2_PILCO_JAX_CACHE", str(tmp_path_factory.mktemp("jax_cache")))
    yield
    mp.undo()


QUICK_NOISE = ["--quick", "--eval-trials", "60"]  # see noise_dir


@pytest.fixture(scope="module")
def noise_dir(tmp_path_factory):
    """The four quick noise studies in one directory (they share the learned controllers).

    60 evaluation trials, not the quick default of 10: at sigma 0.01 -> 0.1 the quick
    second-order controller's cost rises by about 1 with a per-trial spread of 2-4, which
    10 paired trials cannot resolve."""
    out = tmp_path_factory.mktemp("noise")
    for name in ("noise-variance", "noise-skewness", "noise-kurtosis", "noise-extremes"):
        assert cli_main(["experiment", name, *QUICK_NOISE, "--out", str(out)]) == 0
    return out


def _load(out, name):
    s = json.loads((out / f"{name}.json").read_text())
    with open(out / f"{name}.csv") as f:
        rows = list(csv.DictReader(f))
    return s, rows


def _result(s, sigma_pi, setting):
    return next(r for r in s["results"] if r["sigma_pi"] == sigma_pi and r["setting"] == setting)


def test_noise_variance_costs_grow_with_noise_and_noise_has_its_variance(noise_dir):
    s, rows = _load(noise_dir, "noise-variance")
    grid, sigmas = s["parameters"]["grid"], s["parameters"]["sigma_pi"]
    assert len(s["results"]) == len(rows) == len(grid) * len(sigmas)
    for name in ("noise-variance.png", "noise-variance_rms.png"):
        assert (noise_dir / name).stat().st_size > 1000
    # same draws for every sigma: paired differences of the sigma_pi = 0.01 controller's trials
    lo, hi = _result(s, 0.01, 0.01), _result(s, 0.01, max(grid))
    d = np.array(hi["per_seed"][0]["costs"]) - np.array(lo["per_seed"][0]["costs"])
    assert d.mean() > 2 * d.std(ddof=1) / math.sqrt(d.size), d
    # measured - true state at sigma = 0.1: mean square over t, d, trials is sigma^2 within 4 SE
    n = hi["trials"] * len(s["state_names"]) * (s["settings"]["horizon"] + 1)
    ms = np.mean(np.square(hi["rms_measurement"]))
    assert abs(ms / 0.1**2 - 1) < 4 * math.sqrt(2 / n)
    rms = np.asarray(s["reference"]["rms_vs_prediction"])
    assert rms.shape == (s["settings"]["horizon"] + 1, len(s["state_names"])) and np.all(np.isfinite(rms))


def test_noise_skewness_shows_no_trend_at_fixed_variance(noise_dir):
    s, _ = _load(noise_dir, "noise-skewness")
    assert abs(s["trend"]["z"]) < 3, s["trend"]
    n = s["parameters"]["eval_trials"] * len(s["state_names"]) * (s["settings"]["horizon"] + 1)
    for r in s["results"]:  # Eq. (6-4): every alpha keeps the variance at 0.01^2
        assert abs(np.mean(np.square(r["rms_measurement"])) / 0.01**2 - 1) < 4 * math.sqrt(2 / n), r["setting"]


def test_noise_kurtosis_and_extremes(noise_dir):
    k, _ = _load(noise_dir, "noise-kurtosis")
    heavy = _result(k, 0.01, min(k["parameters"]["grid"]))  # nu = 0.5: infinite variance
    assert np.max(heavy["rms_measurement"]) > 10 * 0.01
    e, _ = _load(noise_dir, "noise-extremes")
    exact = _result(e, 0.01, 0.01)  # a = sigma: p = 1/2, every sample is +-a (Eq. 6-10)
    np.testing.assert_allclose(exact["rms_measurement"], 0.01, rtol=1e-12)
    assert {r["sigma_pi"] for r in e["results"]} == set(e["parameters"]["sigma_pi"])
    assert (noise_dir / "noise-extremes.png").stat().st_size > 1000


def test_rerun_resumes_from_the_unit_files(noise_dir, capsys):
    before = json.loads((noise_dir / "noise-variance.json").read_text())
    assert cli_main(["experiment", "noise-variance", *QUICK_NOISE, "--out", str(noise_dir)]) == 0
    after = json.loads((noise_dir / "noise-variance.json").read_text())
    total = before["cache"]["computed"] + before["cache"]["reused"]
    assert after["cache"]["computed"] == 0 and after["cache"]["reused"] == total > 0
    assert after["policies_learned"] == 0
    assert [r["mean"] for r in after["results"]] == [r["mean"] for r in before["results"]]
    assert f"0 units computed, {total} reused from earlier runs" in capsys.readouterr().out
    assert not list(noise_dir.glob("*.cache.json"))  # one file per unit, no whole-study cache


@pytest.mark.slow
def test_controller_choice_records_trials_and_the_best_trial(tmp_path):
    out = tmp_path / "cc"
    assert cli_main(["experiment", "controller-choice", "--quick", "--out", str(out)]) == 0
    s, rows = _load(out, "controller-choice")
    assert set(s["best_costs"]["second_order-5"]) == {"rbf", "gp"}
    assert (out / "controller-choice_second_order-5.png").stat().st_size > 1000
    assert len(rows) == sum(len(r["costs"]) for r in s["runs"]) == 4  # 2 controllers x (1 random + 1 policy)
    for r in s["runs"]:
        policy = [(c, i) for i, (c, k) in enumerate(zip(r["costs"], r["kinds"])) if k == "policy"]
        assert (r["best_cost"], r["best_trial"]) == min(policy)
        x = np.asarray(r["best"]["states_true"])
        assert x.shape == (41, 2) and np.asarray(r["best"]["actions"]).shape == (40, 1)
        # Eq. (3-70) by hand: target [1, 0] (Eq. 4-6), width 1/4, summed over t = 1..H
        naive = sum(1 - math.exp(-0.5 * ((a - 1) ** 2 + b**2) / 0.25**2) for a, b in x[1:])
        assert r["best_cost"] == pytest.approx(naive, rel=1e-12)
    bound = s["open_loop_optimum"]["second_order-5"]  # the reference for the thesis's 3.43 / 3.28
    assert 0 < bound["position_cost"] < bound["cost"] < min(r["best_cost"] for r in s["runs"])
    assert cli_main(["experiment", "controller-choice", "--quick", "--out", str(out)]) == 0  # a rerun:
    again, _ = _load(out, "controller-choice")  # learning runs and open-loop optima all from the cache
    assert again["cache"]["computed"] == 0 and again["cache"]["reused"] == s["cache"]["computed"] == 3
    assert again["open_loop_optimum"] == s["open_loop_optimum"] and again["best_costs"] == s["best_costs"]


def test_report_shows_every_figure_and_the_thesis_numbers(noise_dir, tmp_path):
    md = tmp_path / "rep" / "report.md"
    assert cli_main(["report", str(noise_dir), "--out", str(md)]) == 0
    text, page = md.read_text(), md.with_suffix(".html").read_text()
    pngs = sorted(p.name for p in noise_dir.glob("*.png"))
    assert len(pngs) >= 8
    for name in pngs:
        assert f"{name})" in text and f"{name}'" in page
    assert "| thesis |" in text and "6.92" in text and "7.44" in text and "<th>thesis</th>" in page
    assert "eval_trials: 60" in text and "second_order" in text  # the settings the studies ran with


def test_report_rejects_a_missing_directory(tmp_path, capsys):
    assert cli_main(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "r.md")]) == 2
    assert "not a directory" in capsys.readouterr().err


def test_evaluate_policy_matches_adaptive_evaluate():
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.adaptive import evaluate
    from ros2_pilco.core.learning.session import PilcoSession

    scn = load_scenario("second_order").with_overrides({"controller.type": "gp"})
    session = PilcoSession(scn, rng=np.random.default_rng(3))
    ours = evaluate_policy(session.policy, scn, 0.05, 4, seed=11)
    assert ours["costs"] == evaluate(session.policy.action, session, scn, 0.05, 4, seed=11)
    with pytest.raises(ValueError, match="trials"):
        evaluate_policy(session.policy, scn, 0.05, 0, seed=11)


def test_trend_slope_and_its_standard_error():
    x = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    t = trend(x, 3.0 + 0.5 * x, [0.2] * 5)
    assert t["slope"] == pytest.approx(0.5) and t["slope_se"] == pytest.approx(0.2 / math.sqrt(10))
    assert t["change_over_range"] == pytest.approx(2.0) and t["spread"] == pytest.approx(2.0)


@pytest.mark.slow
def test_apilco_vs_pilco_reuses_the_noise_policy(noise_dir):
    assert cli_main(["experiment", "apilco-vs-pilco", *QUICK_NOISE, "--out", str(noise_dir)]) == 0
    s, rows = _load(noise_dir, "apilco-vs-pilco")
    assert s["policies_learned"] == 0  # the sigma_pi = 0.01 controller of the noise studies
    v, _ = _load(noise_dir, "noise-variance")
    p = next(r for r in s["fig7_6"] if r["sigma"] == 0.1)
    assert p["pilco"]["mean"] == _result(v, 0.01, 0.1)["mean"]  # same policy, draws and settings
    assert p["sigma_hat"] == pytest.approx(0.1, rel=0.2)  # 10 s variance trial, Eq. (7-5)
    # the variance trial alone at every sigma of the grid; where a relearning session ran it is
    # the very trial that session started with
    assert p["variance_trial_sigma_hat"] == p["sigma_hat"]
    for r in s["fig7_6"]:
        assert r["variance_trial_sigma_hat"] == pytest.approx(r["sigma"], rel=0.25), r
    for r in s["fig7_7"]:
        k = r["warm_start"]
        assert r["kinds"] == ["warm_start"] * k + ["random"] * (2 - k) + ["policy"]
        only = [c for c, kind in zip(r["mean_curve"], r["kinds"]) if kind == "policy"]  # one seed, one policy trial
        assert r["mean_policy_cost_per_seed"] == r["best_policy_cost_per_seed"] == only
    assert len(rows) == len(s["fig7_6"]) + 1 + 3 * 3
    for name in ("apilco-vs-pilco_fig7-6.png", "apilco-vs-pilco_fig7-7.png"):
        assert (noise_dir / name).stat().st_size > 1000


@pytest.mark.slow
def test_cartpole_code_paths_run_with_tiny_budgets(tmp_path):
    tiny = ["--scenario", "cartpole", "--quick", "--eval-trials", "2", "--set", "learning.max_trials=1",
            "--set", "learning.policy_iters=2", "--set", "learning.gp_train_iters=10"]
    out = tmp_path / "cp"
    for name in ("controller-choice", "noise-variance", "apilco-vs-pilco"):
        assert cli_main(["experiment", name, "--out", str(out), *tiny]) == 0, name
    cc = json.loads((out / "controller-choice.json").read_text())
    assert set(cc["best_costs"]) == {"cartpole-10", "cartpole-50"}
    assert all(len(r["best"]["states_true"]) == 26 for r in cc["runs"])  # 2.5 s trials, H = 25
    nv = json.loads((out / "noise-variance.json").read_text())
    assert nv["scenario"] == "cartpole" and nv["settings"]["horizon"] == 40


def test_relearn_sigmas_must_lie_on_the_grid_and_belong_to_apilco_vs_pilco(tmp_path, capsys):
    assert cli_main(["experiment", "apilco-vs-pilco", "--out", str(tmp_path),
                     "--relearn-sigmas", "0.04", "0.033"]) == 2
    err = capsys.readouterr().err
    assert "[0.033]" in err and "not on the grid" in err
    with pytest.raises(SystemExit, match="apilco-vs-pilco only"):
        cli_main(["experiment", "noise-variance", "--quick", "--out", str(tmp_path), "--relearn-sigmas", "0.04"])
    assert not (tmp_path / "policies").exists()  # rejected before any learning


def test_open_loop_optimum_is_attained_on_the_simulated_plant_and_needs_a_linear_plant():
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.core.learning.session import cost_spec
    from ros2_pilco.core.prediction.cost import point_cost
    from ros2_pilco.core.sim.noise import make_noise
    from ros2_pilco.core.sim.plants import make_plant, rollout_trial
    from ros2_pilco.experiments.cost_bound import open_loop_optimum

    scn = load_scenario("second_order")
    best, u = open_loop_optimum(scn, restarts=3)
    # the inputs, replayed through the ODE solver (zero-order hold), give the same total cost
    plant = make_plant(scn.plant.name, **scn.plant.params)
    traj = rollout_trial(plant, lambda y, t: u[int(round(t / scn.dt))], scn.initial_state.mu0, scn.horizon, scn.dt,
                         make_noise("gaussian", 0.0), np.random.default_rng(0))
    assert float(point_cost(cost_spec(scn), traj["states_true"][1:]).sum()) == pytest.approx(best, abs=1e-4)
    assert np.all(np.abs(u) <= scn.controller.u_max + 1e-12)
    # better than simply holding u = 1, the input of the target steady state
    hold = rollout_trial(plant, lambda y, t: np.ones(1), scn.initial_state.mu0, scn.horizon, scn.dt,
                         make_noise("gaussian", 0.0), np.random.default_rng(0))
    assert best < float(point_cost(cost_spec(scn), hold["states_true"][1:]).sum())
    assert open_loop_optimum(load_scenario("cartpole")) is None


def test_learned_controllers_are_keyed_by_learning_settings_only():
    from ros2_pilco.core.config.scenario import load_scenario
    from ros2_pilco.experiments.common import digest, learning_settings

    scn = load_scenario("cartpole")
    same = scn.with_overrides({"apilco.confirm_trials": 0, "apilco.window": 20})
    other = scn.with_overrides({"learning.policy_iters": 10})
    assert digest(learning_settings(same)) == digest(learning_settings(scn))
    assert digest(learning_settings(other)) != digest(learning_settings(scn))


def test_a_setting_at_its_neutral_default_leaves_the_keys_of_stored_results_as_they_were():
    """learning.policy_optimizer: lbfgsb and learning.policy_jitter: 0 are what every result
    computed before the settings existed ran, so they are left out of the keys; other values
    enter them."""
    from ros2_pilco.core.config.scenario import NEUTRAL_DEFAULTS, load_scenario
    from ros2_pilco.experiments.common import controller_tag, hashed_settings, learning_settings

    scn = load_scenario("cartpole")
    toolbox = scn.with_overrides({"learning.policy_optimizer": "minimize"})
    before = scn.to_dict()
    for section, key in NEUTRAL_DEFAULTS:  # the settings as a release without them recorded them
        del before[section][key]
    assert learning_settings(scn) == {k: v for k, v in before.items() if k not in ("apilco", "description")}
    assert hashed_settings(scn) == {k: v for k, v in before.items() if k != "description"}
    assert learning_settings(toolbox)["learning"]["policy_optimizer"] == "minimize"
    assert controller_tag("gp", toolbox, 1) != controller_tag("gp", scn, 1)
    jitter = scn.with_overrides({"learning.policy_jitter": 1e-6})
    assert learning_settings(jitter)["learning"]["policy_jitter"] == 1e-6
    assert controller_tag("gp", jitter, 1) != controller_tag("gp", scn, 1)


def test_report_gives_each_quantity_across_seeds_with_a_t_interval(tmp_path):
    """A two-controller, three-seed noise-variance summary (made by hand): the report computes
    each quantity per seed and shows the mean with the 95 % t-interval across seeds."""
    from scipy import stats

    from ros2_pilco.experiments.report import OURS, across_seeds, seed_views

    per = {0.01: [7.0, 9.0, 14.0], 0.02: [8.0, 12.0, 15.0]}  # the sigma_eps,pi = 0.01 controller
    other = {0.01: [8.0, 10.0, 15.0], 0.02: [9.0, 13.0, 16.0]}  # a sigma_eps,pi = 0.02 one, worse everywhere

    def rows(sigma_pi, costs):
        return [{"sigma_pi": sigma_pi, "setting": v, "mean": float(np.mean(m)), "sem": 0.1, "solved_fraction": 0.5,
                 "per_seed": [{"seed": s, "mean": x, "solved_fraction": 0.5} for s, x in zip((1, 2, 3), m)]}
                for v, m in costs.items()]

    results = rows(0.01, per) + rows(0.02, other)
    s = {"experiment": "noise-variance", "seeds": [1, 2, 3], "results": results,
         "reference": {"mean": 10.0, "per_seed": [{"seed": k, "mean": 9.0 + k, "solved_fraction": 1.0}
                                                 for k in (1, 2, 3)]}}
    assert len(seed_views(s)) == 3 and seed_views(dict(s, seeds=[1])) == []
    ours, per_seed = across_seeds(OURS["noise-variance"]["cost(σ = 0.02) / cost(σ = 0.01), σ_ε,π = 0.01 controller"], s)
    ratios = [b / a for a, b in zip(per[0.01], per[0.02])]  # per seed, then across seeds
    half = stats.t.ppf(0.975, 2) * np.std(ratios, ddof=1) / np.sqrt(3)
    assert ours == f"{np.mean(ratios):.4g} ± {half:.2g} (n = 3)"
    assert per_seed == ", ".join(f"{r:.3g}" for r in ratios)
    ours, _ = across_seeds(OURS["noise-variance"]["reference trials at N(0, 0.01²), σ_ε,π = 0.01 controller"], s)
    assert ours.startswith("11 ± ")  # seeds' reference means 10, 11, 12
    best, _ = across_seeds(OURS["noise-variance"]["best controller at the largest σ"], s)
    assert best == "σ_ε,π = 0.01 (of the 3-seed mean costs; 3 of 3 seeds alone give the same)"
    # pooled per-seed views (no summary over all the seeds): the most common answer
    best, _ = across_seeds(OURS["noise-variance"]["best controller at the largest σ"], seed_views(s))
    assert best == "σ_ε,π = 0.01 (3 of 3 seeds)"
    # a range is a statement about the across-seed means: not the range of any one seed
    span, _ = across_seeds(lambda v: f"{min(r['mean'] for r in v['results']):.2f}", s)
    assert span.startswith(f"{min(r['mean'] for r in s['results']):.2f} (of the 3-seed mean costs")
    one, _ = across_seeds(OURS["noise-variance"]["best controller at the largest σ"], dict(s, results=rows(0.01, per)))
    assert one == "—"  # one controller: nothing to choose between


def test_report_gives_fig7_7_and_the_variance_trial_across_seeds():
    """A three-seed apilco-vs-pilco summary (made by hand): σ̂ of the variance trial alone, each
    curve's best and mean policy cost, and the paired 2 - 0 warm-start differences per seed."""
    from ros2_pilco.experiments.report import OURS, across_seeds

    def curve(warm, best, level):
        return {"warm_start": warm, "best_policy_cost": float(np.mean(best)), "best_policy_cost_per_seed": best,
                "mean_policy_cost": float(np.mean(level)), "mean_policy_cost_per_seed": level}

    pilco = {"mean": 20.0, "per_seed_mean": [19.0, 20.0, 21.0]}
    s = {"experiment": "apilco-vs-pilco", "seeds": [1, 2, 3],
         "fig7_6": [{"sigma": 0.02, "pilco": pilco, "apilco": None, "variance_trial_sigma_hat": 0.0201,
                     "variance_trial_sigma_hat_per_seed": [0.0199, 0.0201, 0.0203]}],
         "fig7_7": [curve(0, [12.0, 14.0, 16.0], [20.0, 25.0, 21.0]), curve(2, [11.0, 14.0, 14.0], [12.0, 15.0, 16.0])]}
    q = OURS["apilco-vs-pilco"]
    ours, per_seed = across_seeds(q["variance-trial σ̂ at true σ = 0.02"], s)
    assert ours.startswith("0.0201 ± ") and per_seed == "0.0199, 0.0201, 0.0203"
    ours, per_seed = across_seeds(q["Fig. 7-7 best policy cost, 2 minus 0 warm-start trials"], s)
    assert ours.startswith("-1 ± ") and per_seed == "-1, 0, -2"
    ours, per_seed = across_seeds(q["Fig. 7-7 mean cost of the policy trials, 2 minus 0 warm-start trials"], s)
    assert ours.startswith("-7.667 ± ") and per_seed == "-8, -10, -5"
    ours, per_seed = across_seeds(q["Fig. 7-7 mean cost of the policy trials, 0 warm-start trials"], s)
    assert ours.startswith("22 ± ") and per_seed == "20, 25, 21"
    assert across_seeds(q["Fig. 7-7 best policy cost, 1 warm-start trial"], s)[0] == "—"  # not run


def test_report_pools_the_seeds_of_one_study_kept_in_separate_directories(tmp_path):
    """Seeds 1-3 in one directory and seed 4 in another, same study settings: one row over four
    seeds. A run with other study parameters, or one that repeats a seed, stays a row of its own."""
    from scipy import stats

    from ros2_pilco.experiments.report import build_blocks

    quantity = "reference trials at N(0, 0.01²), σ_ε,π = 0.01 controller"
    settings = {"horizon": 40, "learning": {"max_trials": 10}}
    params = {"eval_trials": 50, "grid": [0.01]}

    def summary(seeds, means, **extra):
        s = {"experiment": "noise-variance", "scenario": "cartpole", "quick": False, "seeds": seeds,
             "parameters": dict(params), "settings": settings, "results": [],
             "reference": {"mean": float(np.mean(means)), "solved_fraction": 1.0,
                           "per_seed": [{"seed": k, "mean": m, "solved_fraction": 1.0} for k, m in zip(seeds, means)]}}
        s.update(extra)
        return s

    def write(name, s):
        d = tmp_path / name
        d.mkdir()
        (d / "noise-variance.json").write_text(json.dumps(s))
        return d

    a = write("a", summary([1, 2, 3], [7.0, 8.0, 9.5]))
    # seed 4, run later by a release that records one more setting (with the old default)
    b = write("b", summary([4], [6.5], settings={**settings, "learning": {"max_trials": 10, "policy_pad_points": 100}}))
    other = write("c", summary([5], [30.0], parameters={**params, "eval_trials": 10}))
    again = write("d", summary([3], [9.5]))

    def rows(*dirs):
        table = next(b for b in build_blocks(list(dirs), tmp_path) if b[0] == "table")
        return [r for r in table[2] if r[1] == quantity]

    (row,) = rows(a, b)
    vals = [7.0, 8.0, 9.5, 6.5]
    half = stats.t.ppf(0.975, 3) * np.std(vals, ddof=1) / 2
    assert row[2] == f"{np.mean(vals):.4g} ± {half:.2g} (n = 4)" and row[3] == "7, 8, 9.5, 6.5"
    assert str(a) in row[5] and str(b) in row[5] and "seeds 1–3" in row[5] and "seeds 4" in row[5]
    got = rows(a, b, other, again)
    assert len(got) == 3  # c: other evaluation settings; d: seed 3 again
    assert [r[2] for r in got[1:]] == ["30", "9.5"]
    assert row in got

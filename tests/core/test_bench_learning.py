"""`ros2-pilco bench --learning`: its figures from a run's trial records, and one real run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from ros2_pilco.bench_learning import figures, summary


def _rec(kind, steps, solved=False, model=0.0, policy=0.0, cost=10.0, elapsed=0.0):
    return {"kind": kind, "steps": steps, "solved": solved, "model_seconds": model, "policy_seconds": policy,
            "total_cost": cost, "elapsed_seconds": elapsed}


def test_figures_count_the_interaction_up_to_the_first_solved_trial_and_split_the_wall_time():
    records = [_rec("random", 40, elapsed=1.0), _rec("policy", 40, model=4.0, policy=20.0, cost=30.0, elapsed=30.0),
               _rec("policy", 40, True, model=5.0, policy=25.0, cost=8.0, elapsed=62.0),
               _rec("policy", 40, True, model=6.0, policy=30.0, cost=7.0, elapsed=100.0)]
    f = figures(records, 0.1, 100.0, {"model": 3.0, "policy": 12.0, "other": 1.0}, seed=3)
    assert f["solved"] and f["solved_at_policy_trial"] == 2 and f["policy_trials"] == 3
    assert f["interaction_seconds_to_solve"] == pytest.approx(12.0)  # 3 trials of 40 steps at dt = 0.1
    assert f["wall_seconds_to_solve"] == 62.0 and f["best_cost"] == 7.0
    # compilation is taken out of the phase it happened in; the parts add up to the wall time
    assert f["model_seconds"] == 12.0 and f["policy_seconds"] == 63.0 and f["compile_seconds"] == 16.0
    assert f["model_seconds"] + f["policy_seconds"] + f["compile_seconds"] + f["other_seconds"] == pytest.approx(100.0)

    unsolved = figures(records[:2], 0.1, 40.0, {"model": 0.0, "policy": 0.0, "other": 0.0}, seed=4)
    assert not unsolved["solved"] and unsolved["interaction_seconds_to_solve"] is None
    s = summary("x", [f, unsolved], None, cold=False)
    assert s["success_rate"] == 0.5 and s["wall_seconds_to_solve_median"] == 62.0
    assert sum(s["wall_split"].values()) == pytest.approx(1.0)


@pytest.mark.slow
def test_bench_learning_runs_seeded_learning_and_prints_its_figures(tmp_path):
    env = {**os.environ, "ROS2_PILCO_JAX_CACHE": str(tmp_path / "jax")}
    out = subprocess.run([sys.executable, "-m", "ros2_pilco.cli", "bench", "--learning", "--scenario", "second_order",
                          "--seeds", "1", "--trials", "2"], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(s) for s in out.stdout.splitlines() if s.startswith("{")]
    run, total = lines
    assert run["bench"] == "learning_run" and run["seed"] == 1 and run["solved"]
    assert run["compile_seconds"] > 0 and run["policy_seconds"] > 0 and run["model_seconds"] > 0
    assert total["bench"] == "learning" and total["success_rate"] == 1.0
    assert "success 1/1" in out.stdout

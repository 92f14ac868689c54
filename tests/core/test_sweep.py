"""`ros2-pilco sweep`: the grid, one learning run per (setting, seed), and its table and plot."""

import csv
import json

import pytest

from ros2_pilco.cli import main as cli_main
from ros2_pilco.experiments.sweep import parse_grid, points, split_values


def test_values_split_outside_brackets_and_the_grid_is_the_product():
    assert split_values("10,50,100") == ["10", "50", "100"]
    assert split_values("[1, 0],[0, 1]") == ["[1, 0]", "[0, 1]"]
    grid = parse_grid(["controller.num_basis=10,50", "controller.type=rbf,gp", "cost.weights=[1, 0]"])
    assert grid == {"controller.num_basis": [10, 50], "controller.type": ["rbf", "gp"], "cost.weights": [[1, 0]]}
    assert len(points(grid)) == 4 and points(grid)[1] == {"controller.num_basis": 10, "controller.type": "gp",
                                                          "cost.weights": [1, 0]}
    for bad in (["nokey"], ["a=1,,2"], ["a=[1,2"], ["a=1", "a=2"], []):
        with pytest.raises(ValueError):
            parse_grid(bad)


def test_a_bad_setting_is_rejected_before_any_learning(tmp_path, capsys):
    assert cli_main(["sweep", "second_order", "--set", "controller.num_basis=3,-1", "--out", str(tmp_path)]) == 2
    assert "num_basis" in capsys.readouterr().err
    assert not (tmp_path / "units").exists()


def test_sweep_learns_every_setting_and_seed_and_tabulates_success(tmp_path):
    out = tmp_path / "sw"
    args = ["sweep", "second_order", "--set", "learning.policy_iters=3,6", "--seeds", "0", "1", "--trials", "1",
            "--fix", "learning.gp_train_iters=10",
            "--fix", "learning.gp_restarts=0", "--out", str(out)]
    assert cli_main(args) == 0
    s = json.loads((out / "sweep.json").read_text())
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(s["points"]) == 2 and len(rows) == 4 and s["cache"]["computed"] == 4
    assert [p["point"] for p in s["points"]] == [{"learning.policy_iters": 3}, {"learning.policy_iters": 6}]
    for p in s["points"]:
        runs = p["per_seed"]
        assert [r["seed"] for r in runs] == [0, 1]
        assert p["solved"] == sum(r["solved"] for r in runs) and p["success_rate"] == p["solved"] / 2
        assert p["best_cost"] == pytest.approx(sum(r["best_cost"] for r in runs) / 2)
        for r in runs:  # one random trial, then one policy trial (--trials 1)
            assert r["kinds"] == ["random", "policy"] and r["best_cost"] == r["costs"][1]
            if r["solved"]:  # solved at trial 1: two trials of 4 s of interaction
                assert r["interaction_seconds_to_solve"] == pytest.approx(2 * 4.0)
    assert (out / "sweep.png").stat().st_size > 1000
    assert cli_main(args) == 0  # a rerun reads every run back
    again = json.loads((out / "sweep.json").read_text())
    assert again["cache"]["computed"] == 0 and again["cache"]["reused"] == 4 and again["points"] == s["points"]

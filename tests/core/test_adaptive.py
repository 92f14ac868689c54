"""A-PILCO offline on the second-order system: detection, variance trial, relearning."""

import json
import re

import pytest

from ros2_pilco.cli import main as cli_main


@pytest.mark.slow
def test_noise_step_is_detected_estimated_and_relearned(tmp_path, capsys):
    out = tmp_path / "adapt"
    code = cli_main(["adapt", "--scenario", "second_order", "--set", "learning.policy_iters=30", "--seed", "2",
                     "--learn-trials", "2", "--relearn-trials", "2", "--operate", "30", "--schedule",
                     "0.01,10:0.04", "--eval-trials", "4", "--out", str(out)])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["triggered"]
    # no false trigger before the step, detection within about one window (N = 30 samples = 3 s)
    assert 10.0 <= s["trigger_time"] <= 10.0 + 3.5
    assert s["sigma_hat"] == pytest.approx(0.04, rel=0.10)
    kinds = [t["kind"] for t in s["trials"]]
    i = kinds.index("warm_start")  # relearning starts with the old controller (Section 7-3), then learns
    assert kinds[i + 1:i + 3] == ["policy", "policy"]
    relearning = [t for t in s["trials"][i:] if t["kind"] != "operate"]
    assert all(t["sigma_pi"] == pytest.approx(s["sigma_hat"]) for t in relearning)
    # operation goes on with the handed-over policy: a new one (sigma_pi = sigma_hat), or the
    # old one (its own sigma_pi) if no new policy beat its warm-start cost (handover_index)
    end = next(e for e in s["events"] if e["event"] == "relearn_end")
    after = [t for t in s["trials"][i:] if t["kind"] == "operate"]
    expected = s["sigma_hat"] if end["handover_trial"] is not None else s["trials"][0]["sigma_pi"]
    assert after and all(t["sigma_pi"] == pytest.approx(expected) for t in after)
    assert s["comparison"]["trials"] == 4 and len(s["comparison"]["new_policy_costs"]) == 4
    for name in ("sigma_tracking.png", "chi2.png", "cost_over_time.png"):
        assert (out / name).stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "trigger at t =" in printed and re.search(r"\[variance\s*\].* sigma_hat 0\.0\d+", printed), printed


@pytest.mark.parametrize("keep", [False, True])
def test_keep_data_trains_the_relearning_model_on_the_earlier_trials_too(tmp_path, keep):
    out = tmp_path / "adapt"
    code = cli_main(["adapt", "--scenario", "second_order", "--seed", "2", "--learn-trials", "1",
                     "--relearn-trials", "1", "--operate", "20", "--schedule", "0.01,10:0.04", "--eval-trials", "2",
                     "--out", str(out), "--set", "learning.policy_iters=5", "--set", "learning.gp_train_iters=20",
                     "--set", f"apilco.keep_data={str(keep).lower()}"])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["triggered"]
    kinds = [t["kind"] for t in s["trials"]]
    first_warm = kinds.index("warm_start")
    old = [t for t in s["trials"] if t.get("session") == 1]  # the first session's trials: its data
    old_n = old[-1]["data_points"]
    assert len(old) >= 2 and old_n == 40 * len(old)  # operation is not learning data
    assert s["trials"][first_warm]["data_points"] == (old_n if keep else 0) + 40

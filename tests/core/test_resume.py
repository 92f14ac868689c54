"""`ros2-pilco learn --resume`: an interrupted offline run continues from its journal and artefacts."""

import json
import os
import re
import signal
import subprocess
import sys
import zlib

import numpy as np
import pytest

from ros2_pilco.cli import main as cli_main
from ros2_pilco.core.config.scenario import load_scenario
from ros2_pilco.core.learning.offline import TRIAL_JOURNAL, changed_settings, run_learning
from ros2_pilco.core.storage.persistence import DirectoryLock, Journal, load_dataset, save_dataset

# a cheap second-order run: 40-step trials, short GP and policy optimisation
FAST = ["learning.policy_iters=5", "learning.gp_train_iters=20", "learning.gp_restarts=0"]


def fast_scenario(*extra: str):
    return load_scenario("second_order").with_overrides(dict(kv.split("=", 1) for kv in (*FAST, *extra)))


def learn_args(out, *extra: str) -> list[str]:
    args = ["learn", "--scenario", "second_order", "--seed", "4", "--out", str(out)]
    for kv in FAST:
        args += ["--set", kv]
    return args + list(extra)


def interrupt_after(n_lines: int):
    """A progress callback that raises KeyboardInterrupt on its n-th trial line (as Ctrl-C would)."""
    seen = []

    def progress(line: str) -> None:
        if line.startswith("trial"):
            seen.append(line)
            if len(seen) == n_lines:
                raise KeyboardInterrupt

    return progress


def test_an_interrupted_run_resumes_where_it_stopped_and_keeps_its_trials(tmp_path, capsys):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):  # stopped right after trial 1 was recorded
        run_learning(fast_scenario(), seed=4, trials=3, out=out, progress=interrupt_after(2))
    before = Journal(out / TRIAL_JOURNAL).replay()
    assert [r["trial"] for r in before] == [0, 1] and [r["kind"] for r in before] == ["random", "policy"]
    assert not (out / "summary.json").exists()

    assert cli_main(learn_args(out, "--trials", "3", "--resume")) == 0
    printed = capsys.readouterr().out
    assert "2 trials done, data 80" in printed
    assert len(re.findall(r"\[policy\s*\]", printed)) == 2  # only the two missing policy trials ran
    summary = json.loads((out / "summary.json").read_text())
    assert [r["trial"] for r in summary["trials"]] == [0, 1, 2, 3]
    assert summary["trials"][:2] == before  # the earlier records are kept as they were
    assert summary["wall_seconds"] >= before[-1]["elapsed_seconds"]
    data, _ = load_dataset(out / "dataset.npz")
    assert data.num_trials == 4 and data.n == 4 * 40
    assert len(Journal(out / TRIAL_JOURNAL).replay()) == 4
    # the resumed session learned from all the data: the run still reaches the target
    assert summary["costs"][-1] < summary["costs"][0] / 2


def test_resume_adds_trials_to_a_finished_run_and_runs_none_when_it_is_complete(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli_main(learn_args(out, "--trials", "1")) == 0
    assert cli_main(learn_args(out, "--trials", "1", "--resume")) == 0  # complete: nothing to run
    assert len(re.findall(r"\[policy\s*\]", capsys.readouterr().out)) == 1
    assert len(json.loads((out / "summary.json").read_text())["trials"]) == 2
    assert cli_main(learn_args(out, "--trials", "2", "--resume")) == 0
    assert len(re.findall(r"\[policy\s*\]", capsys.readouterr().out)) == 1
    assert [r["kind"] for r in json.loads((out / "summary.json").read_text())["trials"]] == ["random", "policy",
                                                                                              "policy"]


def test_a_new_run_in_the_same_directory_replaces_the_journal(tmp_path):
    out = tmp_path / "run"
    run_learning(fast_scenario(), seed=4, trials=2, out=out)
    run_learning(fast_scenario(), seed=4, trials=1, out=out)
    assert [r["trial"] for r in Journal(out / TRIAL_JOURNAL).replay()] == [0, 1]


def test_a_trial_saved_but_not_journalled_is_dropped_on_resume(tmp_path, caplog):
    out = tmp_path / "run"
    run_learning(fast_scenario(), seed=4, trials=1, out=out)
    # a crash between saving the dataset and appending the journal record leaves an extra trial
    data, meta = load_dataset(out / "dataset.npz")
    data.add_trial(np.full((41, 2), 7.0), np.zeros((40, 1)))
    save_dataset(out / "dataset.npz", data, meta)
    summary = run_learning(fast_scenario(), seed=4, trials=2, out=out, resume=True)
    assert "dropping 1 trial(s)" in caplog.text
    assert len(summary["trials"]) == 3
    data, _ = load_dataset(out / "dataset.npz")
    assert data.num_trials == 3 and not np.any(data.transitions().y_prev == 7.0)


def _drop_recorded_setting(out, key: str) -> None:
    """Rewrite the run's journal header as a version without ``learning.<key>`` wrote it."""
    lines = (out / TRIAL_JOURNAL).read_bytes().splitlines()
    head = json.loads(lines[0].split(b" ", 1)[1])
    del head["meta"]["settings"]["learning"][key]
    body = json.dumps(head).encode()
    (out / TRIAL_JOURNAL).write_bytes(b"\n".join([b"%08x %s" % (zlib.crc32(body), body), *lines[1:]]) + b"\n")


def test_resume_rejects_another_seed_other_settings_and_a_directory_without_a_journal(tmp_path, capsys):
    out = tmp_path / "run"
    run_learning(fast_scenario(), seed=4, trials=1, out=out)
    args = learn_args(out, "--trials", "2", "--resume")
    assert cli_main([*args[:4], "5", *args[5:]]) == 2
    assert "seed 4, not 5" in capsys.readouterr().err
    assert cli_main([*args, "--set", "horizon=30"]) == 2
    assert "horizon" in capsys.readouterr().err
    assert cli_main([*args, "--set", "learning.policy_iters=6"]) == 2
    assert "learning.policy_iters" in capsys.readouterr().err
    # how long the run goes on may change
    assert cli_main([*args, "--set", "learning.stop_when_solved=true"]) == 0
    capsys.readouterr()
    assert cli_main(learn_args(tmp_path / "empty", "--resume")) == 2
    assert "nothing to resume" in capsys.readouterr().err
    # a run journalled by an earlier version, whose settings lack a setting added since with the
    # default that keeps the earlier behaviour (scenario.NEUTRAL_DEFAULTS), resumes as it ran
    _drop_recorded_setting(out, "policy_optimizer")
    assert cli_main(args) == 0
    capsys.readouterr()
    assert cli_main([*args, "--set", "learning.policy_optimizer=minimize"]) == 2
    assert "learning.policy_optimizer" in capsys.readouterr().err
    # ... and one whose settings lack a key this version has
    _drop_recorded_setting(out, "stall_explore_above")
    assert cli_main(args) == 2
    assert "learning.stall_explore_above: not in the run's settings; an earlier version" in capsys.readouterr().err


def test_a_second_writer_on_the_same_directory_fails_at_once_and_a_dead_one_frees_it(tmp_path, capsys):
    out = tmp_path / "run"
    with DirectoryLock(out):
        assert cli_main(learn_args(out, "--trials", "1")) == 2
        err = capsys.readouterr().err
        assert f"in use by another writer (pid {os.getpid()})" in err
    assert not (out / TRIAL_JOURNAL).exists()  # the refused run wrote nothing
    # a writer killed with SIGKILL leaves no stale lock
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; "
                               "from ros2_pilco.core.storage.persistence import DirectoryLock; "
                               "l = DirectoryLock(sys.argv[1]); print('locked', flush=True); "
                               "time.sleep(60)", str(out)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    with pytest.raises(ValueError, match=f"pid {holder.pid}"):
        DirectoryLock(out)
    holder.kill()
    holder.wait()
    DirectoryLock(out).release()


def test_ctrl_c_stops_learn_with_its_trials_on_disk_and_resume_finishes_the_run(tmp_path):
    out = tmp_path / "run"
    # SIGINT as a terminal delivers it: the child turns it back into KeyboardInterrupt, which
    # Python does not do when it starts with SIGINT ignored (a shell's background job)
    cmd = [sys.executable, "-c", "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
           "from ros2_pilco.cli import main; sys.exit(main(sys.argv[1:]))", *learn_args(out, "--trials", "5")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("trial  2"):
            proc.send_signal(signal.SIGINT)
            break
    rest, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "continue with the same command and --resume" in err
    done = Journal(out / TRIAL_JOURNAL).replay()
    assert 3 <= len(done) < 6 and not (out / "summary.json").exists()
    assert all(f"trial {r['trial']:2d}" in "".join(lines) + rest for r in done)  # every printed trial is kept
    resumed = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [r["trial"] for r in summary["trials"]] == list(range(6))
    assert summary["trials"][:len(done)] == done


def test_changed_settings_names_full_paths_and_allows_only_the_resumable_ones():
    before = {"name": "a", "description": "x", "learning": {"max_trials": 5, "policy_iters": 10},
              "plant": {"params": {"l": 0.5}, "learning": {"max_trials": 1}}}
    now = {"name": "a", "description": "y", "learning": {"max_trials": 9, "policy_iters": 11},
           "plant": {"params": {"l": 0.6}, "learning": {"max_trials": 2}}, "extra": 1}
    assert changed_settings(before, now) == ["extra", "learning.policy_iters", "plant.learning.max_trials",
                                             "plant.params.l"]
    assert changed_settings(before, before) == []

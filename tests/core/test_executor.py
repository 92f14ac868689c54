"""The executors and the unit store: one file per unit, dependencies run once, claims shared
between drivers, lost workers rerun, and the across-seed interval."""

import json
import math
import os
import threading
import time

import numpy as np
import pytest
from scipy import stats

from ros2_pilco.core.storage.persistence import FileClaim
from ros2_pilco.experiments.executor import (
    ProcessExecutor,
    Task,
    UnitStore,
    WorkerLost,
    ci95,
    import_legacy_cache,
    make_executor,
    run_tasks,
)


def base_value(n, log_dir=None):
    """A dependency: records each call in log_dir, so a test can count how often it ran."""
    if log_dir:
        with open(os.path.join(log_dir, f"base-{os.getpid()}-{time.monotonic_ns()}"), "w"):
            pass
    return {"n": n, "x": np.arange(n) * 0.5}


def add(k, base):
    return {"k": k, "sum": float(np.sum(base["x"])) + k, "nan": float("nan")}


def die_once(marker, value):
    """Kills its worker process the first time (marker file absent), then returns value."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return {"value": value, "pid": os.getpid()}


def slow(value, seconds):
    time.sleep(seconds)
    return value


def _tasks(log_dir=None, n=4):
    return [Task("base", base_value, (n, log_dir)), *(Task(f"add/{k}", add, (k,), deps={"base": "base"})
                                                      for k in range(3))]


def test_units_are_files_with_their_key_and_a_dependency_runs_once(tmp_path):
    log_dir = tmp_path / "calls"
    log_dir.mkdir()
    res = run_tasks(_tasks(str(log_dir)), tmp_path / "out", progress=lambda s: None)
    assert len(list(log_dir.iterdir())) == 1 and res.stats.computed == 4
    assert res["add/2"] == {"k": 2, "sum": 0.5 * 6 + 2, "nan": None}  # stored as JSON: NaN -> null
    store = UnitStore(tmp_path / "out")
    doc = json.loads(store.path("add/2").read_text())
    assert doc["key"] == "add/2" and doc["value"] == res["add/2"]
    assert not [p for p in (tmp_path / "out" / "units").iterdir() if p.name.endswith(".tmp")]
    again = run_tasks(_tasks(str(log_dir)), tmp_path / "out", progress=lambda s: None)  # resumes: nothing new
    assert again.stats.computed == 0 and again.stats.reused == 4 and again.values == res.values
    assert len(list(log_dir.iterdir())) == 1
    assert again.how == {k: "reused" for k in res.values} and set(res.how.values()) == {"computed"}


def test_a_progress_display_is_told_the_units_done_and_the_time_left(tmp_path):
    import io

    from ros2_pilco.terminal import UnitsDisplay

    class Display(UnitsDisplay):
        def __init__(self):
            super().__init__(io.StringIO(), tty=True)
            self.told, self.lines = [], []

        def __call__(self, line):
            self.lines.append(line)

        def units(self, done, total, seconds_left):
            self.told.append((done, total, seconds_left))
            super().units(done, total, seconds_left)

    display = Display()
    run_tasks(_tasks(), tmp_path / "out", progress=display)
    assert [(d, t) for d, t, _ in display.told] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert all(s >= 0 for _, _, s in display.told) and display.told[-1][2] == 0.0
    assert len(display.lines) == 4 and "4/4 units done" in display.lines[-1]
    assert "4/4" in display.stream.getvalue() and "ETA 0s" in display.stream.getvalue()  # the bar
    display.close()
    quiet = UnitsDisplay(io.StringIO(), tty=False)  # not a terminal: the lines only, no bar
    quiet.units(1, 4, 30.0)
    assert quiet.bar is None and quiet.stream.getvalue() == ""


def test_a_unit_claimed_by_another_driver_is_waited_for_not_computed(tmp_path):
    out = tmp_path / "out"
    store = UnitStore(out)
    claim = FileClaim.take(store.claim_path("add/1"))  # "another driver" holds add/1
    assert claim is not None and FileClaim.take(store.claim_path("add/1")) is None

    def other_driver():
        time.sleep(1.0)
        store.save("add/1", {"k": 1, "sum": -1.0, "nan": None})  # its result (different, to tell)
        claim.release()

    t = threading.Thread(target=other_driver)
    t.start()
    res = run_tasks(_tasks(), out, progress=lambda s: None, poll_seconds=0.1)
    t.join()
    assert res["add/1"]["sum"] == -1.0 and res.how["add/1"] == "elsewhere"
    assert res.stats.computed == 3 and res.stats.elsewhere == 1


def test_tasks_with_one_key_must_be_the_same_and_dependencies_must_exist(tmp_path):
    with pytest.raises(ValueError, match="share the key"):
        run_tasks([Task("a", add, (1,)), Task("a", base_value, (1,))], tmp_path)
    with pytest.raises(ValueError, match="depends on 'nope'"):
        run_tasks([Task("a", add, (1,), deps={"base": "nope"})], tmp_path)
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("threads")
    with pytest.raises(ValueError, match="--ray-address needs --executor ray"):
        make_executor("local", ray_address="127.0.0.1:6379")


def test_process_workers_give_the_local_results_and_a_lost_worker_is_rerun(tmp_path):
    local = run_tasks(_tasks(), tmp_path / "local", progress=lambda s: None)
    ex = ProcessExecutor(2)
    try:
        lines = []
        tasks = _tasks() + [Task("dies", die_once, (str(tmp_path / "marker"), 7)), Task("slow", slow, (1, 0.5))]
        res = run_tasks(tasks, tmp_path / "procs", ex, progress=lines.append)
    finally:
        ex.close()
    assert {k: res[k] for k in local.values} == local.values
    assert res["dies"]["value"] == 7 and res["dies"]["pid"] != os.getpid() and res["slow"] == 1
    assert res.stats.retried >= 1 and any("running it again" in s for s in lines)


def test_a_worker_death_seen_first_by_submit_loses_only_the_tasks_in_the_dead_pool(tmp_path):
    ex = ProcessExecutor(1)
    try:
        died = ex.submit(Task("dies", die_once, (str(tmp_path / "marker"), 7)), {})
        deadline = time.monotonic() + 60
        while not died.done():  # the pool knows it is broken; nothing has asked it for results yet
            assert time.monotonic() < deadline, "the worker's death was not noticed"
            time.sleep(0.05)
        after = ex.submit(Task("add/1", add, (1,)), {"base": base_value(4)})  # a new pool takes it
        outcomes = {}
        while len(outcomes) < 2 and time.monotonic() < deadline:
            outcomes.update({handle: (value, exc) for handle, value, exc in ex.wait(5.0)})
    finally:
        ex.close()
    assert isinstance(outcomes[died][1], WorkerLost)
    assert outcomes[after][1] is None and outcomes[after][0]["sum"] == 4.0


def test_legacy_whole_file_cache_is_imported_as_unit_files(tmp_path):
    legacy = tmp_path / "study.cache.json"
    legacy.write_text(json.dumps({"format": 1, "invocations": 2, "units": {"a/1": {"mean": 1.5}}}))
    assert import_legacy_cache(legacy, tmp_path, "study/") == 1
    assert UnitStore(tmp_path).load("study/a/1") == {"mean": 1.5}
    assert import_legacy_cache(legacy, tmp_path, "study/") == 0  # once


def test_ci95_is_the_t_interval_of_the_per_seed_values():
    v = [7.9, 15.4, 9.1, 11.0, 8.2]
    c = ci95(v)
    lo, hi = stats.t.interval(0.95, len(v) - 1, loc=np.mean(v), scale=stats.sem(v))
    assert c["n"] == 5 and c["mean"] == pytest.approx(np.mean(v))
    assert c["ci95"] == pytest.approx((hi - lo) / 2, rel=1e-12)
    assert ci95([3.0]) == {"mean": 3.0, "ci95": None, "n": 1}
    assert ci95([None, float("nan")])["n"] == 0 and not math.isnan(ci95([1.0, 2.0])["ci95"])

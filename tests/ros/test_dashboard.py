"""`ros2-pilco launch --dashboard` in a real headless browser: the page loads, shows a running lockstep
system's data arriving (samples, the cart-pole, trial costs, chi-squared points, events) and a
screenshot is saved (tmp dir and test-artifacts/dashboard.png)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import time
from pathlib import Path

import pytest
from ros2_pilco_msgs.msg import LearnerStatus

from tests.ros.browser import Browser, find_browser
from tests.ros.harness import wait_until
from tests.ros.node_helpers import NS, write_scenario

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("ROS2_PILCO_TEST_ARTIFACTS", ROOT / "test-artifacts"))


def test_the_dashboard_shows_a_running_system_in_a_headless_browser(ros, tmp_path):
    exe = find_browser()
    if exe is None:
        pytest.skip("no chromium on this machine and none could be installed (scripts/setup installs Debian's "
                    "chromium with apt where apt works as root)")
    scn = write_scenario(tmp_path, name="dash", horizon=30, **{"learning.policy_iters": 5, "learning.gp_restarts": 0,
                                                               "controller.num_basis": 20})
    status = ros.subscribe(LearnerStatus, f"{NS}/learner/status", 1000)
    launch = ros.start("launch", "ros2-pilco", "launch", "--scenario", str(scn), "--lockstep", "--lockstep-rate", "20",
                       "--dashboard", "0", "--data-dir", str(tmp_path / "data"), "--param", "learner:max_trials=1",
                       "--param", "learner:status_period=0.2", "--param", "monitor:retrain.enabled=false")
    url = wait_until(lambda: (re.findall(r"dashboard at (http://localhost:\d+/)", launch.output()) or [None])[0], 60,
                     "the dashboard's address")
    browser = Browser(exe, tmp_path / "chromium-profile")
    try:
        browser.navigate(url)
        js = browser.evaluate
        wait_until(lambda: js("document.getElementById('connection')?.textContent") == "live", 30, "page connected")
        first = wait_until(lambda: int(js("document.getElementById('samples').textContent") or 0), 60, "samples")
        wait_until(lambda: int(js("document.getElementById('samples').textContent")) > first + 10, 60,
                   "the sample count growing")
        assert "cart_slider" in js("document.getElementById('joints').textContent")
        assert js("document.getElementById('plant-name').textContent") == "cartpole"
        # the learner's phases, then its trials with costs
        phases = set()
        wait_until(lambda: phases.add(js("document.getElementById('phase').textContent")) or
                   "operating" in phases, 300, "the page to show the learner operating")
        assert phases & {"random trial", "training model", "optimising policy", "policy trial"}, phases
        assert status.last().phase == "operating"
        assert js("S.trials.length") == len(status.last().trial_costs) == 2
        assert re.match(r"2 trials: #1 \w+ [\d.]+, #2 policy [\d.]+", js("document.getElementById('trial-count')"
                                                                           ".textContent"))
        assert js("S.trials[1].predicted_cost") is not None
        # chi-squared points drawn once the monitor's window is full
        wait_until(lambda: js("S.chi2.filter(c => c).length") >= 20, 120, "chi-squared points on the page")
        assert js("plots.chi2.data[1].filter(v => v !== null).length") >= 20
        assert js("plots.chi2.series.length") == 1 + 4 + 2  # x, chi2 per state, bounds
        events = js("document.getElementById('events').textContent")
        assert "handover" in events, events
        n1 = js("S.t.length")
        time.sleep(1.0)
        assert js("S.t.length") > n1, "new monitor points keep arriving"
        latency = js("dashboardStats.medianLatency")
        frames = js("dashboardStats.frames")
        assert latency is not None and frames > 20
        print(f"dashboard: {frames} frames, median update latency (published -> drawn) {latency:.0f} ms")
        shot = browser.screenshot(tmp_path / "dashboard.png")
        assert shot.stat().st_size > 20000
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, ARTIFACTS / "dashboard.png")
    finally:
        browser.close()
    assert launch.stop(signal.SIGINT, timeout=60) == 0, launch.output()[-3000:]
    assert "[launch] dashboard stopped (code 0)" in launch.output()

"""A quick study run by two local drivers on one --out at once, and through a real Ray cluster
on this machine (a head node on loopback with 2 worker CPUs) while one of its worker processes
is killed: every unit runs, none twice, none lost, and the results are the local executor's."""

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

# the quick study with short policy searches (the tests compare runs, not costs): 1 learned
# controller, 4 PILCO evaluations, 4 variance trials, 1 relearning session, 2 Fig. 7-7 curves
STUDY = ["experiment", "apilco-vs-pilco", "--quick", "--seeds", "3", "--warm-starts", "0", "2",
         "--set", "learning.policy_iters=15", "--set", "learning.gp_train_iters=20"]
TASKS = 12


def _env(jax_cache):
    env = dict(os.environ, ROS2_PILCO_JAX_CACHE=str(jax_cache), PYTHONUNBUFFERED="1", RAY_COLOR_PREFIX="0")
    return env


def _cli(args):
    return [sys.executable, "-m", "ros2_pilco.cli", *args]


def _units(out):
    """{key: value} of the unit files, and the learned controllers' file contents."""
    units = {}
    for p in (out / "units").glob("*.json"):
        doc = json.loads(p.read_text())
        units[doc["key"]] = doc["value"]
    ctrl = {d.name: {f.name: f.read_bytes() for f in d.iterdir() if f.suffix == ".npz"}
            for d in (out / "policies").iterdir() if d.is_dir() and not d.name.startswith(".")}
    return units, ctrl


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("jax_cache")


@pytest.fixture(scope="module")
def two_drivers(tmp_path_factory, jax_cache):
    """Two `ros2-pilco experiment ... --executor local` processes started together on one --out."""
    out = tmp_path_factory.mktemp("shared_out")
    procs = [subprocess.Popen(_cli([*STUDY, "--out", str(out)]), env=_env(jax_cache), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    logs = [p.communicate(timeout=900)[0] for p in procs]
    return out, procs, logs


def test_two_local_drivers_on_one_out_lose_nothing_and_compute_nothing_twice(two_drivers):
    out, procs, logs = two_drivers
    assert [p.returncode for p in procs] == [0, 0], logs
    summary = json.loads((out / "apilco-vs-pilco.json").read_text())
    units, ctrl = _units(out)
    assert len(units) == TASKS - 1 and len(ctrl) == 1
    counts = []
    for log in logs:  # "N units computed, M reused from earlier runs, K by other drivers"
        line = next(ln for ln in log.splitlines() if ln.startswith("apilco-vs-pilco: "))
        counts.append([int(w) for w in line.replace(",", " ").split() if w.isdigit()][:3])
    assert sum(c[0] for c in counts) == TASKS, counts  # each unit computed by exactly one driver
    assert all(sum(c) == TASKS for c in counts), counts  # each driver has every result
    assert all(c[0] > 0 for c in counts), counts  # and both did work
    assert len(summary["fig7_6"]) == 4 and len(summary["fig7_7"]) == 2


# ------------------------------------------------------------------ Ray
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _ppid(pid):
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def _pids():
    return [int(p) for p in os.listdir("/proc") if p.isdigit()]


class LocalRayCluster:
    """`ray start --head` on 127.0.0.1 with its own temp dir (so its processes are ours to find and
    stop by pid), inside a network namespace holding only loopback where this machine allows one."""

    def __init__(self, cpus=2, object_store_mb=200):
        ray_bin = shutil.which("ray", path=os.path.dirname(sys.executable))
        if ray_bin is None:
            if os.environ.get("CI"):  # scripts/test installs the 'cluster' extra: CI must run this
                pytest.fail("ray is not installed (the 'cluster' extra)")
            pytest.skip("ray is not installed (the 'cluster' extra)")
        self.temp = tempfile.mkdtemp(prefix="rp_ray_", dir="/tmp")  # short: Ray's socket paths
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.token = secrets.token_hex(32)
        self.netns_holder = None
        if (shutil.which("unshare") and shutil.which("nsenter") and shutil.which("ip")
                and subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0):
            self.netns_holder = subprocess.Popen(["unshare", "-n", "sh", "-c", "ip link set lo up && exec sleep 3600"])
            time.sleep(0.5)
        cmd = [ray_bin, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={self.port}",
               f"--num-cpus={cpus}", "--include-dashboard=false", f"--object-store-memory={object_store_mb * 10**6}",
               f"--temp-dir={self.temp}", "--disable-usage-stats"]
        r = subprocess.run(self.wrap(cmd), capture_output=True, text=True, timeout=120, env=self.env())
        if r.returncode != 0:
            self.stop()
            raise RuntimeError(f"ray start failed: {r.stdout}\n{r.stderr}")

    def env(self, base=None):
        """The environment of the cluster and its drivers: this cluster's own token (not the
        user's ~/.ray/auth_token), no usage statistics."""
        return dict(base or os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="token",
                    RAY_AUTH_TOKEN=self.token)

    def wrap(self, cmd):
        """``cmd`` run in the cluster's network namespace (if it has one)."""
        if self.netns_holder is None:
            return cmd
        return ["nsenter", f"--net=/proc/{self.netns_holder.pid}/ns/net", "--", *cmd]

    def processes(self):
        """pids of this cluster's processes: those naming its temp dir, and their children."""
        own = {p for p in _pids() if self.temp in _cmdline(p)}
        return own | {p for p in _pids() if _ppid(p) in own}

    def workers_running_units(self):
        return [p for p in self.processes() if _cmdline(p).startswith("ray::unit:")]

    def stop(self):
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 2.0)):
            pids = self.processes()
            for p in pids:
                try:
                    os.kill(p, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and self.processes():
                time.sleep(0.2)
        if self.netns_holder is not None:
            self.netns_holder.kill()
            self.netns_holder.wait()
        shutil.rmtree(self.temp, ignore_errors=True)


@pytest.fixture(scope="module")
def ray_cluster():
    cluster = LocalRayCluster()
    yield cluster
    cluster.stop()


def test_a_study_on_a_ray_cluster_survives_a_killed_worker_and_equals_the_local_run(
        ray_cluster, two_drivers, tmp_path, jax_cache):
    local_out = two_drivers[0]
    out = tmp_path / "ray_out"
    cmd = ray_cluster.wrap(_cli([*STUDY, "--out", str(out), "--executor", "ray",
                                 "--ray-address", ray_cluster.address]))
    log_path = tmp_path / "driver.log"
    with open(log_path, "w") as log:
        driver = subprocess.Popen(cmd, env=ray_cluster.env(_env(jax_cache)), stdout=log, stderr=subprocess.STDOUT)
        killed = None
        deadline = time.monotonic() + 600
        while driver.poll() is None and time.monotonic() < deadline:
            done = len(list((out / "units").glob("*.json"))) if (out / "units").exists() else 0
            if killed is None and done >= 2:  # the controller is learned, evaluations are under way
                busy = [p for p in ray_cluster.workers_running_units()
                        if "relearning" in _cmdline(p) or "curve" in _cmdline(p)]
                if busy:
                    killed = (busy[0], _cmdline(busy[0]))
                    os.kill(busy[0], signal.SIGKILL)
            time.sleep(0.2)
        if driver.poll() is None:
            driver.kill()
        driver.wait()
    text = log_path.read_text()
    assert driver.returncode == 0, text[-3000:]
    assert killed is not None, "no worker was running a long unit to kill"
    assert killed[0] not in ray_cluster.processes()  # it is gone; its unit ran again elsewhere
    units, ctrl = _units(out)
    local_units, local_ctrl = _units(local_out)
    assert len(units) == TASKS - 1 and set(units) == set(local_units)
    assert units == local_units  # every unit's result equals the local executor's, bit for bit
    assert ctrl == local_ctrl  # and so does the learned controller
    s = json.loads((out / "apilco-vs-pilco.json").read_text())
    assert s["cache"]["executor"] == "ray" and s["cache"]["computed"] == TASKS

"""Units of work of a study, one result file each, run by a local, multi-process or Ray executor.

A study describes its work as :class:`Task` s: one learned controller, one evaluation
setting, one relearning session. A task is keyed by the content hash of what it computes
(settings, seed, procedure), and its function derives every random number from that key's
inputs, never from the order tasks run in, so a task gives the same result on any executor,
worker or host.

:func:`run_tasks` hands the tasks to an executor and keeps, in the study's ``--out``:

* one file per finished unit, ``units/<hash>.json`` (the key is inside), and one
  directory per learned controller, ``policies/<tag>/`` (``learn.json`` last, as the mark
  that it is complete); every file is written atomically (temporary file, fsync, rename),
  by the driver only, so workers on many hosts never write into ``--out``;
* a claim (``flock`` on ``.claims/<hash>.lock``) on every unit while it is computed: a
  second driver on the same ``--out`` (two ``local`` runs at once, a second machine on a
  shared disk) leaves it to the first and picks the result up when it appears, and the
  kernel drops the claim of a driver that dies. An interrupted study resumes from the
  files that exist.

A task that others depend on (the learned controller several evaluations share) runs once;
the dependants are handed out when its result is there. The executors:

* ``local`` (default): every task in this process, one after another;
* ``processes``: ``--jobs`` worker processes on this machine;
* ``ray``: the tasks of a Ray cluster (``--ray-address``, or a private one-machine cluster
  with ``--jobs`` CPUs). A worker that dies has its task rerun elsewhere.

Workers run with one BLAS thread each (:data:`WORKER_ENV`) and JAX's compilation cache on
their own host (:func:`ros2_pilco.core.backend.compilation_cache_dir`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from ros2_pilco.core.storage.persistence import FileClaim, atomic_write_bytes

log = logging.getLogger(__name__)

EXECUTORS = ("local", "processes", "ray")
UNIT_FORMAT = "ros2_pilco.unit"
UNIT_VERSION = 1
# BLAS/OpenMP thread pools of numpy and scipy: one per worker, so N workers use N cores
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
MAX_ATTEMPTS = 3  # runs of a task whose worker died (lost process or node) before the study fails
Progress = Callable[[str], None]


def one_thread_per_worker() -> None:
    """Set :data:`WORKER_ENV` in this process's environment (unless the user set them), for the
    worker processes it starts and, before numpy is imported, for itself."""
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(*args, **kwargs, **{name: result of deps[name]})``.

    ``fn`` is a module-level function (workers import it by name). ``kind`` says how the
    result is kept: ``unit`` (JSON data, ``units/<hash>.json``) or ``controller`` (the file
    bundle of a learned controller, ``policies/<key>/``; the key is its tag). With
    ``progress`` the function also gets ``progress=`` (lines printed by the worker).
    """

    key: str
    fn: Callable[..., Any]
    args: tuple = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    deps: Mapping[str, str] = field(default_factory=dict)
    kind: str = "unit"
    label: str = ""
    progress: bool = False


# ------------------------------------------------------------------ stores
def key_hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()[:24]


def json_roundtrip(value: Any) -> Any:
    """The value as a unit file holds it (plain JSON; NaN/inf as None), so a result computed
    now and one read back later are the same data."""
    from ros2_pilco.experiments.common import jsonable

    return json.loads(json.dumps(jsonable(value), allow_nan=False))


class UnitStore:
    """``<out>/units/<hash>.json``: ``{"format", "version", "key", "value"}``."""

    def __init__(self, out: Path) -> None:
        self.dir = out / "units"

    def path(self, key: str) -> Path:
        return self.dir / f"{key_hash(key)}.json"

    def claim_path(self, key: str) -> Path:
        return self.dir / ".claims" / f"{key_hash(key)}.lock"

    def exists(self, key: str) -> bool:
        return self.path(key).exists()

    def load_doc(self, key: str) -> dict[str, Any]:
        p = self.path(key)
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{p}: unreadable unit file ({e}); delete it to compute the unit again") from None
        if not isinstance(doc, dict) or doc.get("format") != UNIT_FORMAT or doc.get("key") != key:
            raise ValueError(f"{p}: not the unit file of {key!r}; delete it to compute the unit again")
        return doc

    def load(self, key: str) -> Any:
        return self.load_doc(key)["value"]

    def seconds(self, key: str) -> float | None:
        return self.load_doc(key).get("seconds")

    def save(self, key: str, value: Any, seconds: float | None = None) -> Any:
        self.dir.mkdir(parents=True, exist_ok=True)
        value = json_roundtrip(value)
        doc = {"format": UNIT_FORMAT, "version": UNIT_VERSION, "key": key, "seconds": seconds, "value": value}
        atomic_write_bytes(self.path(key), json.dumps(doc, indent=1, allow_nan=False).encode())
        return value


def read_bundle(directory: Path) -> dict[str, bytes]:
    """A learned controller's file bundle: every file of ``directory`` by name, hidden ones
    (claims, half-written temporaries) left out."""
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir()) if p.is_file() and not p.name.startswith(".")}


class ControllerStore:
    """``<out>/policies/<tag>/``: the files of a learned controller (``learn.json`` written last)."""

    DONE = "learn.json"

    def __init__(self, out: Path) -> None:
        self.dir = out / "policies"

    def claim_path(self, key: str) -> Path:
        return self.dir / ".claims" / f"{key}.lock"

    def exists(self, key: str) -> bool:
        return (self.dir / key / self.DONE).exists()

    def load(self, key: str) -> dict[str, bytes]:
        return read_bundle(self.dir / key)

    def seconds(self, key: str) -> float | None:
        try:
            return json.loads((self.dir / key / self.DONE).read_text()).get("wall_seconds")
        except (OSError, ValueError, AttributeError):
            return None

    def save(self, key: str, bundle: Mapping[str, bytes], seconds: float | None = None) -> dict[str, bytes]:
        d = self.dir / key
        d.mkdir(parents=True, exist_ok=True)
        for name in sorted(bundle, key=lambda n: n == self.DONE):  # the completion mark last
            atomic_write_bytes(d / name, bundle[name])
        return dict(bundle)


def stores(out: Path) -> dict[str, UnitStore | ControllerStore]:
    return {"unit": UnitStore(out), "controller": ControllerStore(out)}


# ------------------------------------------------------------------ worker side
def _print_progress(line: str) -> None:
    print(line, flush=True)


def execute(fn: Callable[..., Any], args: tuple, kwargs: Mapping[str, Any], with_progress: bool,
            dep_names: Sequence[str], *dep_values: Any) -> Any:
    """Run one task on a worker: one BLAS thread (when numpy is not loaded yet), float64 JAX
    with this host's compilation cache, then the task's function."""
    one_thread_per_worker()
    from ros2_pilco.core.backend import enable_jax_x64

    enable_jax_x64()
    kw = dict(kwargs)
    kw.update(zip(dep_names, dep_values))
    if with_progress:
        kw["progress"] = _print_progress
    return fn(*args, **kw)


# ------------------------------------------------------------------ executors
class WorkerLost(Exception):
    """The process or node running a task died (the task may run again)."""


class LocalExecutor:
    """Every task in this process, in order (``progress`` goes to the caller's progress)."""

    name = "local"

    def __init__(self, progress: Progress = _print_progress) -> None:
        self.slots = 1
        self.progress = progress
        self._done: list[tuple[Any, Any, BaseException | None]] = []

    def submit(self, task: Task, deps: Mapping[str, Any]) -> Any:
        kw = dict(task.kwargs)
        kw.update(deps)
        if task.progress:
            kw["progress"] = self.progress
        handle = object()
        self._done.append((handle, task.fn(*task.args, **kw), None))
        return handle

    def wait(self, timeout: float | None) -> list[tuple[Any, Any, BaseException | None]]:
        done, self._done = self._done, []
        return done

    def close(self) -> None:
        pass


class ProcessExecutor:
    """``jobs`` spawned worker processes (one BLAS thread each); a pool whose worker died is
    replaced and its unfinished tasks reported lost (:class:`WorkerLost`), whether the death
    shows in a result or in the next submit."""

    name = "processes"

    def __init__(self, jobs: int) -> None:
        self.slots = jobs
        self._pool = None
        self._futures: dict[Any, Any] = {}  # pending future -> the pool it runs in
        self._lost: list[tuple[Any, Any, BaseException | None]] = []  # outcomes for the next wait

    def _ensure(self):
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            one_thread_per_worker()
            self._pool = ProcessPoolExecutor(self.slots, mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def submit(self, task: Task, deps: Mapping[str, Any]) -> Any:
        from concurrent.futures.process import BrokenProcessPool

        names = tuple(deps)
        call = (execute, task.fn, task.args, dict(task.kwargs), task.progress, names, *(deps[n] for n in names))
        try:
            fut = self._ensure().submit(*call)
        except BrokenProcessPool:  # a worker died since the last wait: a new pool takes the task
            self._lost.extend(self._retire(self._pool))
            fut = self._ensure().submit(*call)
        self._futures[fut] = self._pool
        return fut

    @staticmethod
    def _outcome(fut: Any) -> tuple[Any, Any, BaseException | None]:
        from concurrent.futures.process import BrokenProcessPool

        exc = fut.exception()
        if isinstance(exc, BrokenProcessPool):
            return fut, None, WorkerLost(f"worker process died: {exc}")
        return fut, None if exc else fut.result(), exc

    def _retire(self, pool: Any) -> list[tuple[Any, Any, BaseException | None]]:
        """Outcomes of every task of the broken ``pool``: a finished one keeps its result, the
        others are lost. The next submit starts a new pool."""
        out = []
        for fut in [f for f, p in self._futures.items() if p is pool]:
            del self._futures[fut]
            done = fut.done() and not fut.cancelled()
            out.append(self._outcome(fut) if done else (fut, None, WorkerLost("worker pool broken")))
        pool.shutdown(wait=False, cancel_futures=True)
        if self._pool is pool:
            self._pool = None
        return out

    def wait(self, timeout: float | None) -> list[tuple[Any, Any, BaseException | None]]:
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as fwait

        out, self._lost = self._lost, []
        if not self._futures:
            return out
        done, _ = fwait(list(self._futures), timeout=0 if out else timeout, return_when=FIRST_COMPLETED)
        broken = set()
        for fut in done:
            pool = self._futures.pop(fut)
            outcome = self._outcome(fut)
            if isinstance(outcome[2], WorkerLost):
                broken.add(pool)
            out.append(outcome)
        for pool in broken:  # every task still in a broken pool is lost too
            out.extend(self._retire(pool))
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor:
    """Tasks of a Ray cluster: ``address`` (``host:port`` of a running head node, or "auto"), or,
    without one, a private one-machine cluster on loopback with ``jobs`` CPUs. Results stay in
    Ray's object store, so a learned controller goes to each node once. A task whose worker
    dies is rerun by Ray (``max_retries``) and, after that, by the study (:data:`MAX_ATTEMPTS`)."""

    name = "ray"

    def __init__(self, address: str | None, jobs: int | None, object_store_mb: int = 300) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("the ray executor needs Ray: pip install 'ros2_pilco[cluster]' "
                             "(or ROS2_PILCO_EXTRAS=cluster scripts/setup)") from None
        self.ray = ray
        env = {"env_vars": dict(WORKER_ENV)}
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=True, configure_logging=False)
        else:
            ray.init(num_cpus=jobs or os.cpu_count() or 1, include_dashboard=False, runtime_env=env,
                     object_store_memory=object_store_mb * 1024**2, _node_ip_address="127.0.0.1",
                     log_to_driver=True, configure_logging=False)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = int(jobs) if (jobs and address) else cpus
        self._remote = ray.remote(num_cpus=1, max_retries=MAX_ATTEMPTS)(execute)
        self._refs: dict[Any, Any] = {}  # pending ObjectRef -> itself
        self._shared: dict[int, Any] = {}  # id(value) -> ObjectRef of a dependency put once

    def _ref_of(self, value: Any) -> Any:
        ref = self._shared.get(id(value))
        if ref is None:
            ref = self._shared[id(value)] = self.ray.put(value)
        return ref

    def submit(self, task: Task, deps: Mapping[str, Any]) -> Any:
        names = tuple(deps)
        ref = self._remote.options(name=f"unit:{task.label or task.key}"[:100]).remote(
            task.fn, task.args, dict(task.kwargs), task.progress, names, *(self._ref_of(deps[n]) for n in names))
        self._refs[ref] = ref
        return ref

    def wait(self, timeout: float | None) -> list[tuple[Any, Any, BaseException | None]]:
        ray = self.ray
        if not self._refs:
            return []
        ready, _ = ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        out = []
        for ref in ready:
            del self._refs[ref]
            try:
                out.append((ref, ray.get(ref), None))
            except ray.exceptions.RayTaskError as e:  # the task's own exception
                out.append((ref, None, e.as_instanceof_cause()))
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.ObjectLostError, ray.exceptions.RaySystemError) as e:
                out.append((ref, None, WorkerLost(f"{type(e).__name__}: {e}")))
        return out

    def remember(self, value: Any, handle: Any) -> None:
        """A finished task's value is in the object store already: dependants get its ref."""
        self._shared[id(value)] = handle

    def close(self) -> None:
        self._shared.clear()
        self.ray.shutdown()


def make_executor(kind: str = "local", *, jobs: int | None = None, ray_address: str | None = None,
                  progress: Progress = _print_progress):
    """The executor named ``kind`` (:data:`EXECUTORS`)."""
    if kind == "local":
        if ray_address:
            raise ValueError("--ray-address needs --executor ray")
        return LocalExecutor(progress)
    if jobs is not None and jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if kind == "processes":
        if ray_address:
            raise ValueError("--ray-address needs --executor ray")
        return ProcessExecutor(jobs or os.cpu_count() or 1)
    if kind == "ray":
        return RayExecutor(ray_address, jobs)
    raise ValueError(f"unknown executor {kind!r}; known: {', '.join(EXECUTORS)}")


# ------------------------------------------------------------------ scheduling
@dataclass
class RunStats:
    """What one invocation did: units computed here, read from earlier runs' files, and
    computed meanwhile by another driver on the same ``--out``."""

    computed: int = 0
    reused: int = 0
    elsewhere: int = 0
    retried: int = 0
    seconds: float = 0.0  # wall time of the invocation
    unit_seconds: float = 0.0  # the units' own run times, summed (computed here or earlier)

    def as_dict(self) -> dict[str, Any]:
        return {"computed": self.computed, "reused": self.reused, "by_other_drivers": self.elsewhere,
                "retried": self.retried, "unit_seconds": round(self.unit_seconds, 1)}


@dataclass
class Results:
    """The values of a study's tasks by key, and what it took to get them."""

    values: dict[str, Any]
    stats: RunStats
    executor: str
    how: dict[str, str] = field(default_factory=dict)  # key -> "computed", "reused" or "elsewhere"

    def __getitem__(self, key: str) -> Any:
        return self.values[key]


def _seconds_left(durations: Mapping[str, list[float]], remaining: Iterable[Task], slots: int) -> float:
    """Time left: each remaining task at the mean run time of the finished tasks of its
    function (a learned controller takes minutes, an evaluation seconds), over the workers;
    NaN before any finished."""
    done = [d for ds in durations.values() for d in ds]
    if not done:
        return float("nan")
    overall = sum(done) / len(done)
    return sum(sum(durations[t.fn.__name__]) / len(durations[t.fn.__name__]) if durations.get(t.fn.__name__)
               else overall for t in remaining) / max(1, slots)


def _eta(left: float) -> str:
    if not left > 0:
        return ""
    return f", about {left / 60:.0f} min left" if left >= 90 else f", about {left:.0f} s left"


def run_tasks(tasks: Sequence[Task], out: Path, executor: Any = None, *, progress: Progress = _print_progress,
              poll_seconds: float = 1.0) -> Results:
    """Compute (or read back) every task's result; returns them by key.

    Results are stored as they arrive (one file per task), so an interruption loses only the
    tasks that were running. ``executor`` defaults to a :class:`LocalExecutor`.
    """
    executor = executor or LocalExecutor(progress)
    out.mkdir(parents=True, exist_ok=True)
    st = stores(out)
    by_key: dict[str, Task] = {}
    for t in tasks:
        if t.kind not in st:
            raise ValueError(f"task {t.key!r}: unknown kind {t.kind!r}")
        prev = by_key.setdefault(t.key, t)
        if prev is not t and (prev.fn is not t.fn or prev.kind != t.kind):
            raise ValueError(f"two different tasks share the key {t.key!r}")
    for t in by_key.values():
        missing = [k for k in t.deps.values() if k not in by_key]
        if missing:
            raise ValueError(f"task {t.key!r} depends on {missing[0]!r}, which is not among the tasks")
    values: dict[str, Any] = {}
    stats = RunStats()
    start = time.perf_counter()
    todo = list(by_key)
    running: dict[Any, tuple[str, FileClaim, float]] = {}
    attempts: dict[str, int] = {}
    seen_claimed: set[str] = set()
    durations: dict[str, list[float]] = {}
    total = len(todo)

    how_got: dict[str, str] = {}

    def finish(key: str, value: Any, how: str) -> None:
        values[key] = value
        how_got[key] = how
        setattr(stats, how, getattr(stats, how) + 1)

    try:
        while todo or running:
            blocked, rescan = False, True
            while rescan:  # again after a result read from a file: it may free dependants
                rescan = False
                # dependants of finished tasks before new roots: a learned controller's evaluations
                # run before the next controller is learned, so results arrive seed by seed
                for key in sorted(todo, key=lambda k: not by_key[k].deps):
                    if len(running) >= executor.slots:
                        break
                    t = by_key[key]
                    if any(d not in values for d in t.deps.values()):
                        continue
                    store = st[t.kind]
                    if store.exists(key):
                        todo.remove(key)
                        finish(key, store.load(key), "elsewhere" if key in seen_claimed else "reused")
                        rescan = True
                        continue
                    claim = FileClaim.take(store.claim_path(key))
                    if claim is None:  # another driver computes it: look again later
                        seen_claimed.add(key)
                        blocked = True
                        continue
                    if store.exists(key):  # finished between the look and the claim
                        claim.release()
                        todo.remove(key)
                        finish(key, store.load(key), "elsewhere")
                        rescan = True
                        continue
                    todo.remove(key)
                    t0 = time.perf_counter()  # before submit: the local executor runs the task in it
                    handle = executor.submit(t, {name: values[d] for name, d in t.deps.items()})
                    running[handle] = (key, claim, t0)
            if not running:
                if todo and blocked:
                    time.sleep(poll_seconds)
                    continue
                if todo:  # nothing can start: a dependency failed to appear
                    raise RuntimeError(f"tasks left that cannot start: {todo[:3]}")
                break
            for handle, value, exc in executor.wait(poll_seconds if (blocked or todo) else None):
                key, claim, t0 = running.pop(handle)
                t = by_key[key]
                if exc is not None:
                    claim.release()
                    if isinstance(exc, WorkerLost) and attempts.get(key, 0) + 1 < MAX_ATTEMPTS:
                        attempts[key] = attempts.get(key, 0) + 1
                        stats.retried += 1
                        progress(f"[{executor.name}] {t.label or key}: {exc}; running it again")
                        todo.insert(0, key)
                        continue
                    raise exc
                took = time.perf_counter() - t0
                stored = st[t.kind].save(key, value, took)
                claim.release()
                if t.kind == "controller" and hasattr(executor, "remember"):
                    executor.remember(stored, handle)
                finish(key, stored, "computed")
                durations.setdefault(t.fn.__name__, []).append(took)
                done = len(values)
                left = [by_key[k] for k in todo] + [by_key[k] for k, _, _ in running.values()]
                seconds = _seconds_left(durations, left, executor.slots)
                progress(f"[{executor.name}] {done}/{total} units done ({stats.reused} reused, "
                         f"{stats.elsewhere} by other drivers), {len(running)} running"
                         f"{_eta(seconds)}: {t.label or key}")
                if hasattr(progress, "units"):  # a progress display with a bar (ros2_pilco.terminal)
                    progress.units(done, total, seconds)
    except BaseException:
        for key, claim, _ in running.values():
            claim.release()
        raise
    stats.seconds = time.perf_counter() - start
    stats.unit_seconds = sum(st[by_key[k].kind].seconds(k) or 0.0 for k in values)
    return Results(values, stats, executor.name, how_got)


def legacy_cache_units(path: Path) -> dict[str, Any]:
    """Units of a whole-file ``<name>.cache.json`` of earlier versions (read only, to import)."""
    if not path.exists():
        return {}
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError):
        log.warning("%s: unreadable, not imported", path)
        return {}
    units = raw.get("units", {}) if isinstance(raw, dict) else {}
    return units if isinstance(units, dict) else {}


def import_legacy_cache(path: Path, out: Path, namespace: str) -> int:
    """Write each unit of a legacy ``<name>.cache.json`` as a unit file ``namespace + key``
    (unless one exists); returns how many were imported. The legacy file is left as it is."""
    store, n = UnitStore(out), 0
    for key, value in legacy_cache_units(path).items():
        if not store.exists(namespace + key):
            store.save(namespace + key, value)
            n += 1
    return n


def ci95(values: Sequence[float]) -> dict[str, Any]:
    """Mean and 95 % t-interval half-width of per-seed values (None for one value)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": None, "ci95": None, "n": 0}
    n = len(v)
    mean = sum(v) / n
    if n < 2:
        return {"mean": mean, "ci95": None, "n": 1}
    from scipy.stats import t

    sd = math.sqrt(sum((x - mean) ** 2 for x in v) / (n - 1))
    return {"mean": mean, "ci95": float(t.ppf(0.975, n - 1) * sd / math.sqrt(n)), "n": n}


def executor_note(results: Results) -> dict[str, Any]:
    """The summary's record of how the units were run."""
    return {"executor": results.executor, **results.stats.as_dict(), "python": sys.version.split()[0]}

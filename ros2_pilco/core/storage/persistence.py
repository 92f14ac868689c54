"""Safe, versioned on-disk artefacts and an append-only journal; no pickle anywhere.

**Artefact format** (``format = "ros2_pilco.artifact"``, ``format_version = 1``): a single
``.npz`` archive (``numpy.savez``) whose members are plain numeric arrays (bool, int,
uint or float; object and string arrays are refused) plus one reserved member
``__header__``: a uint8 array holding UTF-8 JSON
``{"format", "format_version", "ros2_pilco_version", "kind", "arrays": {name: {"dtype",
"shape"}}, "meta": {...}}``. ``kind`` is ``dataset``, ``gp_model`` or ``policy``;
``meta`` is any JSON object (no NaN/inf). Keeping the header inside the archive makes one
file the unit of atomicity: it is written to a temporary file in the target directory,
flushed, fsync'd and moved into place with ``os.replace`` (then the directory is fsync'd),
so readers see either the old or the new artefact, never a mix. Loading uses
``numpy.load(allow_pickle=False)`` and checks format, version, kind, the array manifest
and finiteness of float arrays.

**Journal format** (``ros2_pilco.journal`` v1): UTF-8 text, one record per line,
``<crc32 as 8 hex digits> <compact JSON>\\n``; the first record is the header
``{"format", "format_version", "ros2_pilco_version", "meta"}``. Each append is written,
flushed and fsync'd before returning. A record counts only once its newline and matching
CRC are on disk, so a crash mid-write leaves at most one torn last line, which
:meth:`Journal.replay` skips (and reopening for appends truncates).

A directory's single writer (``ros2-pilco learn``, the learner node) holds a
:class:`DirectoryLock` on it, so a second one fails at once instead of interleaving records.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ros2_pilco import __version__
from ros2_pilco.core.storage.dataset import Dataset, Transitions

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no locking
    fcntl = None  # type: ignore[assignment]

_log = logging.getLogger(__name__)

FORMAT = "ros2_pilco.artifact"
FORMAT_VERSION = 1
JOURNAL_FORMAT = "ros2_pilco.journal"
JOURNAL_VERSION = 1
KINDS = ("dataset", "gp_model", "policy")
_HEADER = "__header__"
_DATASET_KEYS = ("y_prev", "u", "y_next", "trial_id", "time")
_RESERVED = {"file", "allow_pickle"}  # keyword names of numpy.savez itself


class ArtifactError(ValueError):
    """A file that is not a valid artefact / journal of the expected kind and version."""


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _dumps(obj: Any, what: str) -> str:
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":"), default=_json_default)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be JSON data without NaN/inf: {e}") from None


def _check_array(name: str, a: np.ndarray, where: str) -> None:
    if a.dtype.kind not in "biuf":
        raise ArtifactError(f"{where}: array {name!r} has dtype {a.dtype}; only "
                            "bool/int/uint/float arrays are allowed (no object arrays, no pickle)")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ArtifactError(f"{where}: array {name!r} contains NaN or inf")


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. platforms without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file in the same directory, flushed
    and fsync'd, moved into place with ``os.replace``, then the directory fsync'd. Readers see
    the old file or the new one, never a part; concurrent writers of one path each replace it
    whole (the last one wins)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), path.stat().st_mode & 0o777 if path.exists() else 0o644)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def save_artifact(path: str | Path, kind: str, arrays: Mapping[str, np.ndarray],
                  meta: Mapping[str, Any] | None = None) -> None:
    """Atomically write ``arrays`` and the JSON ``meta`` as one versioned ``.npz`` artefact."""
    path = Path(path)
    if kind not in KINDS:
        raise ValueError(f"{path}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    data: dict[str, np.ndarray] = {}
    for name, a in arrays.items():
        if (not isinstance(name, str) or not name.isidentifier() or name.startswith("__")
                or name in _RESERVED):
            raise ValueError(f"{path}: array name {name!r} must be an identifier, not starting "
                             f"with '__' and not one of {sorted(_RESERVED)}")
        arr = np.asarray(a)
        _check_array(name, arr, str(path))
        data[name] = arr
    header = {"format": FORMAT, "format_version": FORMAT_VERSION,
              "ros2_pilco_version": __version__, "kind": kind,
              "arrays": {k: {"dtype": v.dtype.str, "shape": list(v.shape)}
                         for k, v in data.items()},
              "meta": dict(meta or {})}
    blob = np.frombuffer(_dumps(header, f"{path}: meta").encode("utf-8"), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            # mkstemp creates mode 0600; keep the mode of the file being replaced (else 0644)
            os.fchmod(f.fileno(), path.stat().st_mode & 0o777 if path.exists() else 0o644)
            np.savez(f, allow_pickle=False, **data, **{_HEADER: blob})
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def load_artifact(path: str | Path, expected_kind: str,
                  required: Iterable[str] = ()) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an artefact written by :func:`save_artifact`; returns ``(arrays, meta)``.

    Raises ``ValueError`` for a foreign file, another format version, a different kind,
    arrays missing from (or not declared in) the header, missing ``required`` arrays,
    non-numeric (pickled) members or non-finite floats.
    """
    where = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if _HEADER not in z.files:
                raise ArtifactError(f"{where}: not a {FORMAT} file (no {_HEADER} member)")
            header = json.loads(z[_HEADER].tobytes().decode("utf-8"))
            _check_header(header, where, expected_kind)
            declared, present = set(header["arrays"]), set(z.files) - {_HEADER}
            if declared != present:
                raise ArtifactError(f"{where}: arrays missing {sorted(declared - present)}, "
                                    f"undeclared {sorted(present - declared)}")
            arrays = {k: z[k] for k in sorted(present)}
    except ArtifactError:
        raise
    except FileNotFoundError:
        raise
    except (ValueError, OSError, EOFError, KeyError, UnicodeDecodeError, AttributeError) as e:
        # e.g. not a zip, a pickled member ("allow_pickle=False"), truncated data
        raise ArtifactError(f"{where}: unreadable artefact ({type(e).__name__}: {e})") from None
    for k, a in arrays.items():
        _check_array(k, a, where)
        spec = header["arrays"][k]
        if a.dtype.str != spec.get("dtype") or list(a.shape) != spec.get("shape"):
            raise ArtifactError(f"{where}: array {k!r} does not match its header entry {spec}")
    missing = [k for k in required if k not in arrays]
    if missing:
        raise ArtifactError(f"{where}: {expected_kind} artefact lacks required arrays {missing}")
    return arrays, header["meta"]


def _check_header(h: Any, where: str, expected_kind: str) -> None:
    if not isinstance(h, dict) or h.get("format") != FORMAT:
        raise ArtifactError(f"{where}: not a {FORMAT} file")
    if h.get("format_version") != FORMAT_VERSION:
        raise ArtifactError(f"{where}: format version {h.get('format_version')!r} is not supported "
                         f"(this is ros2_pilco {__version__}, format version {FORMAT_VERSION})")
    if h.get("kind") != expected_kind:
        raise ArtifactError(f"{where}: holds a {h.get('kind')!r} artefact, "
                            f"expected {expected_kind!r}")
    if not isinstance(h.get("arrays"), dict) or not isinstance(h.get("meta"), dict):
        raise ArtifactError(f"{where}: malformed header")


def save_dataset(path: str | Path, dataset: Dataset, meta: Mapping[str, Any] | None = None) -> None:
    """Save a :class:`Dataset` as a ``dataset`` artefact (arrays ``y_prev, u, y_next,
    trial_id, time``; meta adds ``state_dim, control_dim, dt``)."""
    tr = dataset.transitions()
    info = {"state_dim": dataset.state_dim, "control_dim": dataset.control_dim, "dt": dataset.dt}
    save_artifact(path, "dataset", dict(zip(_DATASET_KEYS, tr)), {**dict(meta or {}), **info})


def load_dataset(path: str | Path) -> tuple[Dataset, dict[str, Any]]:
    """Load a ``dataset`` artefact; returns ``(dataset, meta)``."""
    arrays, meta = load_artifact(path, "dataset", required=_DATASET_KEYS)
    try:
        tr = Transitions(*(arrays[k] for k in _DATASET_KEYS))
        ds = Dataset.from_transitions(tr, meta.get("dt"))
    except ValueError as e:
        raise ArtifactError(f"{path}: bad dataset ({e})") from None
    if (ds.state_dim, ds.control_dim) != (meta.get("state_dim"), meta.get("control_dim")):
        raise ArtifactError(f"{path}: array shapes disagree with meta state_dim/control_dim")
    return ds, meta


class _HeldFlock:
    """An ``flock`` held through an open descriptor ``_fd`` (None: none held); closing the
    descriptor releases it, and so does the end of the process, however it ends."""

    _fd: int | None = None

    def release(self) -> None:
        """Drop the lock (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


class DirectoryLock(_HeldFlock):
    """Exclusive lock on a directory for its one writer (``<dir>/.lock``, ``flock``).

    Taken at construction (``DirectoryLock(path)``, or as a context manager); raises
    :class:`ArtifactError` naming the holder's pid if another process (or another lock in
    this one) holds it. The kernel drops it when the process ends, however it ends, so a
    crashed writer never leaves the directory locked. A no-op where ``fcntl`` is missing.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / ".lock"
        self._fd: int | None = None
        if fcntl is None:  # pragma: no cover
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 64).decode("utf-8", "replace").strip() or "unknown"
            os.close(fd)
            raise ArtifactError(f"{self.directory} is in use by another writer (pid {holder}); "
                                "wait for it to end, or use another directory") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd



class FileClaim(_HeldFlock):
    """Exclusive ``flock`` on one lock file, for work that one process at a time may do.

    ``FileClaim.take(path)`` returns a held claim, or None at once when another process (or
    another claim in this one) holds it; ``FileClaim.wait(path)`` blocks until it is free.
    The kernel drops the lock when the holder ends, however it ends, so a crashed worker never
    leaves its work claimed. Without ``fcntl`` every claim succeeds (no locking).
    """

    def __init__(self, path: Path, fd: int | None) -> None:
        self.path, self._fd = path, fd

    @classmethod
    def _open(cls, path: str | Path) -> tuple[Path, int]:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        return path, os.open(path, os.O_RDWR | os.O_CREAT, 0o644)

    @classmethod
    def take(cls, path: str | Path) -> FileClaim | None:
        path, fd = cls._open(path)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                return None
        return cls(path, fd)

    @classmethod
    def wait(cls, path: str | Path) -> FileClaim:
        path, fd = cls._open(path)
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        return cls(path, fd)



class Journal:
    """Append-only, crash-tolerant JSON-lines log (e.g. one record per online transition).

    ``Journal(path, meta)`` creates the file with a header, or reopens an existing journal
    (checking its header and cutting off a torn last line); ``meta`` is only written when
    the file is created (read it back from ``header["meta"]``). Single writer only.
    """

    def __init__(self, path: str | Path, meta: Mapping[str, Any] | None = None) -> None:
        self.path = Path(path)
        lines, good_bytes = self._scan()
        if lines:
            self.header = lines[0]
            fmt = (self.header.get("format"), self.header.get("format_version"))
            if fmt != (JOURNAL_FORMAT, JOURNAL_VERSION):
                raise ArtifactError(f"{self.path}: not a {JOURNAL_FORMAT} "
                                    f"v{JOURNAL_VERSION} journal")
        if self.path.exists() and self.path.stat().st_size > good_bytes:
            _log.warning("%s: dropping a torn last record (%d bytes)", self.path,
                         self.path.stat().st_size - good_bytes)
            os.truncate(self.path, good_bytes)
        if not lines:
            self.header = {"format": JOURNAL_FORMAT, "format_version": JOURNAL_VERSION,
                           "ros2_pilco_version": __version__, "meta": dict(meta or {})}
            self._write([self.header])

    def append(self, record: Mapping[str, Any]) -> None:
        """Durably append one JSON record (numpy arrays/scalars become lists/numbers)."""
        self._write([record])

    def append_many(self, records: Iterable[Mapping[str, Any]]) -> None:
        """Durably append a small batch with one write and one fsync."""
        self._write(list(records))

    def append_transition(self, y_prev: np.ndarray, u: np.ndarray, y_next: np.ndarray,
                          trial_id: int, t: float) -> None:
        """Append ``{"type": "transition", ...}`` (see :func:`dataset_from_records`)."""
        self.append({"type": "transition", "trial_id": int(trial_id), "t": float(t),
                     "y_prev": np.asarray(y_prev, float), "u": np.asarray(u, float),
                     "y_next": np.asarray(y_next, float)})

    def replay(self) -> list[dict[str, Any]]:
        """All complete records after the header, in order; a torn last line is skipped."""
        return self._scan()[0][1:]

    def _write(self, records: list[Mapping[str, Any]]) -> None:
        out = []
        for r in records:
            if not isinstance(r, Mapping):
                raise ValueError(f"{self.path}: journal records must be mappings, "
                                 f"got {type(r).__name__}")
            body = _dumps(dict(r), f"{self.path}: journal record").encode("utf-8")
            out.append(b"%08x %s\n" % (zlib.crc32(body), body))
        with open(self.path, "ab") as f:
            f.write(b"".join(out))
            f.flush()
            os.fsync(f.fileno())

    def _scan(self) -> tuple[list[dict[str, Any]], int]:
        """Parse the file: (complete records incl. header, byte length of the good prefix)."""
        if not self.path.exists():
            return [], 0
        raw = self.path.read_bytes()
        lines, pos, records = raw.split(b"\n"), 0, []
        for i, line in enumerate(lines):
            last = i == len(lines) - 1  # no newline after it: torn (or empty remainder)
            rec = None if last else self._parse(line)
            if rec is None:
                if last or i == len(lines) - 2:  # only the final line may be damaged
                    if line:
                        _log.warning("%s: skipping torn last record at byte %d", self.path, pos)
                    break
                raise ArtifactError(f"{self.path}: corrupt journal record on line {i + 1}")
            records.append(rec)
            pos += len(line) + 1
        return records, pos

    @staticmethod
    def _parse(line: bytes) -> dict[str, Any] | None:
        crc, _, body = line.partition(b" ")
        try:
            if len(crc) != 8 or int(crc, 16) != zlib.crc32(body):
                return None
            rec = json.loads(body.decode("utf-8"))
        except (ValueError, UnicodeDecodeError):
            return None
        return rec if isinstance(rec, dict) else None


def dataset_from_records(records: Iterable[Mapping[str, Any]], state_dim: int, control_dim: int,
                         dt: float | None = None) -> Dataset:
    """Rebuild a :class:`Dataset` from the ``transition`` records of a journal replay."""
    ds = Dataset(state_dim, control_dim, dt)
    for r in records:
        if r.get("type") == "transition":
            ds.append_transition(np.asarray(r["y_prev"], float), np.asarray(r["u"], float),
                                 np.asarray(r["y_next"], float), r["trial_id"], r["t"])
    return ds

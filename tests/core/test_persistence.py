"""Artefact files (versioned npz + JSON header, atomic, pickle-free) and the crash-safe journal."""

from __future__ import annotations

import json
import os
import pickle
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from ros2_pilco import __version__
from ros2_pilco.core.storage import persistence as P
from ros2_pilco.core.storage.dataset import Dataset


def _arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {"X": rng.normal(size=(7, 3)), "beta": rng.normal(size=7).astype(np.float32),
            "idx": np.arange(5, dtype=np.int32), "mask": np.array([True, False]),
            "scalar": np.float64(2.5), "empty": np.zeros((0, 4))}


def _craft(path: Path, header: dict, members: dict[str, np.ndarray], pickle_ok: bool = False) -> None:
    """Write an npz by hand (to simulate foreign / corrupted / hostile files)."""
    blob = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(path, allow_pickle=pickle_ok, __header__=blob, **members)


def _header(kind: str = "gp_model", arrays: dict | None = None, **over) -> dict:
    h = {"format": P.FORMAT, "format_version": P.FORMAT_VERSION, "ros2_pilco_version": __version__,
         "kind": kind, "arrays": arrays or {}, "meta": {}}
    h.update(over)
    return h


# --- artefacts ------------------------------------------------------------------------------
def test_round_trip_preserves_values_dtypes_and_meta(tmp_path: Path) -> None:
    arrays = _arrays(np.random.default_rng(0))
    meta = {"scenario": "cartpole", "E": 4, "lengthscales": [1.0, 0.7], "nested": {"a": None}}
    path = tmp_path / "model.npz"
    P.save_artifact(path, "gp_model", arrays, meta)
    got, got_meta = P.load_artifact(path, "gp_model", required=("X", "beta"))
    assert got_meta == meta and set(got) == set(arrays)
    for k, a in arrays.items():
        assert got[k].dtype == np.asarray(a).dtype and got[k].shape == np.shape(a)
        np.testing.assert_array_equal(got[k], a)


def test_header_is_plain_json_inside_the_npz(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    P.save_artifact(path, "policy", {"w": np.ones(3)}, {"type": "rbf"})
    with zipfile.ZipFile(path) as z:
        assert sorted(z.namelist()) == ["__header__.npy", "w.npy"]
    with np.load(path, allow_pickle=False) as z:
        h = json.loads(z["__header__"].tobytes())
    assert h == {"format": "ros2_pilco.artifact", "format_version": 1,
                 "ros2_pilco_version": __version__, "kind": "policy",
                 "arrays": {"w": {"dtype": "<f8", "shape": [3]}}, "meta": {"type": "rbf"}}


def test_pickle_is_never_used(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*a, **k):
        raise AssertionError("pickle used")

    for name in ("dump", "dumps", "load", "loads"):
        monkeypatch.setattr(pickle, name, boom)
    path = tmp_path / "m.npz"
    P.save_artifact(path, "gp_model", _arrays(np.random.default_rng(1)), {"k": 1})
    P.load_artifact(path, "gp_model")
    ds = Dataset(2, 1, dt=0.1)
    ds.add_trial(np.zeros((3, 2)), np.ones((2, 1)))
    P.save_dataset(tmp_path / "d.npz", ds)
    P.load_dataset(tmp_path / "d.npz")


@pytest.mark.parametrize("bad", [np.array([{"a": 1}], dtype=object), np.array(["text"]),
                                 np.array([1 + 2j])])
def test_save_rejects_non_plain_arrays(tmp_path: Path, bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="only bool/int/uint/float arrays are allowed"):
        P.save_artifact(tmp_path / "x.npz", "policy", {"w": bad})
    assert list(tmp_path.iterdir()) == []  # nothing written, no temp file left


def test_load_rejects_object_array_member(tmp_path: Path) -> None:
    path = tmp_path / "evil.npz"
    hdr = _header("policy", {"w": {"dtype": "|O", "shape": [1]}})
    _craft(path, hdr, {"w": np.array([object()], dtype=object)}, pickle_ok=True)
    with pytest.raises(ValueError, match="unreadable artefact.*allow_pickle"):
        P.load_artifact(path, "policy")


def test_load_rejects_pickled_file(tmp_path: Path) -> None:
    path = tmp_path / "evil.npz"
    with open(path, "wb") as f:
        pickle.dump({"w": 1}, f)
    with pytest.raises(ValueError, match="unreadable artefact"):
        P.load_artifact(path, "policy")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_values_rejected(tmp_path: Path, value: float) -> None:
    with pytest.raises(ValueError, match="'w' contains NaN or inf"):
        P.save_artifact(tmp_path / "x.npz", "policy", {"w": np.array([0.0, value])})
    path = tmp_path / "crafted.npz"
    _craft(path, _header("policy", {"w": {"dtype": "<f8", "shape": [2]}}), {"w": np.array([0.0, value])})
    with pytest.raises(ValueError, match="'w' contains NaN or inf"):
        P.load_artifact(path, "policy")
    with pytest.raises(ValueError, match="meta must be JSON data without NaN"):
        P.save_artifact(tmp_path / "y.npz", "policy", {"w": np.zeros(2)}, {"sigma": value})


def test_wrong_kind_version_and_format_rejected(tmp_path: Path) -> None:
    path = tmp_path / "m.npz"
    P.save_artifact(path, "gp_model", {"X": np.zeros(2)})
    with pytest.raises(ValueError, match="holds a 'gp_model' artefact, expected 'policy'"):
        P.load_artifact(path, "policy")
    spec = {"X": {"dtype": "<f8", "shape": [2]}}
    _craft(path, _header(arrays=spec, format_version=2), {"X": np.zeros(2)})
    with pytest.raises(ValueError, match="format version 2 is not supported"):
        P.load_artifact(path, "gp_model")
    _craft(path, _header(arrays=spec, format="someone.else"), {"X": np.zeros(2)})
    with pytest.raises(ValueError, match="not a ros2_pilco.artifact file"):
        P.load_artifact(path, "gp_model")
    np.savez(path, X=np.zeros(2))  # a plain npz without header
    with pytest.raises(ValueError, match="no __header__ member"):
        P.load_artifact(path, "gp_model")
    path.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="unreadable artefact"):
        P.load_artifact(path, "gp_model")
    with pytest.raises(ValueError, match="kind must be one of dataset, gp_model, policy"):
        P.save_artifact(path, "weights", {"X": np.zeros(2)})


def test_missing_and_undeclared_arrays_rejected(tmp_path: Path) -> None:
    path = tmp_path / "m.npz"
    spec = {"X": {"dtype": "<f8", "shape": [2]}, "y": {"dtype": "<f8", "shape": [2]}}
    _craft(path, _header(arrays=spec), {"X": np.zeros(2)})
    with pytest.raises(ValueError, match=r"arrays missing \['y'\]"):
        P.load_artifact(path, "gp_model")
    _craft(path, _header(arrays={"X": spec["X"]}), {"X": np.zeros(2), "z": np.zeros(1)})
    with pytest.raises(ValueError, match=r"undeclared \['z'\]"):
        P.load_artifact(path, "gp_model")
    _craft(path, _header(arrays={"X": {"dtype": "<f8", "shape": [3]}}), {"X": np.zeros(2)})
    with pytest.raises(ValueError, match="does not match its header entry"):
        P.load_artifact(path, "gp_model")
    P.save_artifact(path, "gp_model", {"X": np.zeros(2)})
    with pytest.raises(ValueError, match=r"lacks required arrays \['beta'\]"):
        P.load_artifact(path, "gp_model", required=("X", "beta"))


@pytest.mark.parametrize("name", ["__header__", "file", "allow_pickle", "has space", "1x"])
def test_bad_array_names_rejected(tmp_path: Path, name: str) -> None:
    with pytest.raises(ValueError, match="array name"):
        P.save_artifact(tmp_path / "x.npz", "policy", {name: np.zeros(1)})


def test_atomic_replace_keeps_old_file_on_failure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "policy.npz"
    P.save_artifact(path, "policy", {"w": np.zeros(3)}, {"v": 1})
    before = path.read_bytes()

    def crash(*a, **k):  # the process "dies" after the data was written, before the rename
        raise OSError("simulated crash")

    monkeypatch.setattr(P.os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        P.save_artifact(path, "policy", {"w": np.ones(3)}, {"v": 2})
    monkeypatch.undo()
    assert path.read_bytes() == before  # old artefact intact
    assert [p.name for p in tmp_path.iterdir()] == ["policy.npz"]  # temp file removed
    P.save_artifact(path, "policy", {"w": np.ones(3)}, {"v": 2})
    arrays, meta = P.load_artifact(path, "policy")
    assert meta == {"v": 2} and np.all(arrays["w"] == 1.0)


def test_save_fsyncs_and_renames_from_same_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[str, ...]] = []
    real_replace, real_fsync = os.replace, os.fsync
    monkeypatch.setattr(P.os, "replace", lambda a, b: (calls.append(("replace", a, str(b))),
                                                       real_replace(a, b)))
    monkeypatch.setattr(P.os, "fsync", lambda fd: (calls.append(("fsync",)), real_fsync(fd)))
    path = tmp_path / "m.npz"
    P.save_artifact(path, "policy", {"w": np.zeros(2)})
    kinds = [c[0] for c in calls]
    assert kinds.index("fsync") < kinds.index("replace")  # data durable before it is visible
    src = next(c for c in calls if c[0] == "replace")[1]
    assert Path(src).parent == tmp_path and Path(src).name.startswith(".m.npz.")


def test_dataset_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    ds = Dataset(4, 1, dt=0.1)
    ds.add_trial(rng.normal(size=(41, 4)), rng.uniform(-10, 10, (40, 1)), trial_id=3)
    ds.add_trial(rng.normal(size=(11, 4)), rng.uniform(-10, 10, (10, 1)))
    ds.append_transition(np.ones(4), np.ones(1), np.zeros(4), trial_id=3)
    path = tmp_path / "data.npz"
    P.save_dataset(path, ds, {"scenario": "cartpole"})
    got, meta = P.load_dataset(path)
    assert meta["scenario"] == "cartpole" and got.dt == 0.1
    assert (got.trial_ids, got.n, got.state_dim, got.control_dim) == ((3, 4), 51, 4, 1)
    for a, b in zip(ds.transitions(), got.transitions()):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(ds.training_data((3,)), got.training_data((3,))):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="holds a 'dataset' artefact, expected 'policy'"):
        P.load_artifact(path, "policy")


def test_dataset_file_with_inconsistent_arrays_rejected(tmp_path: Path) -> None:
    path = tmp_path / "d.npz"
    arrays = {"y_prev": np.zeros((3, 2)), "u": np.zeros((3, 1)), "y_next": np.zeros((2, 2)),
              "trial_id": np.zeros(3, dtype=np.int64), "time": np.zeros(3)}
    P.save_artifact(path, "dataset", arrays, {"state_dim": 2, "control_dim": 1, "dt": None})
    with pytest.raises(ValueError, match="bad dataset .*inconsistent transition arrays"):
        P.load_dataset(path)


# --- journal ------------------------------------------------------------------------------
def _records(n: int) -> list[dict]:
    return [{"type": "transition", "trial_id": 0, "t": 0.1 * i, "y_prev": [float(i), 0.5],
             "u": [1.0], "y_next": [float(i) + 1.0, 0.25]} for i in range(n)]


def test_journal_append_and_replay(tmp_path: Path) -> None:
    j = P.Journal(tmp_path / "j.jsonl", meta={"scenario": "cartpole"})
    recs = _records(5)
    j.append(recs[0])
    j.append_many(recs[1:3])
    for r in recs[3:]:
        j.append_transition(np.array(r["y_prev"]), np.array(r["u"]), np.array(r["y_next"]),
                            np.int64(r["trial_id"]), r["t"])
    assert j.replay() == recs
    again = P.Journal(tmp_path / "j.jsonl")
    assert again.header["meta"] == {"scenario": "cartpole"} and again.replay() == recs
    ds = P.dataset_from_records(again.replay(), state_dim=2, control_dim=1, dt=0.1)
    x, y = ds.training_data()
    np.testing.assert_allclose(y, [[1.0, -0.25]] * 5)
    np.testing.assert_allclose(ds.transitions().time, 0.1 * np.arange(5))


def test_journal_survives_a_torn_last_line_at_every_byte(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    j = P.Journal(path)
    recs = _records(3)
    for r in recs:
        j.append(r)
    full = path.read_bytes()
    ends = [i + 1 for i, b in enumerate(full) if b == ord("\n")]  # end of header + 3 records
    assert len(ends) == 4
    for cut in range(ends[0], len(full) + 1):  # crash anywhere after the header was written
        path.write_bytes(full[:cut])
        complete = sum(e <= cut for e in ends) - 1
        assert P.Journal(path).replay() == recs[:complete], cut
        assert path.read_bytes() == full[:ends[complete]]  # torn tail truncated on reopen
        P.Journal(path).append({"type": "marker"})  # appending after recovery works
        assert P.Journal(path).replay() == recs[:complete] + [{"type": "marker"}]


def test_journal_replay_skips_torn_line_without_reopening(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    j = P.Journal(path)
    j.append_many(_records(2))
    with open(path, "ab") as f:
        f.write(b'1234abcd {"type": "transition", "t": 0.')  # crash mid-write
    assert j.replay() == _records(2)


def test_journal_bad_crc_on_last_complete_line_is_torn(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    P.Journal(path).append_many(_records(2))
    data = path.read_bytes()
    path.write_bytes(data[:-3] + b"X" + data[-2:])  # garbage inside the last record
    assert P.Journal(path).replay() == _records(1)


def test_journal_corruption_in_the_middle_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    P.Journal(path).append_many(_records(3))
    lines = path.read_bytes().split(b"\n")
    lines[2] = lines[2].replace(b"0.5", b"0.6")  # CRC no longer matches
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match="corrupt journal record on line 3"):
        P.Journal(path)


def test_journal_torn_header_restarts_and_foreign_file_rejected(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    path.write_bytes(b'0badc0de {"format": "ros2_pi')
    j = P.Journal(path, meta={"run": 2})
    assert j.replay() == [] and P.Journal(path).header["meta"] == {"run": 2}
    other = tmp_path / "o.jsonl"
    body = json.dumps({"format": "other"}).encode()
    other.write_bytes(b"%08x %s\n" % (zlib.crc32(body), body))
    with pytest.raises(ValueError, match="not a ros2_pilco.journal v1 journal"):
        P.Journal(other)


def test_journal_rejects_bad_records(tmp_path: Path) -> None:
    j = P.Journal(tmp_path / "j.jsonl")
    with pytest.raises(ValueError, match="without NaN"):
        j.append({"x": float("nan")})
    with pytest.raises(ValueError, match="without NaN"):
        j.append({"x": object()})
    with pytest.raises(ValueError, match="must be mappings"):
        j.append_many([[1, 2]])  # type: ignore[list-item]
    assert j.replay() == []


def test_journal_lines_are_readable_json(tmp_path: Path) -> None:
    path = tmp_path / "j.jsonl"
    P.Journal(path).append({"type": "x", "v": [1, 2]})
    first, second = path.read_text().splitlines()
    assert json.loads(first.split(" ", 1)[1])["format"] == "ros2_pilco.journal"
    assert json.loads(second.split(" ", 1)[1]) == {"type": "x", "v": [1, 2]}


def test_saved_file_mode_is_not_private_tempfile_mode(tmp_path: Path) -> None:
    path = tmp_path / "m.npz"
    P.save_artifact(path, "policy", {"w": np.zeros(1)})
    assert path.stat().st_mode & 0o777 == 0o644
    path.chmod(0o640)
    P.save_artifact(path, "policy", {"w": np.ones(1)})
    assert path.stat().st_mode & 0o777 == 0o640


def test_empty_dataset_round_trip(tmp_path: Path) -> None:
    P.save_dataset(tmp_path / "e.npz", Dataset(4, 1))
    ds, meta = P.load_dataset(tmp_path / "e.npz")
    assert (ds.n, ds.state_dim, ds.control_dim, ds.dt) == (0, 4, 1, None)
    assert ds.training_data((3,))[0].shape == (0, 6)

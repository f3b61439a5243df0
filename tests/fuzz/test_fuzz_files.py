"""Bad-file fuzzing: database ``.npz`` files and scenario TOML files.

The contract under test: :meth:`VisualMotorDatabase.load` either returns a database that
satisfies every invariant of one built by ``add``/``extend``, or raises
:class:`~uvsopt.errors.DatabaseFileError` naming the file -- truncated, bit-flipped, foreign,
tampered or pickle-bearing, and it never unpickles. :meth:`VisualMotorDatabase.save` either
writes the whole file or leaves the old one intact, with no temporary file left behind.
Scenario files either load or raise :class:`~uvsopt.errors.ScenarioError`.

Bugs found in other modules are ``xfail(strict=True)`` tests that say what and where.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import pickle
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hang import no_hang
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from uvsopt.errors import DatabaseFileError, ScenarioError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.scenario import SCHEMA, load_scenario

FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])



def load_or_error(path: Path) -> VisualMotorDatabase | None:
    """The loaded database, or None after a DatabaseFileError that names the file."""
    with no_hang():
        try:
            return VisualMotorDatabase.load(path)
        except DatabaseFileError as e:
            assert str(path) in str(e), f"the error does not name the file: {e}"
            return None


def sample_db(seed: int = 0, P: int = 25, N: int = 3, m: int = 2) -> VisualMotorDatabase:
    rng = np.random.default_rng(seed)
    db = VisualMotorDatabase(N, 2 * m, repeat_tol=1e-4, buffer_size=7,
                             fields={"occupied": 1, "inlier": m})
    S = rng.uniform(0, 640, (P, 2 * m))
    S[rng.random(S.shape) < 0.1] = np.nan
    db.extend(rng.normal(size=(P, N)), S, occupied=rng.random(P) < 0.5,
              inlier=rng.random((P, m)) < 0.8)
    return db


def same_db(a: VisualMotorDatabase, b: VisualMotorDatabase) -> bool:
    if (a.n_joints, a.n_features, a.repeat_tol, a.buffer_size, a.fields) != (
            b.n_joints, b.n_features, b.repeat_tol, b.buffer_size, b.fields):
        return False
    return (np.array_equal(a.q, b.q) and np.array_equal(a.s, b.s, equal_nan=True)
            and all(np.array_equal(a.field(f), b.field(f), equal_nan=True) for f in a.fields))


def check_invariants(db: VisualMotorDatabase) -> None:
    """What every database built by add/extend satisfies."""
    P = len(db)
    assert db.q.shape == (P, db.n_joints) and db.q.dtype == np.float64
    assert db.s.shape == (P, db.n_features) and db.s.dtype == np.float64
    assert np.isfinite(db.q).all()
    assert not np.isinf(db.s).any()
    for name, width in db.fields.items():
        assert db.field(name).shape == (P, width)
    if P:
        idx, dist = db.neighbours(db.q[0], 1)
        assert dist[0] == 0.0


def temp_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


class Trap:
    """Unpickling this creates a folder: proof that a loader unpickled something."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[str]]:
        return os.mkdir, (str(self.marker),)


def valid_entries(db: VisualMotorDatabase, tmp: Path) -> dict[str, np.ndarray]:
    """The arrays ``db.save`` writes, by entry name."""
    path = tmp / "valid.npz"
    db.save(path)
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@functools.cache
def saved_sample() -> tuple[bytes, dict[str, np.ndarray]]:
    """The bytes and the entries of ``sample_db()`` saved (made once, on first use)."""
    with tempfile.TemporaryDirectory() as tmp:
        entries = valid_entries(sample_db(), Path(tmp))
        raw = (Path(tmp) / "valid.npz").read_bytes()
    return raw, entries


def write_npz(path: Any, entries: dict[str, Any], allow_pickle: bool = False) -> None:
    """An .npz archive of ``entries`` (member names as given, ``.npy`` appended)."""
    with zipfile.ZipFile(path, "w") as z:
        for key, value in entries.items():
            buf = io.BytesIO()
            np.save(buf, value, allow_pickle=allow_pickle)
            z.writestr(f"{key}.npy", buf.getvalue())


# =============================================================================================
# save / load round trip and atomic save


@FUZZ
@given(seed=st.integers(0, 2**32 - 1), P=st.integers(0, 30), N=st.integers(1, 4),
       m=st.integers(1, 3), huge=st.booleans())
def test_save_load_round_trip(tmp_path_factory, seed, P, N, m, huge):
    db = sample_db(seed, P, N, m)
    if huge and P:
        # Extreme but finite values survive the round trip bit for bit.
        q = db.q.copy()
        q[0] = 1e300
        db2 = VisualMotorDatabase(N, 2 * m, repeat_tol=1e-4, fields=db.fields)
        db2.extend(q, np.where(np.isnan(db.s), np.nan, -1e300))
        db = db2
    path = tmp_path_factory.mktemp("rt") / "db.npz"
    db.save(path)
    back = load_or_error(path)
    assert back is not None and same_db(db, back)
    check_invariants(back)
    if P and not huge:  # distances that overflow hit a known bug (test_fuzz_api.py)
        q = db.q[P // 2] + 1e-3
        np.testing.assert_array_equal(db.neighbours(q, 3)[0], back.neighbours(q, 3)[0])


def test_save_replaces_an_old_file_whole(tmp_path):
    path = tmp_path / "db.npz"
    sample_db(1).save(path)
    new = sample_db(2, P=5)
    new.save(path)
    back = VisualMotorDatabase.load(path)
    assert same_db(back, new)
    assert temp_files(tmp_path) == []


def _broken_savez(fh: Any, **arrays: Any) -> None:
    fh.write(b"PK\x03\x04 half an archive")
    raise OSError(28, "No space left on device")


def _interrupted_savez(fh: Any, **arrays: Any) -> None:
    fh.write(b"PK\x03\x04 half an archive")
    raise KeyboardInterrupt


def _fsync_fails(fd: int) -> None:
    raise OSError(5, "Input/output error")


def _replace_fails(src: Any, dst: Any) -> None:
    raise PermissionError(13, "Permission denied")


@pytest.mark.parametrize(
    ("target", "fake", "error"),
    [
        ("numpy.savez", _broken_savez, OSError),
        ("numpy.savez", _interrupted_savez, KeyboardInterrupt),
        ("os.fsync", _fsync_fails, OSError),
        ("os.replace", _replace_fails, PermissionError),
    ],
)
def test_a_failed_save_leaves_the_old_file_intact(tmp_path, monkeypatch, target, fake, error):
    path = tmp_path / "db.npz"
    old = sample_db(1)
    old.save(path)
    before = path.read_bytes()
    monkeypatch.setattr(target, fake)
    with pytest.raises(error):
        sample_db(2).save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert same_db(VisualMotorDatabase.load(path), old)
    assert temp_files(tmp_path) == [], "a failed save left its temporary file behind"


def test_save_to_a_missing_folder_or_onto_a_folder_is_an_os_error(tmp_path):
    db = sample_db()
    with pytest.raises(FileNotFoundError):
        db.save(tmp_path / "no" / "such" / "db.npz")
    folder = tmp_path / "db.npz"
    folder.mkdir()
    (folder / "keep").write_text("x")
    with pytest.raises(IsADirectoryError):
        db.save(folder)
    assert (folder / "keep").read_text() == "x"
    assert temp_files(tmp_path) == []


def test_load_of_a_missing_file_or_a_folder_is_an_os_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        VisualMotorDatabase.load(tmp_path / "nope.npz")
    with pytest.raises(IsADirectoryError):
        VisualMotorDatabase.load(tmp_path)


# =============================================================================================
# damaged files

@FUZZ
@given(cut=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_files_are_refused(tmp_path_factory, cut):
    raw = saved_sample()[0]
    path = tmp_path_factory.mktemp("trunc") / "db.npz"
    path.write_bytes(raw[: int(cut * len(raw))])
    assert load_or_error(path) is None


def central_directory_fields(raw: bytes) -> dict[str, list[int]]:
    """Byte offsets of "version needed", "flags" and "method" in each central-directory record.

    A zip central-directory record: the signature PK 1 2, version made by (2 bytes), version
    needed (2), general-purpose flags (2), compression method (2), ...
    """
    out: dict[str, list[int]] = {"version": [], "flags": [], "method": []}
    i = raw.find(b"PK\x01\x02")
    while i >= 0:
        out["version"].append(i + 6)
        out["flags"].append(i + 8)
        out["method"].append(i + 10)
        i = raw.find(b"PK\x01\x02", i + 4)
    return out


def _zip_feature_bytes(raw: bytes) -> set[int]:
    fields = central_directory_fields(raw)
    return {j for starts in fields.values() for i in starts for j in (i, i + 1)}


@FUZZ
@given(pos=st.floats(0.0, 1.0, exclude_max=True), flip=st.integers(1, 255))
def test_a_flipped_byte_is_refused_or_harmless(tmp_path_factory, pos, flip):
    # The archive's CRCs cover the data; a flip elsewhere (a timestamp) may load, but only
    # as the very database that was saved. Flips of the zip feature fields (version needed,
    # flags, compression method) hit a known bug, tested on its own below.
    raw = bytearray(saved_sample()[0])
    at = int(pos * len(raw))
    assume(at not in _zip_feature_bytes(bytes(raw)))
    raw[at] ^= flip
    path = tmp_path_factory.mktemp("flip") / "db.npz"
    path.write_bytes(bytes(raw))
    back = load_or_error(path)
    assert back is None or same_db(back, sample_db())


@FUZZ
@given(blob=st.binary(max_size=300))
def test_random_bytes_are_refused(tmp_path_factory, blob):
    path = tmp_path_factory.mktemp("blob") / "db.npz"
    path.write_bytes(blob)
    assert load_or_error(path) is None


_KEYS = ["magic", "format_version", "n_joints", "n_features", "repeat_tol", "buffer_size",
         "q", "s", "field_names", "field.occupied", "field.inlier"]

small_arrays = hnp.arrays(
    dtype=st.one_of(hnp.integer_dtypes(endianness="="), hnp.floating_dtypes(endianness="="),
                    hnp.boolean_dtypes(), hnp.unicode_string_dtypes(max_len=30),
                    hnp.complex_number_dtypes(endianness="=")),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6),
)


@st.composite
def tampered_entries(draw):
    """A saved database's entries with some dropped, recast or replaced by random arrays."""
    entries = dict(saved_sample()[1])
    for key in draw(st.lists(st.sampled_from(_KEYS + ["junk", "q.extra"]), min_size=1,
                             max_size=3, unique=True)):
        action = draw(st.sampled_from(["drop", "replace", "cast"]))
        if action == "drop":
            entries.pop(key, None)
        elif action == "cast" and key in entries:
            dtype = draw(st.sampled_from(["float32", "int64", "<U8", "bool", "complex128"]))
            with np.errstate(all="ignore"), contextlib.suppress(ValueError, TypeError):
                entries[key] = entries[key].astype(dtype)
        else:
            entries[key] = draw(small_arrays)
    return entries


@FUZZ
@given(entries=tampered_entries())
def test_tampered_archives_are_refused_or_valid(tmp_path_factory, entries):
    path = tmp_path_factory.mktemp("tamper") / "db.npz"
    write_npz(path, entries)
    back = load_or_error(path)
    if back is not None:
        check_invariants(back)


def _write_with(path: Path, writer: Callable[[Any], Any]) -> None:
    with open(path, "wb") as fh:
        writer(fh)


@pytest.mark.parametrize(
    "writer",
    [
        lambda fh: np.savez(fh, a=np.arange(3), b=np.eye(2)),
        lambda fh: np.savez(fh),
        lambda fh: np.save(fh, np.arange(3)),  # a single .npy array
        lambda fh: fh.write(b"q,s\n1,2\n"),
        lambda fh: fh.write(b""),
        lambda fh: zipfile.ZipFile(fh, "w").writestr("readme.txt", "hi"),
        lambda fh: zipfile.ZipFile(fh, "w").writestr("q.npy", b"\x93NUMPY garbage"),
        lambda fh: write_npz(fh, {**saved_sample()[1], "format_version": np.array(99)}),
        lambda fh: write_npz(fh, {**saved_sample()[1],
                                  "magic": np.array("uvsopt.SomethingElse")}),
    ],
    ids=["foreign", "empty_archive", "npy", "csv", "empty_file", "zip_of_text",
         "zip_of_garbage", "future_version", "other_magic"],
)
def test_foreign_archives_and_arrays_are_refused(tmp_path, writer):
    path = tmp_path / "db.npz"
    _write_with(path, writer)
    assert load_or_error(path) is None


@pytest.mark.parametrize("key", _KEYS)
def test_pickle_bearing_archives_are_refused_without_unpickling(tmp_path, key):
    marker = tmp_path / "unpickled"
    entries = valid_entries(sample_db(), tmp_path)
    entries[key] = np.array([Trap(marker)], dtype=object)
    path = tmp_path / "db.npz"
    write_npz(path, entries, allow_pickle=True)
    assert pickle.loads(pickle.dumps(Trap(tmp_path / "probe"))) is None  # the trap works
    assert (tmp_path / "probe").is_dir()
    assert load_or_error(path) is None
    assert not marker.exists(), "load unpickled an object"


def test_a_bare_pickle_or_pickled_npy_is_refused_without_unpickling(tmp_path):
    marker = tmp_path / "unpickled"
    bare = tmp_path / "bare.npz"
    bare.write_bytes(pickle.dumps({"q": Trap(marker)}))
    npy = tmp_path / "obj.npz"
    with open(npy, "wb") as fh:
        np.save(fh, np.array([Trap(marker)], dtype=object), allow_pickle=True)
    for path in (bare, npy):
        assert load_or_error(path) is None
    assert not marker.exists()


@pytest.mark.parametrize(("field", "flip"), [("flags", 0x01), ("flags", 0x20), ("flags", 0x40),
                                             ("method", 0x01), ("version", 0x40)])
def test_load_refuses_unsupported_zip_features(tmp_path, field, flip):
    raw = bytearray(saved_sample()[0])
    raw[central_directory_fields(bytes(raw))[field][-1]] ^= flip  # the last member's record
    path = tmp_path / "db.npz"
    path.write_bytes(bytes(raw))
    assert load_or_error(path) is None


def test_load_refuses_repeated_samples(tmp_path):
    entries = valid_entries(sample_db(), tmp_path)
    for key in ("q", "s", "field.occupied", "field.inlier"):
        entries[key] = np.vstack([entries[key], entries[key][:1]])
    path = tmp_path / "db.npz"
    write_npz(path, entries)
    assert load_or_error(path) is None


@pytest.mark.parametrize("key", ["n_joints", "buffer_size"])
def test_load_refuses_absurd_sizes(tmp_path, key):
    entries = valid_entries(sample_db(), tmp_path)
    entries[key] = np.array(2**62, dtype=np.int64)
    path = tmp_path / "db.npz"
    write_npz(path, entries)
    assert load_or_error(path) is None


def test_load_refuses_a_lying_array_header(tmp_path):
    entries = valid_entries(sample_db(), tmp_path)
    path = tmp_path / "db.npz"
    buf = io.BytesIO()
    np.save(buf, np.zeros((1, 3)))
    header = buf.getvalue()[:-24].replace(b"(1, 3)", b"(1000000000000000, 3)")
    with zipfile.ZipFile(path, "w") as z:
        for key, value in entries.items():
            if key != "q":
                b = io.BytesIO()
                np.save(b, value)
                z.writestr(f"{key}.npy", b.getvalue())
        z.writestr("q.npy", header)
    assert load_or_error(path) is None


@pytest.mark.parametrize("path", [None, 3])
def test_load_and_save_name_a_bad_path(path):
    from uvsopt.errors import InputTypeError

    with pytest.raises(InputTypeError, match="path"):
        VisualMotorDatabase.load(path)
    with pytest.raises(InputTypeError, match="path"):
        sample_db().save(path)


# =============================================================================================
# scenario files

_bare = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,8}", fullmatch=True)
_scalars = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1),
                     st.floats(allow_nan=True, allow_infinity=True),
                     st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=6))
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=3)
                       | st.dictionaries(_bare, inner, max_size=3), max_leaves=8)


def _toml(v: Any) -> str:
    import json
    import math

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"


@st.composite
def scenario_documents(draw):
    """TOML documents mixing the scenario's keys (right and wrong types) and stray keys."""
    keys = draw(st.lists(st.sampled_from(sorted(k for k in SCHEMA if k)) | _bare, max_size=5,
                         unique=True))
    lines = []
    for k in keys:
        default = SCHEMA.get(k)
        if isinstance(default, dict) and draw(st.booleans()):
            known = sorted(s for s in default if s)
            names = st.sampled_from(known) | _bare if known else _bare
            sub = {sk: draw(_values) for sk in draw(st.lists(names, max_size=3, unique=True))}
            lines.append(f"{k} = {_toml(sub)}")
        else:
            lines.append(f"{k} = {_toml(draw(_values))}")
    return "\n".join(lines) + "\n"


@FUZZ
@given(doc=scenario_documents())
def test_random_scenario_files_load_or_are_refused(tmp_path_factory, doc):
    path = tmp_path_factory.mktemp("toml") / "sc.toml"
    path.write_text(doc, encoding="utf-8")
    with no_hang():
        try:
            cfg = load_scenario(path)
        except ScenarioError:
            return
    assert set(cfg) == set(SCHEMA)
    for table, schema in SCHEMA.items():
        if isinstance(schema, dict) and table != "experiment":
            for key, value in cfg[table].items():
                default = schema.get(key, schema.get(""))
                assert typed_like(value, default), f"{table}.{key} = {value!r}"
        elif not isinstance(schema, (dict, list)):
            assert typed_like(cfg[table], schema), f"{table} = {cfg[table]!r}"


def typed_like(value: Any, default: Any) -> bool:
    """Whether a loaded value has the type the schema's default fixes."""
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, float):
        return isinstance(value, float)
    if isinstance(default, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(default, str):
        return isinstance(value, str)
    if isinstance(default, list):
        item = default[0] if default else 0.0
        return isinstance(value, list) and all(typed_like(x, item) for x in value)
    return isinstance(value, dict)


@FUZZ
@given(text=st.text(max_size=200))
def test_any_text_file_loads_or_is_refused(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("text") / "sc.toml"
    path.write_text(text, encoding="utf-8")
    with no_hang():
        try:
            load_scenario(path)
        except ScenarioError as e:
            assert str(e)


@pytest.mark.parametrize("kind", ["latin1", "binary", "folder"])
def test_unreadable_scenario_files_are_scenario_errors(tmp_path, kind):
    path = tmp_path / "sc.toml"
    if kind == "latin1":
        path.write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    elif kind == "binary":
        path.write_bytes(b"\xff\xfe\x00\x01" * 8)
    else:
        path.mkdir()
    with pytest.raises(ScenarioError, match="sc.toml"):
        load_scenario(path)

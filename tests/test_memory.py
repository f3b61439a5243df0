"""Tests of uvsopt.memory.VisualMotorDatabase: storage, repeats, exact neighbours, files."""

from __future__ import annotations

import os
import pickle
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import DatabaseFileError, InputError, InputTypeError
from uvsopt.memory import FORMAT_VERSION, VisualMotorDatabase

N, M = 3, 4


def brute_distances(db: VisualMotorDatabase, q: np.ndarray) -> np.ndarray:
    return np.sqrt(((np.asarray(db.q) - q) ** 2).sum(axis=1))


def assert_exact_knn(db: VisualMotorDatabase, q: np.ndarray, k: int, idx, dist) -> None:
    """idx/dist are a k-nearest set of q: brute-force distances, ascending, ties aside."""
    ref = brute_distances(db, q)
    n_out = min(k, len(db))
    assert idx.shape == dist.shape == (n_out,)
    assert len(set(idx.tolist())) == n_out
    np.testing.assert_allclose(dist, np.sort(ref)[:n_out], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref[idx], dist, rtol=0, atol=1e-12)
    assert np.all(np.diff(dist) >= 0)


def sequential_accept(rows: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """The repeat rule written plainly: keep a row unless it is within tol of a kept one."""
    kept: list[np.ndarray] = []
    for r in rows:
        if not any(np.max(np.abs(r - p)) <= tol for p in kept):
            kept.append(r)
    return kept


# Coarse grid values produce repeats and distance ties; free floats produce the generic case.
coord = st.one_of(
    st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0]),
    st.floats(-1.0, 1.0, allow_nan=False, width=64),
)
joint = st.lists(coord, min_size=N, max_size=N).map(np.array)
op = st.one_of(
    st.tuples(st.just("add"), joint),
    st.tuples(st.just("extend"), st.lists(joint, min_size=0, max_size=7)),
)


@settings(max_examples=60, deadline=None)
@given(
    ops=st.lists(op, min_size=1, max_size=25),
    buffer_size=st.integers(1, 6),
    tol=st.sampled_from([0.0, 0.1]),
    queries=st.lists(joint, min_size=1, max_size=3),
    k=st.integers(1, 12),
)
def test_interleaved_adds_store_the_sequential_rule_and_search_exactly(
    ops, buffer_size, tol, queries, k
):
    db = VisualMotorDatabase(N, M, repeat_tol=tol, buffer_size=buffer_size)
    offered: list[np.ndarray] = []
    for kind, value in ops:
        if kind == "add":
            db.add(value, np.full(M, float(len(offered))))
            offered.append(value)
        else:
            Q = np.array(value).reshape(-1, N)
            S = np.arange(len(offered), len(offered) + len(Q), dtype=float)[:, None] * np.ones(M)
            db.extend(Q, S)
            offered.extend(Q)
    expected = sequential_accept(offered, tol)
    np.testing.assert_array_equal(db.q, np.array(expected).reshape(-1, N))
    assert len(db) == len(expected)
    for q in queries:
        idx, dist = db.neighbours(q, k)
        assert_exact_knn(db, q, k, idx, dist)
        if len(db):
            assert db.nearest_distance(q) == pytest.approx(brute_distances(db, q).min(), abs=1e-12)
        r = 0.7
        ridx, rdist = db.radius(q, r)
        ref = brute_distances(db, q)
        assert set(ridx.tolist()) == set(np.flatnonzero(ref <= r).tolist())
        np.testing.assert_allclose(rdist, ref[ridx], atol=1e-12)
        assert np.all(np.diff(rdist) >= 0)
    bidx, bdist = db.neighbours_batch(np.array(queries), k)
    assert bidx.shape == bdist.shape == (len(queries), min(k, len(db)))
    for row, q in enumerate(queries):
        assert_exact_knn(db, q, k, bidx[row], bdist[row])


@settings(max_examples=40, deadline=None)
@given(rows=st.lists(joint, min_size=0, max_size=30), tol=st.sampled_from([0.0, 0.1, 0.6]))
def test_extend_accepts_exactly_what_a_loop_of_add_accepts(rows, tol):
    Q = np.array(rows).reshape(-1, N)
    S = np.arange(len(Q) * M, dtype=float).reshape(-1, M)
    one = VisualMotorDatabase(N, M, repeat_tol=tol, buffer_size=4)
    one.add([5.0, 5.0, 5.0], np.zeros(M))
    many = one.copy()
    accepted = [one.add(q, s) for q, s in zip(Q, S, strict=True)]
    assert many.extend(Q, S) == sum(accepted)
    np.testing.assert_array_equal(many.q, one.q)
    np.testing.assert_array_equal(many.s, one.s)


def test_thousands_of_single_adds_keep_exact_neighbours_and_amortised_growth():
    rng = np.random.default_rng(3)
    db = VisualMotorDatabase(4, 2, buffer_size=50)
    capacities = set()
    for q in rng.uniform(-2, 2, (3000, 4)):
        assert db.add(q, q[:2])
        capacities.add(db._q.shape[0])
    # Doubling: a logarithmic number of reallocations, not one per insert.
    assert len(capacities) <= int(np.log2(3000)) + 1
    assert 0 < len(db) - db._n_tree <= 50 or len(db) == db._n_tree
    for q in rng.uniform(-2, 2, (20, 4)):
        idx, dist = db.neighbours(q, 100)
        ref = brute_distances(db, q)
        np.testing.assert_array_equal(idx, np.argsort(ref)[:100])
        np.testing.assert_allclose(dist, np.sort(ref)[:100], atol=1e-12)
    bidx, _ = db.neighbours_batch(rng.uniform(-2, 2, (5, 4)), 7)
    assert bidx.shape == (5, 7)


# ---------------------------------------------------------------- repeats


@pytest.mark.parametrize("buffer_size", [1, 100], ids=["stored-in-tree", "stored-in-buffer"])
def test_repeat_rejection_is_inclusive_infinity_norm(buffer_size):
    db = VisualMotorDatabase(2, 2, repeat_tol=0.25, buffer_size=buffer_size)
    assert db.add([0.5, 0.5], [1.0, 1.0])
    assert db.add([9.0, 9.0], [1.0, 1.0])  # pushes the first sample into the tree when 1
    assert not db.add([0.5, 0.5], [2.0, 2.0])  # exact duplicate
    assert not db.add([0.75, 0.25], [2.0, 2.0])  # infinity norm exactly 0.25: within
    assert db.add([0.75, 0.2], [2.0, 2.0])  # 0.3 in one joint: not a repeat
    assert not db.add([0.74, 0.2 + 1e-3], [2.0, 2.0])  # now a repeat of the new sample
    assert len(db) == 3
    np.testing.assert_array_equal(db.s[0], [1.0, 1.0])  # the rejected reading changed nothing
    # Euclidean distance 0.35 > 0.25, but the infinity norm 0.25 counts.
    assert not db.add([0.25, 0.75], [0.0, 0.0])


def test_extend_rejects_repeats_inside_the_batch_and_against_stored():
    db = VisualMotorDatabase(1, 1, repeat_tol=0.1, buffer_size=2)
    db.extend([[0.0], [1.0], [2.0]], [[0.0], [1.0], [2.0]])  # in the tree
    db.add([3.0], [3.0])  # in the buffer
    Q = [[0.05], [3.05], [5.0], [5.08], [5.16], [6.0]]
    # 5.16 is within 0.1 of the rejected 5.08 only, so it is kept (as add would keep it).
    assert db.extend(Q, np.zeros((6, 1))) == 3
    np.testing.assert_array_equal(db.q.ravel(), [0.0, 1.0, 2.0, 3.0, 5.0, 5.16, 6.0])


def test_zero_tolerance_rejects_exact_duplicates_only():
    db = VisualMotorDatabase(2, 2, repeat_tol=0.0)
    assert db.add([0.1, 0.2], [0.0, 0.0])
    assert not db.add([0.1, 0.2], [0.0, 0.0])
    assert db.add([0.1, np.nextafter(0.2, 1.0)], [0.0, 0.0])
    assert db.extend([[0.3, 0.3], [0.3, 0.3]], np.zeros((2, 2))) == 1


# ---------------------------------------------------------------- queries: edge cases


def test_k_larger_than_the_database_returns_all_samples_sorted():
    db = VisualMotorDatabase(1, 1, buffer_size=2)
    db.extend([[3.0], [1.0], [2.0], [10.0]], np.zeros((4, 1)))
    idx, dist = db.neighbours([0.0], 100)
    np.testing.assert_array_equal(idx, [1, 2, 0, 3])
    np.testing.assert_array_equal(dist, [1.0, 2.0, 3.0, 10.0])
    idx, dist = db.neighbours([2.9], 1)
    assert idx.tolist() == [0] and dist.shape == (1,)
    bidx, bdist = db.neighbours_batch([[0.0], [9.0]], 100)
    np.testing.assert_array_equal(bidx, [[1, 2, 0, 3], [3, 0, 2, 1]])
    np.testing.assert_allclose(bdist[1], [1.0, 6.0, 7.0, 8.0])


def test_empty_database_queries():
    db = VisualMotorDatabase(2, 2)
    idx, dist = db.neighbours([0.0, 0.0], 5)
    assert idx.shape == dist.shape == (0,) and idx.dtype == np.intp
    assert db.neighbours_batch(np.zeros((3, 2)), 5)[0].shape == (3, 0)
    assert db.radius([0.0, 0.0], 1.0)[0].shape == (0,)
    assert db.nearest_distance([0.0, 0.0]) == np.inf
    assert len(db) == 0 and db.q.shape == (0, 2) and db.s.shape == (0, 2)


@pytest.mark.parametrize("buffer_size", [1, 100], ids=["tree", "buffer"])
def test_radius_includes_the_boundary_and_sorts(buffer_size):
    db = VisualMotorDatabase(1, 1, buffer_size=buffer_size)
    db.extend([[0.0], [0.5], [-1.0], [2.0]], np.zeros((4, 1)))
    idx, dist = db.radius([0.0], 1.0)
    np.testing.assert_array_equal(idx, [0, 1, 2])
    np.testing.assert_array_equal(dist, [0.0, 0.5, 1.0])


def test_nan_features_are_stored_and_nan_joints_refused():
    db = VisualMotorDatabase(2, 4)
    s = np.array([1.0, np.nan, np.nan, 4.0])
    assert db.add([0.0, 0.0], s)
    np.testing.assert_array_equal(db.s[0], s)
    with pytest.raises(InputError, match=r"^q must not contain NaN"):
        db.add([np.nan, 0.0], s)
    with pytest.raises(InputError, match=r"^Q must not contain NaN"):
        db.extend([[np.nan, 0.0]], [s])
    with pytest.raises(InputError, match=r"^q must not contain NaN"):
        db.neighbours([0.0, np.nan], 1)


# ---------------------------------------------------------------- fields, views, copies


def test_fields_default_to_nan_store_bools_and_follow_rejections():
    db = VisualMotorDatabase(1, 2, repeat_tol=0.1, fields={"occupied": 1, "inlier": 2})
    db.add([0.0], [0.0, 0.0], occupied=True)
    db.add([1.0], [0.0, 0.0], inlier=[True, False])
    db.extend(
        [[2.0], [2.05], [3.0]],
        np.zeros((3, 2)),
        occupied=[False, True, True],
        inlier=[[1, 1], [0, 0], [0, 1]],
    )
    np.testing.assert_array_equal(db.field("occupied"), [[1.0], [np.nan], [0.0], [1.0]])
    np.testing.assert_array_equal(
        db.field("inlier"), [[np.nan, np.nan], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    )
    db.set_field("occupied", [0, 0, 0, 0])
    db.set_field("inlier", [[7.0, 8.0]], idx=[2])
    db.set_field("occupied", [1.0], idx=np.array([False, True, False, False]))
    np.testing.assert_array_equal(db.field("occupied").ravel(), [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(db.field("inlier")[2], [7.0, 8.0])
    assert db.fields == {"occupied": 1, "inlier": 2}


def test_views_are_read_only():
    db = VisualMotorDatabase(2, 2, fields={"f": 1})
    db.add([0.0, 0.0], [1.0, 1.0], f=1.0)
    for view in (db.q, db.s, db.field("f")):
        assert not view.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            view[0, 0] = 5.0
    assert db.add([1.0, 1.0], [2.0, 2.0])  # the store itself stays writable


def test_copy_is_independent_and_subset_keeps_rows_in_order():
    db = VisualMotorDatabase(1, 1, repeat_tol=0.01, buffer_size=3, fields={"f": 1})
    db.extend([[0.0], [1.0], [2.0], [3.0]], [[0.0], [10.0], [20.0], [30.0]], f=[0, 1, 2, 3])
    twin = db.copy()
    twin.add([4.0], [40.0])
    twin.set_field("f", [9.0], idx=[0])
    assert len(db) == 4 and db.field("f")[0, 0] == 0.0
    part = db.subset([3, 1])
    np.testing.assert_array_equal(part.q.ravel(), [3.0, 1.0])
    np.testing.assert_array_equal(part.s.ravel(), [30.0, 10.0])
    np.testing.assert_array_equal(part.field("f").ravel(), [3.0, 1.0])
    assert part.repeat_tol == 0.01 and part.buffer_size == 3
    assert part.neighbours([0.9], 1)[0].tolist() == [1]
    assert not part.add([3.005], [0.0])  # repeats are still checked after a subset
    masked = db.subset(np.array([True, False, True, False]))
    np.testing.assert_array_equal(masked.q.ravel(), [0.0, 2.0])


# ---------------------------------------------------------------- bad input


def make_db() -> VisualMotorDatabase:
    db = VisualMotorDatabase(N, M, fields={"flag": 1})
    db.add(np.zeros(N), np.zeros(M))
    return db


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda db: db.add(np.zeros(N + 1), np.zeros(M)), InputError, r"^q must have shape \(3,\)"),
        (lambda db: db.add(np.ones(N), np.zeros(M - 1)), InputError, r"^s must have shape \(4,\)"),
        (lambda db: db.add(np.ones(N), np.full(M, np.inf)), InputError, r"^s must be finite"),
        (lambda db: db.add("abc", np.zeros(M)), InputTypeError, r"^q must be an array"),
        (
            lambda db: db.add(np.ones(N), np.zeros(M), colour=1),
            InputError,
            r"unknown field 'colour'",
        ),
        (lambda db: db.add(np.ones(N), np.zeros(M), flag=[1, 2]), InputError, r"field flag"),
        (lambda db: db.extend(np.ones((2, N + 1)), np.zeros((2, M))), InputError, r"^Q must have"),
        (
            lambda db: db.extend(np.ones((2, N)), np.zeros((3, M))),
            InputError,
            r"^S must have shape",
        ),
        (
            lambda db: db.extend(np.ones((2, N)), np.zeros((2, M)), flag=[1, 2, 3]),
            InputError,
            r"field flag must have shape \(2, 1\)",
        ),
        (lambda db: db.neighbours(np.zeros(N), 0), InputError, r"^k must be > 0"),
        (lambda db: db.neighbours(np.zeros(N), 2.5), InputTypeError, r"^k must be an int"),
        (lambda db: db.neighbours(np.zeros((2, N)), 1), InputError, r"^q must have shape"),
        (lambda db: db.neighbours_batch(np.zeros(N), 1), InputError, r"^Q must have shape"),
        (lambda db: db.neighbours_batch(np.zeros((1, N)), -3), InputError, r"^k must be > 0"),
        (lambda db: db.radius(np.zeros(N), -1.0), InputError, r"^r must be >= 0"),
        (lambda db: db.nearest_distance(np.zeros(N - 1)), InputError, r"^q must have shape"),
        (lambda db: db.estimate(np.zeros(N), k=0), InputError, r"^k must be > 0"),
        (lambda db: db.field("nope"), InputError, r"'nope' is not a field"),
        (lambda db: db.set_field("flag", [1.0, 2.0]), InputError, r"field flag must have shape"),
        (lambda db: db.set_field("flag", [1.0], idx=[5]), InputError, r"^idx must lie in"),
        (lambda db: db.set_field("flag", [1.0], idx=[0.5]), InputTypeError, r"^idx must be"),
        (lambda db: db.subset([0, 0]), InputError, r"^idx must not repeat"),
        (lambda db: db.subset(np.array([True, False])), InputError, r"^idx as a boolean mask"),
    ],
)
def test_bad_input_names_the_argument(call, error, message):
    with pytest.raises(error, match=message):
        call(make_db())


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"n_joints": 0, "n_features": 2}, InputError, r"^n_joints must be > 0"),
        ({"n_joints": 2, "n_features": 2.0}, InputTypeError, r"^n_features must be an int"),
        ({"n_joints": 2, "n_features": 2, "repeat_tol": -1e-3}, InputError, r"^repeat_tol"),
        ({"n_joints": 2, "n_features": 2, "buffer_size": 0}, InputError, r"^buffer_size"),
        ({"n_joints": 2, "n_features": 2, "fields": {"q": 1}}, InputError, r"reserved"),
        ({"n_joints": 2, "n_features": 2, "fields": {"a b": 1}}, InputError, r"identifier"),
        ({"n_joints": 2, "n_features": 2, "fields": {"w": 0}}, InputError, r"fields\['w'\]"),
        ({"n_joints": 2, "n_features": 2, "fields": [("w", 1)]}, InputTypeError, r"^fields"),
    ],
)
def test_bad_settings_name_the_argument(kwargs, error, message):
    with pytest.raises(error, match=message):
        VisualMotorDatabase(**kwargs)


# ---------------------------------------------------------------- files


def filled_db() -> VisualMotorDatabase:
    rng = np.random.default_rng(7)
    db = VisualMotorDatabase(4, 6, repeat_tol=1e-4, buffer_size=8, fields={"inlier": 3, "occ": 1})
    Q = rng.uniform(-2, 2, (30, 4))
    S = rng.normal(300, 50, (30, 6))
    S[rng.random(S.shape) < 0.2] = np.nan
    inlier = (rng.random((30, 3)) < 0.5).astype(float)
    inlier[::5] = np.nan
    db.extend(Q[:20], S[:20], inlier=inlier[:20])
    for i in range(20, 30):  # part in the tree, part in the buffer at save time
        db.add(Q[i], S[i], inlier=inlier[i], occ=i % 2)
    return db


def test_save_load_round_trip_is_bit_for_bit(tmp_path):
    db = filled_db()
    path = tmp_path / "memory.npz"
    db.save(path)
    back = VisualMotorDatabase.load(path)
    for a, b in [(db.q, back.q), (db.s, back.s)] + [
        (db.field(n), back.field(n)) for n in ("inlier", "occ")
    ]:
        assert a.dtype == b.dtype == np.float64 and a.shape == b.shape
        assert a.tobytes() == b.tobytes()  # NaN payloads included
    assert (back.n_joints, back.n_features, back.repeat_tol, back.buffer_size) == (4, 6, 1e-4, 8)
    assert back.fields == {"inlier": 3, "occ": 1}
    q = np.array([0.1, -0.2, 0.3, 0.0])
    np.testing.assert_array_equal(back.neighbours(q, 10)[0], db.neighbours(q, 10)[0])
    assert not back.add(db.q[3] + 1e-5, np.zeros(6))  # repeat rule survives the file
    assert [p.name for p in tmp_path.iterdir()] == ["memory.npz"]  # no temporary left


def test_save_and_load_an_empty_database(tmp_path):
    path = os.path.join(tmp_path, "empty.npz")
    VisualMotorDatabase(2, 4).save(path)
    back = VisualMotorDatabase.load(path)
    assert len(back) == 0 and back.q.shape == (0, 2) and back.s.shape == (0, 4)
    assert back.add([0.0, 0.0], np.zeros(4))


def test_failed_save_leaves_the_old_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "memory.npz"
    old = filled_db()
    old.save(path)
    before = path.read_bytes()

    def broken_savez(file, **arrays):
        file.write(b"PK\x03\x04 half an archive")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(np, "savez", broken_savez)
    new = VisualMotorDatabase(4, 6)
    new.add(np.zeros(4), np.zeros(6))
    with pytest.raises(RuntimeError, match="disk on fire"):
        new.save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["memory.npz"]
    monkeypatch.undo()
    assert len(VisualMotorDatabase.load(path)) == len(old)


def test_save_into_a_missing_folder_raises_oserror_and_writes_nothing(tmp_path):
    with pytest.raises(OSError):
        filled_db().save(tmp_path / "no" / "such" / "folder" / "db.npz")
    assert list(tmp_path.iterdir()) == []


def valid_arrays() -> dict[str, np.ndarray]:
    return {
        "magic": np.array("uvsopt.VisualMotorDatabase"),
        "format_version": np.array(FORMAT_VERSION),
        "n_joints": np.array(2),
        "n_features": np.array(2),
        "repeat_tol": np.array(1e-6),
        "buffer_size": np.array(16),
        "q": np.zeros((3, 2)) + np.arange(3)[:, None],
        "s": np.zeros((3, 2)),
        "field_names": np.array([], dtype=np.str_),
    }


def test_the_hand_written_valid_file_loads(tmp_path):
    # Guards the corruption cases below: each differs from this file in one entry only.
    path = tmp_path / "ok.npz"
    np.savez(path, **valid_arrays())
    assert len(VisualMotorDatabase.load(path)) == 3


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"magic": np.array("something else")}, "marker"),
        ({"format_version": np.array(FORMAT_VERSION + 1)}, "format version 2 is not supported"),
        ({"n_joints": np.array(2.5)}, "n_joints"),
        ({"q": np.zeros((3, 3))}, r"'q' must be float64 of shape \(P, 2\)"),
        ({"q": np.zeros((3, 2), dtype=np.float32)}, "'q' must be float64"),
        ({"q": np.full((3, 2), np.nan)}, "'q' holds non-finite"),
        ({"s": np.zeros((4, 2))}, "q has 3 rows but s has 4"),
        ({"s": np.full((3, 2), np.inf)}, "'s' holds infinite"),
        ({"field_names": np.array(["f"])}, "'field.f'"),
        ({"repeat_tol": np.array(-1.0)}, "repeat_tol"),
    ],
)
def test_inconsistent_files_raise_database_file_error_naming_the_file(tmp_path, change, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **(valid_arrays() | change))
    with pytest.raises(DatabaseFileError, match=message) as info:
        VisualMotorDatabase.load(path)
    assert str(path) in str(info.value)


def test_missing_entries_and_foreign_archives_are_refused(tmp_path):
    for key in ("magic", "q", "s", "n_features", "field_names"):
        path = tmp_path / f"no_{key}.npz"
        np.savez(path, **{k: v for k, v in valid_arrays().items() if k != key})
        with pytest.raises(DatabaseFileError, match="no_" + key):
            VisualMotorDatabase.load(path)
    foreign = tmp_path / "weights.npz"
    np.savez(foreign, W=np.eye(3), b=np.zeros(3))
    with pytest.raises(DatabaseFileError, match="foreign"):
        VisualMotorDatabase.load(foreign)


def test_not_an_archive_truncated_or_empty_files_are_refused(tmp_path):
    good = tmp_path / "good.npz"
    filled_db().save(good)
    data = good.read_bytes()
    cases = {
        "truncated.npz": data[: len(data) // 2],
        "tail_cut.npz": data[:-40],
        "empty.npz": b"",
        "text.npz": b"hello, this is not a database\n" * 20,
        "garbage.npz": bytes(range(256)) * 4,
    }
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(DatabaseFileError) as info:
            VisualMotorDatabase.load(path)
        assert name in str(info.value)
    npy = tmp_path / "array.npy"
    np.save(npy, np.zeros((3, 2)))
    with pytest.raises(DatabaseFileError, match="single .npy array"):
        VisualMotorDatabase.load(npy)
    with pytest.raises(FileNotFoundError):
        VisualMotorDatabase.load(tmp_path / "missing.npz")


class _Trap:
    """Unpickling this creates a folder: proof that load ran pickle."""

    def __init__(self, folder: str) -> None:
        self.folder = folder

    def __reduce__(self):
        return (os.mkdir, (self.folder,))


def test_load_never_unpickles(tmp_path):
    trap = str(tmp_path / "unpickled")
    # An object array inside an otherwise valid archive...
    path = tmp_path / "objects.npz"
    arrays = valid_arrays()
    arrays["q"] = np.array([[_Trap(trap), 0.0]] * 3, dtype=object)
    np.savez(path, **arrays)
    with pytest.raises(DatabaseFileError, match="pickled data") as info:
        VisualMotorDatabase.load(path)
    assert str(path) in str(info.value)
    # ...and a bare pickle file.
    raw = tmp_path / "raw.npz"
    raw.write_bytes(pickle.dumps(_Trap(trap)))
    with pytest.raises(DatabaseFileError, match="raw.npz"):
        VisualMotorDatabase.load(raw)
    assert not os.path.exists(trap)
    assert zipfile.is_zipfile(path)  # the first case really was an archive


# ---------------------------------------------------------------- estimation wiring


@pytest.fixture
def stub_outliers(monkeypatch):
    """Stand-ins for the estimators the database calls, recording what it passes them."""
    import uvsopt.memory

    calls: dict[str, tuple] = {}

    def local_estimate(q, s, q_nb, s_nb, **kwargs):
        calls["single"] = (q, s, q_nb, s_nb, kwargs)
        return "single-result"

    def estimate_in_chunks(Q, S, neighbours, *, t0, **kwargs):
        Q_nb, S_nb = neighbours(0, len(Q))
        calls["batch"] = (Q, S, Q_nb, S_nb, kwargs)
        return "batch-result"

    monkeypatch.setattr(uvsopt.memory, "local_estimate", local_estimate)
    monkeypatch.setattr(uvsopt.memory, "estimate_in_chunks", estimate_in_chunks)
    return calls


def test_estimate_passes_the_k_nearest_samples(stub_outliers):
    rng = np.random.default_rng(11)
    db = VisualMotorDatabase(3, 4, buffer_size=16)
    Q = rng.uniform(-1, 1, (200, 3))
    db.extend(Q[:150], Q[:150] @ np.ones((3, 4)))
    for q in Q[150:]:
        db.add(q, q @ np.ones((3, 4)))
    q = np.array([0.1, 0.2, -0.3])
    s = np.array([1.0, np.nan, 2.0, 3.0])
    assert (
        db.estimate(q, s, k=25, estimator="bw", replacement="median", tol=1e-9) == "single-result"
    )
    q_in, s_in, q_nb, s_nb, kwargs = stub_outliers["single"]
    nearest = np.argsort(brute_distances(db, q))[:25]
    np.testing.assert_array_equal(q_nb, db.q[nearest])
    np.testing.assert_array_equal(s_nb, db.s[nearest])
    np.testing.assert_array_equal(q_in, q)
    assert s_in is s
    assert kwargs == {"estimator": "bw", "pointwise": True, "replacement": "median", "tol": 1e-9}
    db.estimate(q, pointwise=False)
    assert stub_outliers["single"][4] == {"estimator": "gm", "pointwise": False}
    assert stub_outliers["single"][2].shape == (100, 3)

    Qb = rng.uniform(-1, 1, (5, 3))
    assert db.estimate_batch(Qb, k=7, max_iter=3) == "batch-result"
    Q_in, S_in, Q_nb, S_nb, kwargs = stub_outliers["batch"]
    assert S_in is None and Q_nb.shape == (5, 7, 3) and S_nb.shape == (5, 7, 4)
    for b in range(5):
        np.testing.assert_array_equal(Q_nb[b], db.q[np.argsort(brute_distances(db, Qb[b]))[:7]])
    assert kwargs == {"estimator": "gm", "max_iter": 3}


def test_estimate_recovers_a_linear_visual_motor_map_and_replaces_an_offset_point():
    # Known answer with the real estimator: on s = A q + b every local fit is exact, and a
    # point offset by 100 px is an outlier whose first-order transfer is its true value.
    rng = np.random.default_rng(5)
    A = rng.normal(0.0, 100.0, (8, 4))
    b = rng.uniform(100.0, 500.0, 8)
    db = VisualMotorDatabase(4, 8, buffer_size=64)
    Q = rng.uniform(-1.0, 1.0, (1200, 4))
    db.extend(Q[:1000], Q[:1000] @ A.T + b)
    for q in Q[1000:]:
        db.add(q, q @ A.T + b)
    q = np.array([0.1, 0.2, -0.3, 0.05])
    s_true = A @ q + b
    s_seen = s_true.copy()
    s_seen[2:4] += 100.0
    est = db.estimate(q, s_seen, k=50, replacement="transfer")
    np.testing.assert_allclose(est.J, A, atol=1e-6)
    assert est.outlier_points.tolist() == [False, True, False, False]
    np.testing.assert_allclose(est.s, s_true, atol=1e-6)
    batch = db.estimate_batch(Q[:3] + 0.01, k=40)
    np.testing.assert_allclose(batch.J, np.broadcast_to(A, (3, 8, 4)), atol=1e-6)



def test_estimate_per_point_widens_a_point_out_of_view_in_the_nearest_samples():
    # s = A q + b; point 1 is out of view in every stored sample within 0.5 of the query but
    # 3, so its K rows are the nearest samples that track it, and its offset query reading is
    # labelled and replaced by its true value; the other points are estimate()'s.
    rng = np.random.default_rng(6)
    A = rng.normal(0.0, 100.0, (8, 4))
    b = rng.uniform(100.0, 500.0, 8)
    Q = rng.uniform(-1.0, 1.0, (3000, 4))
    S = Q @ A.T + b
    q = np.array([0.1, 0.2, -0.3, 0.05])
    near = np.argsort(np.linalg.norm(Q - q, axis=1))
    S[near[3:60], 2:4] = np.nan
    db = VisualMotorDatabase(4, 8)
    db.extend(Q, S)
    s_true = A @ q + b
    s_seen = s_true.copy()
    s_seen[2:4] += 100.0
    est = db.estimate_per_point(q, s_seen, k=50, min_seen=20)
    assert est.widened.tolist() == [False, True, False, False]
    assert est.rows.shape == (4, 50)
    assert est.outlier_points.tolist() == [False, True, False, False]
    np.testing.assert_allclose(est.s, s_true, atol=1e-6)
    np.testing.assert_allclose(est.J, A, atol=1e-6)
    ref = db.estimate(q, s_seen, k=50)
    np.testing.assert_array_equal(est.J[[0, 1, 4, 5, 6, 7]], ref.J[[0, 1, 4, 5, 6, 7]])
    # the shared K nearest hold 3 rows of point 1: too few to fit it
    assert ref.status == "too_few_neighbours" and np.isnan(ref.J[2:4]).all()
    assert est.status == "ok" and est.ok


# --- magnitudes beyond the squares' range, sizes beyond memory, files that lie ---------------


@pytest.mark.parametrize("buffer_size", [1, 100], ids=["tree", "buffer"])
def test_neighbours_are_exact_when_the_squared_distances_overflow(buffer_size):
    # |1e300 - 0|^2 overflows; the tree alone would report index n ("no neighbour") there.
    db = VisualMotorDatabase(1, 2, buffer_size=buffer_size)
    db.extend([[0.0], [1e300], [1.0]], np.ones((3, 2)))
    with np.errstate(over="ignore"):
        idx, dist = db.neighbours([0.0], 3)
        idx_b, dist_b = db.neighbours_batch([[0.0], [2.0]], 3)
        r_idx, r_dist = db.radius([0.0], 2e300)
    assert idx.tolist() == [0, 2, 1] and dist.tolist() == [0.0, 1.0, 1e300]
    assert idx_b.tolist() == [[0, 2, 1], [2, 0, 1]]
    np.testing.assert_array_equal(dist_b, [[0.0, 1.0, 1e300], [1.0, 2.0, 1e300 - 2.0]])
    assert r_idx.tolist() == [0, 2, 1] and r_dist.tolist() == [0.0, 1.0, 1e300]
    assert db.radius([0.0], 1e200)[0].tolist() == [0, 2]


def test_a_k_beyond_int64_returns_every_sample():
    db = VisualMotorDatabase(2, 2)
    db.extend(np.eye(2), np.zeros((2, 2)))
    assert db.neighbours([0.0, 0.0], 10**30)[0].tolist() == [0, 1]


@pytest.mark.parametrize(
    "kwargs",
    [dict(n_joints=2**62), dict(n_features=2**62), dict(buffer_size=2**62),
     dict(fields={"label": 2**62})],
)
def test_settings_that_cannot_be_allocated_are_input_errors(kwargs):
    args = dict(n_joints=2, n_features=2) | kwargs
    with pytest.raises(InputError, match="cannot be allocated"):
        VisualMotorDatabase(**args)


def test_repeats_are_found_in_a_crowded_slab_of_the_key_column():
    # Half the samples share q_0 = 0 (the widest column): the sorted-column slab of a query
    # there holds 200 rows, more than the slab check takes, and the tree decides.
    Q = np.column_stack([np.repeat([0.0, 10.0], 200), np.tile(np.linspace(-1, 1, 200), 2)])
    db = VisualMotorDatabase(2, 1, repeat_tol=2**-10, buffer_size=1)
    assert db.extend(Q, np.zeros((400, 1))) == 400
    assert not db.add(Q[7] + [0.0, 9e-4], [0.0])
    assert not db.add(Q[207] - [2**-10, 0.0], [0.0])  # inclusive bound, exact in binary
    assert db.add([0.0, 1.5], [0.0])
    assert db.add([5.0, 0.5], [0.0])


@pytest.mark.parametrize("path", [None, 3, 2.5])
def test_save_and_load_name_a_path_of_the_wrong_type(path):
    with pytest.raises(InputTypeError, match="path must be a str or an os.PathLike"):
        VisualMotorDatabase.load(path)
    with pytest.raises(InputTypeError, match="path must be a str or an os.PathLike"):
        VisualMotorDatabase(2, 2).save(path)


def test_a_compressed_archive_loads(tmp_path):
    path = tmp_path / "packed.npz"
    np.savez_compressed(path, **valid_arrays())
    np.testing.assert_array_equal(VisualMotorDatabase.load(path).q, valid_arrays()["q"])


def test_a_file_holding_repeats_is_refused(tmp_path):
    arrays = valid_arrays()
    arrays["q"] = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 5e-7]])  # within repeat_tol = 1e-6
    path = tmp_path / "repeats.npz"
    np.savez(path, **arrays)
    with pytest.raises(DatabaseFileError, match="samples 1 and 2 repeat each other"):
        VisualMotorDatabase.load(path)


def test_an_array_header_larger_than_its_data_is_refused_before_allocating(tmp_path):
    path = tmp_path / "lying.npz"
    np.savez(path, **valid_arrays())
    with zipfile.ZipFile(path) as z:
        members = {name: z.read(name) for name in z.namelist()}
    members["q.npy"] = members["q.npy"].replace(b"(3, 2)", b"(3000000000000000, 2)")
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    with pytest.raises(DatabaseFileError, match=r"declares shape \(3000000000000000, 2\)"):
        VisualMotorDatabase.load(path)


@pytest.mark.parametrize("with_s", [True, False])
def test_estimate_batch_in_chunks_equals_the_batch_estimate_on_its_neighbours(with_s):
    # 300 queries: three chunks of the chunked search-and-estimate, against one call of
    # local_estimate_batch on the neighbours found by neighbours_batch.
    from uvsopt.estimation.outliers import local_estimate_batch

    rng = np.random.default_rng(12)
    A = rng.normal(size=(4, 3)) * 50
    Q = rng.uniform(-1, 1, (600, 3))
    S = Q @ A.T + rng.normal(0, 0.5, (600, 4))
    S[::4, :2] += 100.0
    db = VisualMotorDatabase(3, 4, buffer_size=64)
    db.extend(Q[:500], S[:500])
    for q, s in zip(Q[500:], S[500:], strict=True):
        db.add(q, s)
    Qb = rng.uniform(-1, 1, (300, 3))
    Sb = Qb @ A.T if with_s else None
    got = db.estimate_batch(Qb, Sb, k=30, estimator="bw", pointwise=with_s, max_iter=10)
    idx, _ = db.neighbours_batch(Qb, 30)
    want = local_estimate_batch(Qb, Sb, db.q[idx], db.s[idx], estimator="bw",
                                pointwise=with_s, max_iter=10)
    for name in ("J", "s", "outlier_points", "status"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert got.ok.all() and got.solve_time > 0

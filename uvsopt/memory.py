"""The visual-motor database: stored readings ``(q, s)`` and neighbour search in joint space.

docs/method.md §2. The database is the method's only memory of the robot: joint readings ``q``
(N,) in radians and image features ``s`` (M,) in pixels (NaN for an untracked point), plus
optional per-sample fields (an inlier flag, a free/occupied label, ...). Neighbours are searched
in joint space with exact Euclidean distances.

Speed: the database grows one sample per control step while it is queried every step, so it
keeps a ``scipy.spatial.cKDTree`` over the first samples (the bulk) and searches the most recent
ones (the buffer, at most ``buffer_size`` rows) by brute force. When the buffer outgrows
``buffer_size`` the tree is rebuilt over everything, so the rebuild cost is shared by
``buffer_size`` inserts and a query costs one tree query plus one small brute-force pass.
The repeat check of an insert bisects the stored values of one joint (the widest-spread one),
sorted, and checks exactly only the few samples in the slab ``|q_j - x_j| <= repeat_tol``.
Distances whose squares overflow (|dq| > 1e154) are computed again by a scaled full scan, so
the search stays exact at any finite magnitude.
"""

from __future__ import annotations

import bisect
import logging
import math
import os
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from uvsopt._validation import as_array, check_positive
from uvsopt.archive import as_path, read_npz, write_npz_atomic
from uvsopt.errors import DatabaseFileError, InputError, InputTypeError
from uvsopt.estimation.outliers import (
    MIN_SEEN,
    BatchEstimate,
    LocalEstimate,
    PointNeighbourhoodEstimate,
    estimate_in_chunks,
    local_estimate,
    local_estimate_per_point,
)

__all__ = ["VisualMotorDatabase", "FORMAT_VERSION"]

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: Version of the ``.npz`` layout written by :meth:`VisualMotorDatabase.save`.
FORMAT_VERSION = 1

_MAGIC = "uvsopt.VisualMotorDatabase"
# Field names become keyword arguments of add/extend, so these would shadow the positional ones.
_RESERVED_FIELD_NAMES = frozenset({"q", "s", "Q", "S"})
# Brute-force blocks of a batch query hold at most this many differences (bounded memory).
_BLOCK_ELEMENTS = 1 << 22
# Rows allocated by the constructor (settings that cannot be allocated fail there, not later).
_INITIAL_ROWS = 64
# A repeat check whose sorted-column slab holds more candidates than this asks the tree.
_SLAB_MAX = 32
# Squared distances outside (_SQ_TINY, _SQ_HUGE) may have under- or overflowed: recomputed.
_SQ_TINY, _SQ_HUGE = 1e-290, 1e290


def _empty_result(n_rows: int | None = None) -> tuple[IntArray, FloatArray]:
    shape: tuple[int, ...] = (0,) if n_rows is None else (n_rows, 0)
    return np.empty(shape, dtype=np.intp), np.empty(shape, dtype=np.float64)


def _as_field_rows(value: Any, name: str, n_rows: int | None, width: int) -> FloatArray:
    """Field values as (n_rows, width), or (width,) for one row; bools become 0/1."""
    arr = as_array(value, name, allow_nan=True)
    if n_rows is None:
        if arr.ndim == 0 and width == 1:
            return arr.reshape(1)
        if arr.shape == (width,):
            return arr
        raise InputError(
            f"field {name} must have shape ({width},)"
            + (" or be a scalar" if width == 1 else "")
            + f", got shape {arr.shape}"
        )
    if arr.shape == (n_rows, width):
        return arr
    if width == 1 and arr.shape == (n_rows,):
        return arr.reshape(n_rows, 1)
    raise InputError(
        f"field {name} must have shape ({n_rows}, {width})"
        + (f" or ({n_rows},)" if width == 1 else "")
        + f" (one row per sample), got shape {arr.shape}"
    )


def _norms(diff: FloatArray) -> FloatArray:
    """Euclidean norms of the rows of ``diff`` (n, N), exact even where the squares overflow or
    underflow (inf only for a difference that is itself beyond the float range)."""
    with np.errstate(over="ignore", under="ignore"):
        sq = np.einsum("ij,ij->i", diff, diff)
    dist = np.sqrt(sq)
    redo = np.flatnonzero(~((sq > _SQ_TINY) & (sq < _SQ_HUGE)))
    if redo.size:
        rows = diff[redo]
        peak = np.abs(rows).max(axis=1, initial=0.0)
        ok = np.isfinite(peak) & (peak > 0)
        unit = np.where(ok, peak, 1.0)
        scaled = rows / unit[:, None]
        dist[redo] = np.where(ok, unit * np.sqrt(np.einsum("ij,ij->i", scaled, scaled)), peak)
    return dist


class VisualMotorDatabase:
    """Stored visual-motor samples ``(q_p, s_p)`` with exact k-nearest and radius search in q.

    Parameters
    ----------
    n_joints : int
        N, the length of every joint reading ``q``.
    n_features : int
        M, the length of every feature vector ``s`` (2 per image point).
    repeat_tol : float
        A new sample whose ``q`` lies within this infinity-norm distance (radians) of a stored
        one is rejected as a repeat, so the local least-squares problems stay well-posed.
        0 rejects exact duplicates only.
    buffer_size : int
        How many recent samples are searched by brute force before the kd-tree is rebuilt over
        all samples. Larger: cheaper inserts, slower queries. The default was tuned with
        ``benchmarks/bench_memory.py``.
    fields : mapping of str to int, optional
        Extra per-sample columns, name -> width, e.g. ``{"occupied": 1, "inlier": 4}``.
        Stored as float64 (bools as 0/1), NaN where never set; saved and loaded with the
        database. Names must be Python identifiers other than ``q``, ``s``, ``Q``, ``S``.

    Notes
    -----
    ``q``, ``s`` and :meth:`field` return read-only views of the stored rows; they show the
    database as it was when taken (take them again after adding samples).

    Examples
    --------
    >>> db = VisualMotorDatabase(n_joints=2, n_features=2)
    >>> db.add([0.0, 0.0], [320.0, 240.0])
    True
    >>> db.add([0.0, 1e-9], [321.0, 240.0])  # same q within repeat_tol
    False
    >>> db.extend([[0.1, 0.0], [0.0, 0.2]], [[330.0, 240.0], [320.0, 260.0]])
    2
    >>> idx, dist = db.neighbours([0.09, 0.0], k=2)
    >>> idx.tolist()
    [1, 0]
    """

    def __init__(
        self,
        n_joints: int,
        n_features: int,
        *,
        repeat_tol: float = 1e-6,
        buffer_size: int = 1024,
        fields: Mapping[str, int] | None = None,
    ) -> None:
        self._n_joints = int(check_positive(n_joints, "n_joints", integer=True))
        self._n_features = int(check_positive(n_features, "n_features", integer=True))
        self._repeat_tol = float(check_positive(repeat_tol, "repeat_tol", allow_zero=True))
        self._buffer_size = int(check_positive(buffer_size, "buffer_size", integer=True))
        # cKDTree's distance_upper_bound is strict; the next float up makes "within" inclusive.
        self._tol_bound = float(np.nextafter(self._repeat_tol, np.inf))
        self._widths = self._check_fields(fields)
        self._n = 0
        # The tree covers rows [0, _n_tree); rows [_n_tree, _n) are the brute-force buffer.
        # Rows below _n_tree are never written again, so the tree may share their memory.
        self._tree: cKDTree | None = None
        self._n_tree = 0
        # The repeat check of the tree's rows: their values in one column, sorted (see _rebuild);
        # of the buffer's rows: (value in that column, row) pairs, kept sorted as rows arrive.
        self._key_col = 0
        self._key_sorted = np.empty(0)
        self._key_order = np.empty(0, dtype=np.intp)
        self._buf_keys: list[tuple[float, int]] = []
        try:
            self._q = np.empty((_INITIAL_ROWS, self._n_joints))
            self._s = np.empty((_INITIAL_ROWS, self._n_features))
            self._fields = {name: np.empty((_INITIAL_ROWS, w)) for name, w in self._widths.items()}
            # The buffer again, transposed (N, buffer_size): differences over contiguous
            # columns cost half of those over (n, N) rows with N ~ 4-7, and every query pays.
            self._buf_t = np.empty((self._n_joints, self._buffer_size))
        except (ValueError, MemoryError) as e:
            raise InputError(
                f"n_joints={self._n_joints}, n_features={self._n_features}, "
                f"buffer_size={self._buffer_size} and fields={self._widths} need arrays that "
                f"cannot be allocated ({e})"
            ) from None

    @staticmethod
    def _check_fields(fields: Mapping[str, int] | None) -> dict[str, int]:
        if fields is None:
            return {}
        if not isinstance(fields, Mapping):
            raise InputTypeError(
                f"fields must be a mapping of name -> width, got {type(fields).__name__}"
            )
        widths: dict[str, int] = {}
        for name, width in fields.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise InputError(f"fields: name {name!r} must be a Python identifier")
            if name in _RESERVED_FIELD_NAMES:
                raise InputError(
                    f"fields: name {name!r} is reserved (q, s, Q, S are add/extend arguments)"
                )
            widths[name] = int(check_positive(width, f"fields[{name!r}]", integer=True))
        return widths

    # ------------------------------------------------------------------ properties and views

    @property
    def n_joints(self) -> int:
        """N, the length of a joint reading."""
        return self._n_joints

    @property
    def n_features(self) -> int:
        """M, the length of a feature vector."""
        return self._n_features

    @property
    def repeat_tol(self) -> float:
        """Infinity-norm distance in q under which a new sample counts as a repeat."""
        return self._repeat_tol

    @property
    def buffer_size(self) -> int:
        """Recent samples searched by brute force before the kd-tree is rebuilt."""
        return self._buffer_size

    @property
    def fields(self) -> dict[str, int]:
        """The extra per-sample fields, name -> width (a copy)."""
        return dict(self._widths)

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        extra = f", fields={self._widths}" if self._widths else ""
        return (
            f"VisualMotorDatabase(n_joints={self._n_joints}, n_features={self._n_features}, "
            f"samples={self._n}{extra})"
        )

    @property
    def q(self) -> FloatArray:
        """Stored joint readings, (P, N), read-only."""
        view = self._q[: self._n]
        view.flags.writeable = False
        return view

    @property
    def s(self) -> FloatArray:
        """Stored feature vectors, (P, M), read-only; NaN marks an untracked point."""
        view = self._s[: self._n]
        view.flags.writeable = False
        return view

    def field(self, name: str) -> FloatArray:
        """The stored values of one extra field, (P, width), read-only."""
        view = self._field_array(name)[: self._n]
        view.flags.writeable = False
        return view

    def set_field(self, name: str, values: Any, idx: Any = None) -> None:
        """Overwrite a field for all samples (``idx=None``) or for the samples ``idx``.

        Parameters
        ----------
        name : str
            A field declared in ``fields`` when the database was created.
        values : array_like, (P, width) or (len(idx), width)
            The new values; ``(P,)`` / ``(len(idx),)`` is accepted for a width-1 field, bools
            are stored as 0/1, NaN means "unset".
        idx : array_like of int or bool, optional
            Sample indices (or a boolean mask of length P).
        """
        arr = self._field_array(name)
        rows = np.arange(self._n) if idx is None else self._check_idx(idx, unique=False)
        arr[rows] = _as_field_rows(values, name, len(rows), self._widths[name])

    def _field_array(self, name: str) -> FloatArray:
        try:
            return self._fields[name]
        except (KeyError, TypeError):
            raise InputError(
                f"name {name!r} is not a field of this database; its fields are "
                f"{sorted(self._widths)} (declare fields=... when creating it)"
            ) from None

    def _check_idx(self, idx: Any, *, unique: bool) -> IntArray:
        """Sample indices as an int array, from ints or a boolean mask; errors name ``idx``."""
        arr = np.asarray(idx)
        if arr.dtype == bool:
            if arr.shape != (self._n,):
                raise InputError(
                    f"idx as a boolean mask must have shape ({self._n},), got shape {arr.shape}"
                )
            return np.flatnonzero(arr)
        if arr.ndim != 1 or not (arr.size == 0 or np.issubdtype(arr.dtype, np.integer)):
            raise InputTypeError(
                f"idx must be a 1-D array of sample indices or a boolean mask, got dtype "
                f"{arr.dtype} with shape {arr.shape}"
            )
        arr = arr.astype(np.intp)
        if arr.size and (arr.min() < -self._n or arr.max() >= self._n):
            raise InputError(
                f"idx must lie in [{-self._n}, {self._n}) for a database of {self._n} samples, "
                f"got values in [{arr.min()}, {arr.max()}]"
            )
        arr = np.where(arr < 0, arr + self._n, arr)
        if unique and np.unique(arr).size != arr.size:
            raise InputError("idx must not repeat a sample (the database holds no repeats)")
        return arr

    # ------------------------------------------------------------------ adding samples

    def add(self, q: Any, s: Any, **fields: Any) -> bool:
        """Append one sample unless its ``q`` repeats a stored one.

        Parameters
        ----------
        q : array_like, (N,)
            Joint reading; must be finite.
        s : array_like, (M,)
            Feature vector; NaN marks an untracked point.
        **fields : array_like, (width,)
            Values of declared extra fields (scalar for a width-1 field); the rest are NaN.

        Returns
        -------
        bool
            False when ``q`` lies within ``repeat_tol`` (infinity norm) of a stored sample and
            nothing was added.
        """
        q = as_array(q, "q", shape=(self._n_joints,))
        s = as_array(s, "s", shape=(self._n_features,), allow_nan=True)
        values = {
            name: _as_field_rows(value, name, None, self._width_of(name))
            for name, value in fields.items()
        }
        if self._is_repeat(q):
            return False
        i = self._n
        if i == self._q.shape[0]:
            self._reserve(1)
        self._q[i] = q
        self._s[i] = s
        for name, arr in self._fields.items():
            arr[i] = values.get(name, np.nan)
        self._n = i + 1
        j = i - self._n_tree
        if j >= self._buffer_size:
            self._rebuild()
        else:
            self._buf_t[:, j] = q
            bisect.insort(self._buf_keys, (float(q[self._key_col]), i))
        return True

    def extend(self, Q: Any, S: Any, **fields: Any) -> int:
        """Append many samples, rejecting repeats exactly as a loop of :meth:`add` would.

        A row is rejected when its ``q`` lies within ``repeat_tol`` of a stored sample or of an
        earlier *accepted* row of ``Q``.

        Parameters
        ----------
        Q : array_like, (B, N)
            Joint readings; must be finite.
        S : array_like, (B, M)
            Feature vectors; NaN marks an untracked point.
        **fields : array_like, (B, width)
            Values of declared extra fields (``(B,)`` for a width-1 field).

        Returns
        -------
        int
            The number of rows accepted.
        """
        Q = as_array(Q, "Q", shape=(None, self._n_joints))
        b = Q.shape[0]
        S = as_array(S, "S", shape=(b, self._n_features), allow_nan=True)
        values = {
            name: _as_field_rows(value, name, b, self._width_of(name))
            for name, value in fields.items()
        }
        if b == 0:
            return 0
        keep = ~self._repeat_mask(Q)
        if b > 1:
            pairs = cKDTree(Q).query_pairs(self._repeat_tol, p=np.inf, output_type="ndarray")
            # Sorted by the later row, an earlier row's fate is final when it is consulted.
            for i, j in pairs[np.argsort(pairs[:, 1], kind="stable")]:
                if keep[i]:
                    keep[j] = False
        n_new = int(keep.sum())
        if n_new == 0:
            return 0
        self._reserve(n_new)
        rows = slice(self._n, self._n + n_new)
        self._q[rows] = Q[keep]
        self._s[rows] = S[keep]
        for name, arr in self._fields.items():
            arr[rows] = values[name][keep] if name in values else np.nan
        self._n += n_new
        if self._n - self._n_tree > self._buffer_size:
            self._rebuild()
        else:
            self._buf_t[:, rows.start - self._n_tree : self._n - self._n_tree] = Q[keep].T
            keys = self._q[rows, self._key_col].tolist()
            self._buf_keys = sorted(
                self._buf_keys + list(zip(keys, range(rows.start, self._n), strict=True))
            )
        return n_new

    def _width_of(self, name: str) -> int:
        try:
            return self._widths[name]
        except KeyError:
            raise InputError(
                f"unknown field {name!r}; this database has fields {sorted(self._widths)} "
                f"(declare fields=... when creating it)"
            ) from None

    def _is_repeat(self, q: FloatArray) -> bool:
        tol = self._repeat_tol
        c = self._key_col
        x = float(q[c])  # Python floats and ints: numpy scalars cost several times more here
        # A repeat lies in the slab |q_c - x| <= tol of the key column, found by bisection in
        # its sorted values; the slab is widened by a few ulps against rounding, and its rows
        # are checked exactly. A crowded slab of the tree (clustered data) asks the tree.
        pad = tol + 1e-15 * (abs(x) + tol) + 5e-324  # > 0: the slab holds x itself
        if self._n_tree:
            lo, hi = self._key_sorted.searchsorted((x - pad, x + pad)).tolist()
            if hi - lo > _SLAB_MAX:
                if self._tree.query_ball_point(  # type: ignore[union-attr]
                    q, tol, p=np.inf, return_length=True
                ):
                    return True
            elif hi > lo and self._within_tol(self._q[self._key_order[lo:hi]], q):
                return True
        keys = self._buf_keys
        lo = bisect.bisect_left(keys, (x - pad, -1))
        hi = bisect.bisect_right(keys, (x + pad, math.inf), lo)
        return hi > lo and self._within_tol(self._q[[row for _, row in keys[lo:hi]]], q)

    def _within_tol(self, rows: FloatArray, q: FloatArray) -> bool:
        """Whether any of ``rows`` (n, N) lies within repeat_tol of ``q`` in the infinity norm."""
        return bool((np.abs(rows - q) <= self._repeat_tol).all(axis=1).any())

    def _repeat_mask(self, Q: FloatArray) -> NDArray[np.bool_]:
        """Which rows of Q repeat a stored sample (tree or buffer)."""
        hit = np.zeros(Q.shape[0], dtype=bool)
        if self._tree is not None:
            d, _ = self._tree.query(Q, k=1, p=np.inf, distance_upper_bound=self._tol_bound)
            hit |= d <= self._repeat_tol
        if self._n > self._n_tree:
            d, _ = cKDTree(self._q[self._n_tree : self._n]).query(
                Q, k=1, p=np.inf, distance_upper_bound=self._tol_bound
            )
            hit |= d <= self._repeat_tol
        return hit

    def _reserve(self, n_new: int) -> None:
        """Grow the arrays by doubling so that appends cost amortised O(1)."""
        need = self._n + n_new
        cap = self._q.shape[0]
        if need <= cap:
            return
        cap = max(need, 2 * cap, 64)
        self._q = self._grown(self._q, cap)
        self._s = self._grown(self._s, cap)
        self._fields = {name: self._grown(arr, cap) for name, arr in self._fields.items()}

    def _grown(self, arr: FloatArray, cap: int) -> FloatArray:
        out = np.empty((cap, arr.shape[1]))
        out[: self._n] = arr[: self._n]
        return out

    def _rebuild(self) -> None:
        # Sliding-midpoint splits without shrinking the cells build 2-3x faster than scipy's
        # defaults and query as fast on uniform, trajectory-like and locked-joint data
        # (benchmarks/bench_memory.py), and the build is what an insert pays for.
        n = self._n
        if n:
            q = self._q[:n]
            self._tree = cKDTree(q, balanced_tree=False, compact_nodes=False)
            # The widest column gives the thinnest repeat-check slabs (never a locked joint).
            with np.errstate(over="ignore", invalid="ignore"):
                spread = q.max(axis=0) - q.min(axis=0)
            c = int(np.argmax(np.nan_to_num(spread, nan=np.inf)))
            order = np.argsort(q[:, c])  # the order of equal keys does not matter
            self._key_col, self._key_order, self._key_sorted = c, order, q[order, c]
        else:
            self._tree = None
        self._n_tree = n
        self._buf_keys = []
        logger.debug("kd-tree rebuilt over %d samples", self._n)

    # ------------------------------------------------------------------ queries

    def neighbours(self, q: Any, k: int) -> tuple[IntArray, FloatArray]:
        """The k stored samples nearest to ``q`` in joint space (exact, Euclidean).

        Parameters
        ----------
        q : array_like, (N,)
            Query joint vector.
        k : int
            How many neighbours; when ``k > len(self)`` all samples are returned.

        Returns
        -------
        idx : ndarray of int, (min(k, P),)
            Sample indices, nearest first.
        dist : ndarray, (min(k, P),)
            Their Euclidean distances to ``q``, ascending.
        """
        q = as_array(q, "q", shape=(self._n_joints,))
        check_positive(k, "k", integer=True)
        return self._knn(q, int(k))

    def _knn(self, q: FloatArray, k: int) -> tuple[IntArray, FloatArray]:
        n, nt = self._n, self._n_tree
        k = min(k, n)
        if k == 0:
            return _empty_result()
        if nt:
            dt, it = self._tree.query(q, k=min(k, nt))  # type: ignore[union-attr]
            dt, it = np.atleast_1d(dt), np.atleast_1d(it)
            if dt[-1] == np.inf:
                # Squared distances overflowed: the tree reports "no neighbour" (index nt).
                return self._exact_knn(q, k)
            if nt == n:
                return it, dt
        diff = self._buf_t[:, : n - nt] - q[:, None]
        diff *= diff
        sq = diff.sum(axis=0)
        if nt >= k:
            # Only buffer rows closer than the tree's k-th neighbour can enter the result.
            ib = np.flatnonzero(sq <= dt[-1] * dt[-1])
            if ib.size == 0:
                return it, dt
        elif k < n - nt:
            ib = np.argpartition(sq, k - 1)[:k]
        else:
            ib = np.arange(n - nt)
        db = np.sqrt(sq[ib])
        ib = ib + nt
        if nt:
            db = np.concatenate((dt, db))
            ib = np.concatenate((it, ib))
        order = np.argsort(db, kind="stable")[:k]
        if db[order[-1]] == np.inf:
            return self._exact_knn(q, k)
        return ib[order], db[order]

    def _exact_knn(self, q: FloatArray, k: int) -> tuple[IntArray, FloatArray]:
        """k nearest by a full scan with overflow-safe distances (the tree's are squared)."""
        with np.errstate(over="ignore", invalid="ignore"):
            dist = _norms(self._q[: self._n] - q)
        order = np.argsort(dist, kind="stable")[:k].astype(np.intp)
        return order, dist[order]

    def neighbours_batch(self, Q: Any, k: int) -> tuple[IntArray, FloatArray]:
        """:meth:`neighbours` for many queries at once.

        Parameters
        ----------
        Q : array_like, (B, N)
            Query joint vectors.
        k : int
            Neighbours per query; capped at ``len(self)``.

        Returns
        -------
        idx : ndarray of int, (B, min(k, P))
        dist : ndarray, (B, min(k, P)), ascending along each row.
        """
        Q = as_array(Q, "Q", shape=(None, self._n_joints))
        check_positive(k, "k", integer=True)
        return self._knn_batch(Q, int(k))

    def _knn_batch(self, Q: FloatArray, k: int) -> tuple[IntArray, FloatArray]:
        n, nt, b = self._n, self._n_tree, Q.shape[0]
        k = min(k, n)
        if k == 0 or b == 0:
            return _empty_result(b)
        if nt:
            kt = min(k, nt)
            dt, it = self._tree.query(Q, k=kt)  # type: ignore[union-attr]
            dt, it = dt.reshape(b, kt), it.reshape(b, kt)
        if n == nt:
            d, i = dt, it  # sorted by the tree
        else:
            db, ib = self._brute_knn_batch(Q, min(k, n - nt))
            d = np.concatenate((dt, db), axis=1) if nt else db
            i = np.concatenate((it, ib), axis=1) if nt else ib
            order = np.argsort(d, axis=1, kind="stable")[:, :k]
            d, i = np.take_along_axis(d, order, axis=1), np.take_along_axis(i, order, axis=1)
        # Squared distances that overflowed (the tree's "no neighbour", index nt): rescanned.
        for row in np.flatnonzero(d[:, -1] == np.inf):
            i[row], d[row] = self._exact_knn(Q[row], k)
        return i, d

    def _brute_knn_batch(self, Q: FloatArray, kb: int) -> tuple[FloatArray, IntArray]:
        """The kb nearest buffer rows of every query (unsorted), in blocks of bounded memory."""
        nb = self._n - self._n_tree
        buf = self._buf_t[:, None, :nb]
        out_d = np.empty((Q.shape[0], kb))
        out_i = np.empty((Q.shape[0], kb), dtype=np.intp)
        step = max(1, _BLOCK_ELEMENTS // (nb * self._n_joints))
        for start in range(0, Q.shape[0], step):
            block = slice(start, start + step)
            diff = buf - Q[block].T[:, :, None]
            diff *= diff
            d = np.sqrt(diff.sum(axis=0))
            sel = (
                np.argpartition(d, kb - 1, axis=1)[:, :kb]
                if kb < nb
                else np.broadcast_to(np.arange(nb), d.shape)
            )
            out_d[block] = np.take_along_axis(d, sel, axis=1)
            out_i[block] = sel + self._n_tree
        return out_d, out_i

    def radius(self, q: Any, r: float) -> tuple[IntArray, FloatArray]:
        """All stored samples within Euclidean distance ``r`` of ``q`` in joint space.

        Parameters
        ----------
        q : array_like, (N,)
            Query joint vector.
        r : float
            Ball radius (radians), >= 0; the boundary is included.

        Returns
        -------
        idx : ndarray of int, (n_in,)
            Sample indices, nearest first.
        dist : ndarray, (n_in,)
            Their distances to ``q``, ascending.
        """
        q = as_array(q, "q", shape=(self._n_joints,))
        r = float(check_positive(r, "r", allow_zero=True))
        n, nt = self._n, self._n_tree
        if r * r == np.inf:
            # The tree works with squared distances, which cannot hold r^2: a full scan.
            with np.errstate(over="ignore", invalid="ignore"):
                dist = _norms(self._q[:n] - q)
            idx = np.flatnonzero(dist <= r)
            order = np.argsort(dist[idx], kind="stable")
            return idx[order], dist[idx[order]]
        parts = []
        if nt:
            parts.append(np.asarray(self._tree.query_ball_point(q, r), dtype=np.intp))  # type: ignore[union-attr]
        if n > nt:
            diff = self._q[nt:n] - q
            inside = np.einsum("ij,ij->i", diff, diff) <= r * r
            parts.append(np.flatnonzero(inside) + nt)
        if not parts:
            return _empty_result()
        idx = np.concatenate(parts)
        # With r^2 finite, a sample whose squared distance overflowed is farther than r.
        dist = _norms(self._q[idx] - q)
        order = np.argsort(dist, kind="stable")
        return idx[order], dist[order]

    def nearest_distance(self, q: Any) -> float:
        """Euclidean distance from ``q`` (N,) to the nearest stored joint vector (inf if empty)."""
        q = as_array(q, "q", shape=(self._n_joints,))
        _, dist = self._knn(q, 1)
        return float(dist[0]) if dist.size else float("inf")

    # ------------------------------------------------------------------ estimation

    def estimate(
        self,
        q: Any,
        s: Any = None,
        k: int = 100,
        estimator: str = "gm",
        *,
        replacement: str | None = None,
        pointwise: bool = True,
        **fit_kwargs: Any,
    ) -> LocalEstimate:
        """Robust local Jacobian (and outlier replacement of ``s``) at ``q`` from its k neighbours.

        A thin wrapper of :func:`uvsopt.estimation.outliers.local_estimate` on the k nearest
        stored samples.

        Parameters
        ----------
        q : array_like, (N,)
            Query joint vector.
        s : array_like, (M,), optional
            The query's features (NaN = untracked); when given its outlier points are labelled
            and replaced.
        k : int
            Neighbours used (all samples when ``k > len(self)``).
        estimator : str
            M-estimator: ``"ls"``, ``"l1"``, ``"huber"``, ``"bw"``, ``"gm"``, ``"cauchy"``.
        replacement : str, optional
            How outlier points are replaced; None keeps ``local_estimate``'s default.
        pointwise : bool
            Estimate one 2xN block per image point ((4.22)-(4.23), docs/method.md).
        **fit_kwargs
            Passed on to the robust fit (``max_iter``, ``tol``, ...).

        Returns
        -------
        LocalEstimate
        """
        q = as_array(q, "q", shape=(self._n_joints,))
        check_positive(k, "k", integer=True)
        idx, _ = self._knn(q, int(k))
        if replacement is not None:
            fit_kwargs["replacement"] = replacement
        return local_estimate(
            q,
            s,
            self._q[idx],
            self._s[idx],
            estimator=estimator,
            pointwise=pointwise,
            **fit_kwargs,
        )

    def estimate_per_point(
        self,
        q: Any,
        s: Any = None,
        k: int = 100,
        estimator: str = "gm",
        *,
        pool: int | None = None,
        min_seen: int = MIN_SEEN,
        replacement: str | None = None,
        **fit_kwargs: Any,
    ) -> PointNeighbourhoodEstimate:
        """:meth:`estimate` with a neighbourhood per sparsely seen point.

        A thin wrapper of :func:`uvsopt.estimation.outliers.local_estimate_per_point` on the
        ``pool`` nearest stored samples: a point tracked in fewer than ``min_seen`` of the k
        nearest is fitted on the k nearest samples that track it; the others' results are
        those of :meth:`estimate` (point-wise).

        Parameters
        ----------
        q : array_like, (N,)
            Query joint vector.
        s : array_like, (M,), optional
            The query's features (NaN = untracked).
        k : int
            Rows per neighbourhood (all samples when ``k > len(self)``).
        estimator : str
            M-estimator, as in :meth:`estimate`.
        pool : int, optional
            Nearest samples searched for the per-point neighbourhoods; default ``10 k``.
        min_seen : int
            Tracked rows among the k nearest below which a point gets its own neighbourhood.
        replacement : str, optional
            How outlier points are replaced; None keeps the default.
        **fit_kwargs
            Passed on to the robust fit (``max_iter``, ``tol``, ``model``, ...).

        Returns
        -------
        PointNeighbourhoodEstimate
        """
        q = as_array(q, "q", shape=(self._n_joints,))
        check_positive(k, "k", integer=True)
        if pool is None:
            pool = 10 * int(k)
        check_positive(pool, "pool", integer=True)
        idx, _ = self._knn(q, max(int(pool), int(k)))
        if replacement is not None:
            fit_kwargs["replacement"] = replacement
        return local_estimate_per_point(
            q, s, self._q[idx], self._s[idx], min(int(k), idx.size), min_seen=min_seen,
            estimator=estimator, **fit_kwargs,
        )

    def estimate_batch(
        self,
        Q: Any,
        S: Any = None,
        k: int = 100,
        estimator: str = "gm",
        **kw: Any,
    ) -> BatchEstimate:
        """:meth:`estimate` at many queries: ``Q`` (B, N), optional ``S`` (B, M).

        The same numbers as :func:`uvsopt.estimation.outliers.local_estimate_batch` with the
        neighbours ``Q_nb`` (B, k, N) and ``S_nb`` (B, k, M); ``**kw`` (``replacement``,
        ``pointwise`` and the fit's settings) are passed on unchanged. The neighbours are
        searched and gathered chunk by chunk, so they are still in cache when estimated.
        """
        t0 = time.perf_counter()
        Q = as_array(Q, "Q", shape=(None, self._n_joints))
        if S is not None:
            S = as_array(S, "S", shape=(Q.shape[0], self._n_features), allow_nan=True)
        check_positive(k, "k", integer=True)
        k = int(k)

        def neighbours(i: int, j: int) -> tuple[FloatArray, FloatArray]:
            idx, _ = self._knn_batch(Q[i:j], k)
            return self._q.take(idx, axis=0), self._s.take(idx, axis=0)

        return estimate_in_chunks(Q, S, neighbours, t0=t0, estimator=estimator, **kw)

    # ------------------------------------------------------------------ copies

    def copy(self) -> VisualMotorDatabase:
        """An independent copy (same settings, samples and fields)."""
        return self._from_rows(np.arange(self._n))

    def subset(self, idx: Any) -> VisualMotorDatabase:
        """A new database holding the samples ``idx`` (ints in the given order, or a bool mask)."""
        return self._from_rows(self._check_idx(idx, unique=True))

    def _from_rows(self, rows: IntArray) -> VisualMotorDatabase:
        new = VisualMotorDatabase(
            self._n_joints,
            self._n_features,
            repeat_tol=self._repeat_tol,
            buffer_size=self._buffer_size,
            fields=self._widths,
        )
        new._set_samples(
            self._q[rows], self._s[rows], {name: a[rows] for name, a in self._fields.items()}
        )
        return new

    def _set_samples(self, q: FloatArray, s: FloatArray, fields: dict[str, FloatArray]) -> None:
        """Install rows known to be valid and repeat-free (copies, loads) and build the tree."""
        self._q = np.ascontiguousarray(q, dtype=np.float64)
        self._s = np.ascontiguousarray(s, dtype=np.float64)
        self._fields = {
            name: np.ascontiguousarray(a, dtype=np.float64) for name, a in fields.items()
        }
        self._n = q.shape[0]
        self._rebuild()

    # ------------------------------------------------------------------ files

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the database to ``path`` as an ``.npz`` archive, atomically.

        The archive is written to a temporary file in the same folder, flushed to disk and then
        renamed over ``path``, so a failed or interrupted save leaves any old file intact.
        The name is used as given (no ``.npz`` is appended).

        Raises
        ------
        InputTypeError
            ``path`` is not a str or an os.PathLike.
        OSError
            The folder is missing or not writable, or the disk is full.
        """
        path = as_path(path)
        arrays: dict[str, Any] = {
            "magic": np.array(_MAGIC),
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "n_joints": np.array(self._n_joints, dtype=np.int64),
            "n_features": np.array(self._n_features, dtype=np.int64),
            "repeat_tol": np.array(self._repeat_tol),
            "buffer_size": np.array(self._buffer_size, dtype=np.int64),
            "q": self._q[: self._n],
            "s": self._s[: self._n],
            "field_names": np.array(list(self._widths), dtype=np.str_),
        }
        for name, arr in self._fields.items():
            arrays[f"field.{name}"] = arr[: self._n]
        write_npz_atomic(path, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> VisualMotorDatabase:
        """Read a database written by :meth:`save`.

        Never unpickles anything, and checks every array header against the size of its data
        before allocating it, so a damaged or forged file costs no more memory than it holds.

        Raises
        ------
        DatabaseFileError
            The file is not a uvsopt database (not an ``.npz`` archive, truncated, a foreign
            archive, an unsupported format version or zip feature, array headers that do not
            match their data, inconsistent shapes or values, settings that cannot be allocated,
            samples that repeat each other within ``repeat_tol``); the message names the file
            and what is wrong.
        InputTypeError
            ``path`` is not a str or an os.PathLike.
        OSError
            The file cannot be opened (missing, no permission).
        """
        path = as_path(path)

        def bad(what: str) -> DatabaseFileError:
            return DatabaseFileError(f"{path!r} is not a valid uvsopt database: {what}")

        return cls._from_contents(read_npz(path, bad), bad)

    @classmethod
    def _from_contents(cls, c: dict[str, np.ndarray], bad: Any) -> VisualMotorDatabase:
        if "magic" not in c or c["magic"].shape != () or str(c["magic"]) != _MAGIC:
            raise bad(f"no {_MAGIC!r} marker (a foreign .npz archive?)")

        def scalar(key: str, kind: str) -> Any:
            if key not in c:
                raise bad(f"missing entry {key!r}")
            a = c[key]
            if a.shape != () or a.dtype.kind not in kind:
                raise bad(
                    f"entry {key!r} must be a scalar of kind {kind!r}, got {a.dtype} {a.shape}"
                )
            return a.item()

        version = scalar("format_version", "iu")
        if version != FORMAT_VERSION:
            raise bad(
                f"format version {version} is not supported (this uvsopt reads {FORMAT_VERSION})"
            )
        try:
            db = cls(
                scalar("n_joints", "iu"),
                scalar("n_features", "iu"),
                repeat_tol=scalar("repeat_tol", "f"),
                buffer_size=scalar("buffer_size", "iu"),
            )
        except (InputError, InputTypeError) as e:
            raise bad(f"bad setting ({e})") from None

        def table(key: str, width: int, allow_nan: bool) -> FloatArray:
            if key not in c:
                raise bad(f"missing entry {key!r}")
            a = c[key]
            if a.dtype != np.float64 or a.ndim != 2 or a.shape[1] != width:
                raise bad(
                    f"entry {key!r} must be float64 of shape (P, {width}), "
                    f"got {a.dtype} of shape {a.shape}"
                )
            if not np.isfinite(a[~np.isnan(a)] if allow_nan else a).all():
                raise bad(
                    f"entry {key!r} holds "
                    + ("infinite" if allow_nan else "non-finite")
                    + " values"
                )
            return a

        q = table("q", db.n_joints, allow_nan=False)
        s = table("s", db.n_features, allow_nan=True)
        if s.shape[0] != q.shape[0]:
            raise bad(f"q has {q.shape[0]} rows but s has {s.shape[0]}")
        names = c.get("field_names")
        if names is None or names.ndim != 1 or (names.size and names.dtype.kind != "U"):
            raise bad("missing or malformed entry 'field_names'")
        fields = {}
        for name in names.tolist():
            key = f"field.{name}"
            if key not in c or c[key].ndim != 2:
                raise bad(f"missing or malformed entry {key!r}")
            fields[name] = table(key, c[key].shape[1], allow_nan=True)
            if fields[name].shape[0] != q.shape[0]:
                raise bad(f"{key!r} has {fields[name].shape[0]} rows but q has {q.shape[0]}")
        try:
            db._widths = cls._check_fields({name: a.shape[1] for name, a in fields.items()})
        except (InputError, InputTypeError) as e:
            raise bad(f"bad field ({e})") from None
        db._set_samples(q, s, fields)
        if len(db) > 1:
            # The second nearest sample of each (the first is itself) within repeat_tol.
            d, j = db._tree.query(  # type: ignore[union-attr]
                db._q[: db._n], k=[2], p=np.inf, distance_upper_bound=db._tol_bound
            )
            hit = np.flatnonzero(d[:, 0] <= db.repeat_tol)
            if hit.size:
                raise bad(
                    f"samples {hit[0]} and {j[hit[0], 0]} repeat each other (their q lie within "
                    f"repeat_tol={db.repeat_tol} in the infinity norm), which add and extend "
                    "never store"
                )
        return db

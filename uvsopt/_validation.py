"""The one input checker: every public function converts its array arguments here.

Messages name the argument, the expected and the actual shape or value, and what to do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt.errors import InputError, InputTypeError

Shape = Sequence[int | None]

_FLOAT64 = np.dtype(np.float64)


def as_array(
    x: Any,
    name: str,
    shape: Shape | None = None,
    *,
    allow_nan: bool = False,
    allow_inf: bool = False,
    copy: bool = False,
) -> NDArray[np.float64]:
    """Return ``x`` as a float64 array of the given shape, or raise an error naming ``name``.

    Parameters
    ----------
    x : array_like
        The value to check.
    name : str
        The argument's name, as the caller's user knows it.
    shape : sequence of int or None, optional
        Expected shape; ``None`` entries match any length. ``None`` accepts any shape.
    allow_nan : bool
        Whether NaN entries are allowed (NaN marks an untracked image point).
    allow_inf : bool
        Whether infinite entries are allowed.
    copy : bool
        Return a copy even when ``x`` already is a float64 array.
    """
    if type(x) is np.ndarray and x.dtype is _FLOAT64:
        # The common case (arrays passed on between the package's own functions) pays only for
        # the checks below.
        arr = x.copy() if copy else x
    else:
        arr = _converted(x, name, copy)
    if shape is not None and arr.shape != shape:
        expected = tuple(shape)
        ok = arr.ndim == len(expected) and all(
            e is None or e == a for e, a in zip(expected, arr.shape, strict=False)
        )
        if not ok:
            shown = "(" + ", ".join("any" if e is None else str(e) for e in expected) + (
                ",)" if len(expected) == 1 else ")"
            )
            raise InputError(f"{name} must have shape {shown}, got shape {arr.shape}")
    if allow_nan and allow_inf:
        return arr
    # One pass settles the common case; the messages count what was found.
    if allow_nan:
        bad = bool(np.isinf(arr).any())
    elif allow_inf:
        bad = bool(np.isnan(arr).any())
    else:
        bad = not np.isfinite(arr).all()
    if bad:
        n_nan = 0 if allow_nan else int(np.isnan(arr).sum())
        if n_nan:
            raise InputError(f"{name} must not contain NaN (found {n_nan} NaN entries)")
        raise InputError(
            f"{name} must be finite (found {int(np.isinf(arr).sum())} infinite entries)"
        )
    return arr


def _converted(x: Any, name: str, copy: bool) -> NDArray[np.float64]:
    """``x`` as a new or shared float64 array; refuses what is not an array of real numbers."""
    if isinstance(x, (str, bytes, dict, set)) or x is None:
        raise InputTypeError(
            f"{name} must be an array of numbers, got {type(x).__name__}: {x!r:.60}"
        )
    try:
        # Converting in two steps lets a complex dtype be seen before numpy drops the imaginary
        # part with only a ComplexWarning (lists of Python complex numbers raise TypeError).
        arr = np.asarray(x)
        if arr.dtype.kind == "c" or (
            arr.dtype.kind == "O"
            and any(isinstance(v, (complex, np.complexfloating)) for v in arr.flat)
        ):
            raise InputTypeError(
                f"{name} must be real, got a complex array (dtype {arr.dtype}); pass the real "
                "part explicitly if that is what is meant"
            )
        return np.array(arr, dtype=np.float64, copy=True) if copy else np.asarray(arr, np.float64)
    except (TypeError, ValueError) as e:
        if isinstance(e, InputTypeError):
            raise
        raise InputTypeError(
            f"{name} must be an array of numbers, got {type(x).__name__} that numpy cannot "
            f"convert to float64 ({e})"
        ) from e


def as_rng(rng: Any, name: str = "rng") -> np.random.Generator:
    """Return a ``numpy.random.Generator`` from a Generator, an int seed or None."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise InputTypeError(
        f"{name} must be a numpy.random.Generator, an int seed or None, got {type(rng).__name__}"
    )


def check_positive(
    value: Any, name: str, *, integer: bool = False, allow_zero: bool = False
) -> Any:
    """Check that a scalar setting is a positive number (or int), naming it in the error."""
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds):
        want = "an int" if integer else "a number"
        raise InputTypeError(f"{name} must be {want}, got {type(value).__name__}: {value!r}")
    # Ints are finite; np.isfinite cannot take one beyond int64 (10**30), math.isfinite one
    # beyond the float range.
    finite = isinstance(value, (int, np.integer)) or math.isfinite(value)
    if not finite or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InputError(f"{name} must be {bound}, got {value!r}")
    return value


def check_choice(value: Any, name: str, choices: Sequence[str]) -> str:
    """Check that ``value`` is one of ``choices`` (strings), naming the options in the error."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name} must be one of {sorted(choices)}, got {value!r}")
    return value

"""Safe ``.npz`` archive I/O: atomic writes, and reads that never unpickle nor over-allocate.

The container format behind :meth:`uvsopt.memory.VisualMotorDatabase.save` and ``load``; what
the arrays must mean is the database's concern. A write goes to a temporary file in the same
folder, is flushed to disk and renamed over the target, so a failed or interrupted save leaves
any old file intact. A read checks every member's ``.npy`` header against the size of its data
before allocating it, so a damaged or forged file costs no more memory than it holds.
"""

from __future__ import annotations

import io
import math
import os
import secrets
import struct
import zipfile
import zlib
from collections.abc import Callable, Mapping
from typing import Any, cast

import numpy as np

from uvsopt.errors import DatabaseFileError, InputTypeError

__all__ = ["as_path", "read_npz", "write_npz_atomic"]

# Errors of reading a damaged zip archive or .npy member (zipfile raises RuntimeError for an
# encrypted member and NotImplementedError for an unknown feature).
_READ_ERRORS = (
    ValueError, EOFError, OSError, zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error,
    RuntimeError, NotImplementedError, OverflowError, struct.error,
)
# deflate cannot compress by more than about 1032:1, so a larger declared size is a lie.
_MAX_DEFLATE_RATIO = 1100


def write_npz_atomic(path: str, arrays: Mapping[str, Any]) -> None:
    """Write ``arrays`` to ``path`` as an ``.npz`` archive, atomically (see the module notes).

    Raises
    ------
    OSError
        The folder is missing or not writable, or the disk is full.
    """
    folder = os.path.dirname(os.path.abspath(path))
    tmp = os.path.join(
        folder, f".{os.path.basename(path)}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    )
    # os.open with mode 0o666 lets the umask decide the permissions, as for a plain open().
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_folder(folder)


def read_npz(path: str, bad: Callable[[str], DatabaseFileError]) -> dict[str, np.ndarray]:
    """Every ``.npy`` member of the archive at ``path``; ``bad(what)`` makes the error raised.

    Raises
    ------
    DatabaseFileError
        From ``bad``: not an ``.npz`` archive, truncated, members that are not ``.npy`` arrays,
        pickled data, headers that do not match their data, unknown zip features.
    OSError
        The file cannot be opened (missing, no permission).
    """
    with open(path, "rb") as fh:
        return _read_archive(fh, bad)


def as_path(path: Any) -> str:
    """``path`` as a str, or an InputTypeError naming it (os.fspath's TypeError names nothing)."""
    try:
        p = os.fspath(path)
    except TypeError:
        raise InputTypeError(
            f"path must be a str or an os.PathLike, got {type(path).__name__}: {path!r:.60}"
        ) from None
    return os.fsdecode(p)


def _read_archive(fh: Any, bad: Callable[[str], DatabaseFileError]) -> dict[str, np.ndarray]:
    """Every ``.npy`` member of the zip archive ``fh``, never unpickling and never allocating
    more than the file can hold (each header is checked against its member's size first)."""
    head = fh.read(6)
    fh.seek(0)
    if head == b"\x93NUMPY":
        raise bad("it is a single .npy array, not an .npz archive")
    if head[:1] == b"\x80":
        raise bad("it is a pickle, which is never loaded")
    file_size = os.fstat(fh.fileno()).st_size
    contents: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(fh) as archive:
            for info in archive.infolist():
                name = info.filename
                if not name.endswith(".npy"):
                    raise bad(f"member {name!r} is not an .npy array (a foreign archive?)")
                key = name[: -len(".npy")]
                if key in contents:
                    raise bad(f"member {name!r} appears twice")
                contents[key] = _read_member(archive, info, file_size, bad)
    except DatabaseFileError:
        raise
    except _READ_ERRORS as e:
        raise bad(f"cannot read it as an .npz archive ({type(e).__name__}: {e})") from None
    return contents


def _read_member(
    archive: zipfile.ZipFile,
    info: zipfile.ZipInfo,
    file_size: int,
    bad: Callable[[str], DatabaseFileError],
) -> np.ndarray:
    name = info.filename
    if info.compress_type == zipfile.ZIP_STORED:
        plausible = info.file_size == info.compress_size
    elif info.compress_type == zipfile.ZIP_DEFLATED:
        plausible = info.file_size <= _MAX_DEFLATE_RATIO * info.compress_size + 1024
    else:
        raise bad(f"member {name!r} uses zip compression method {info.compress_type}, which "
                  "save never writes (stored or deflated only)")
    if not plausible or info.compress_size > file_size:
        raise bad(f"member {name!r} declares {info.file_size} bytes, more than its "
                  f"{info.compress_size} stored bytes can hold")
    with archive.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise bad(f"member {name!r} has .npy format version {version}, not 1.0 or 2.0")
        if dtype.hasobject:
            raise bad(f"member {name!r} holds pickled data (Python objects), which is never loaded")
        need = math.prod(shape) * dtype.itemsize
        have = info.file_size - f.tell()
        if need != have:
            raise bad(f"member {name!r} declares shape {shape} of {dtype} ({need} bytes) but "
                      f"holds {have} bytes of data")
        arr = np.empty(shape[::-1] if fortran else shape, dtype=dtype)
        # Straight into the array: one copy of the data in memory, never two.
        into = cast(io.BufferedIOBase, f).readinto
        if need and into(arr.reshape(-1).view(np.uint8).data) != need:
            raise bad(f"member {name!r} is truncated")
    return arr.T if fortran else arr


def _fsync_folder(folder: str) -> None:
    """Make the rename durable; folders cannot be opened for fsync on some systems (Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)

"""The ``.npz`` file of :class:`~models.Demonstrations`: a zip of ``.npy`` arrays, read without
pickle and without trusting the archive.

Only the known members (``observations``, ``lengths``, ``meta``, ``states``, ``actions``) are
read; anything else in the archive is never decompressed. Before a member is decompressed its
``.npy`` header is checked: the dtype (no object arrays: they are pickles), the declared shape
against :data:`MAX_NPZ_BYTES` (all members together) and against the entry's real and
compressed sizes (deflate expands at most ~1032-fold), so a small file that claims gigabytes
(a zip bomb) is refused before anything is allocated.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from pgm.errors import ModelError
from pgm.files import atomic_write, open_regular

__all__ = ["MAX_NPZ_BYTES", "read_npz", "write_npz"]

#: Most bytes of array data that one demonstrations ``.npz`` may declare (all members).
MAX_NPZ_BYTES = 2**29
#: dtype kinds each member may have ('i' signed, 'u' unsigned, 'f' float, 'U' text).
MEMBERS = {"observations": "iuf", "lengths": "iu", "states": "iu", "actions": "iu",
           "meta": "U"}
#: deflate's largest expansion is 1032:1; a member claiming more is corrupt (or a zip bomb).
_MAX_RATIO = 1100
_INT64_MAX = 2**63 - 1
_NPY_MAGIC = b"\x93NUMPY"
_READ_ERRORS = (OSError, ValueError, EOFError, zlib.error, NotImplementedError, RuntimeError,
                zipfile.BadZipFile)  # RuntimeError: an encrypted entry


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` as a compressed ``.npz`` atomically; the file written."""
    return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _header(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple, np.dtype, int]:
    """(shape, dtype, header bytes) of the ``.npy`` member ``info``, decompressing its header
    only; ValueError if it is no ``.npy`` array."""
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f".npy format version {version} is not supported")
        return shape, dtype, f.tell()


def _check_member(path: Path, key: str, info: zipfile.ZipInfo, shape, dtype, head: int) -> int:
    """The bytes that member ``key`` declares; ModelError if its dtype or sizes are wrong."""
    where = f"{path}: the {key!r} array"
    if dtype.hasobject:
        raise ModelError(f"{where} holds a pickled object array; not loaded (pickles can run "
                         f"code: save plain integer or float arrays)")
    if dtype.kind not in MEMBERS[key] or (key == "meta" and shape != ()):
        raise ModelError(f"{where} has dtype {dtype} and shape {shape}; Demonstrations.save "
                         f"writes {'a text scalar' if key == 'meta' else 'integers'}"
                         f"{' or floats' if 'f' in MEMBERS[key] else ''}")
    nbytes = math.prod(shape) * dtype.itemsize
    if head + nbytes != info.file_size:
        raise ModelError(f"{where} declares shape {shape} ({nbytes} bytes) but its zip entry "
                         f"holds {info.file_size - head} bytes; the file is corrupt")
    stored = info.compress_type == zipfile.ZIP_STORED
    if info.file_size > (1 if stored else _MAX_RATIO) * info.compress_size + 2**16:
        raise ModelError(f"{where} claims {info.file_size} bytes from {info.compress_size} "
                         f"compressed ones, more than compression can give; the file is "
                         f"corrupt (or a zip bomb)")
    return nbytes


def _members(path: Path, zf: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    found: dict[str, zipfile.ZipInfo] = {}
    for info in zf.infolist():
        key = info.filename[:-4] if info.filename.endswith(".npy") else None
        if key in MEMBERS:
            if key in found:
                raise ModelError(f"{path} holds two {key!r} arrays; the file is corrupt")
            found[key] = info
    return found


def _read_members(path: Path, zf: zipfile.ZipFile) -> dict[str, np.ndarray]:
    members = _members(path, zf)
    total = 0
    for key, info in members.items():
        try:
            header = _header(zf, info)
        except _READ_ERRORS as exc:
            raise ModelError(f"{path}: the {key!r} member is not a readable .npy array "
                             f"({exc})") from exc
        total += _check_member(path, key, info, *header)
        if total > MAX_NPZ_BYTES:
            raise ModelError(f"{path} declares more than {MAX_NPZ_BYTES / 2**20:g} MiB of "
                             f"arrays (MAX_NPZ_BYTES); not loaded")
    arrays = {}
    for key, info in members.items():
        with zf.open(info) as f:
            arrays[key] = np.lib.format.read_array(f, allow_pickle=False)
        if arrays[key].dtype.kind == "u" and arrays[key].size and \
                int(arrays[key].max()) > _INT64_MAX:
            i = int(np.argmax(arrays[key] > _INT64_MAX))
            raise ModelError(f"{path}: the {key!r} array holds {int(arrays[key].flat[i])} at "
                             f"index {i}, beyond the int64 range")
    return arrays


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The known arrays of a demonstrations ``.npz`` file, each checked before it is read.

    Raises ModelError naming the file: not a regular file, not a zip archive (a bare ``.npy``
    is named as such), a member that is no ``.npy`` array, an object (pickled) array, a wrong
    dtype, a declared size beyond :data:`MAX_NPZ_BYTES` or inconsistent with the archive,
    unsigned values beyond int64, or a corrupt compressed stream.
    """
    path = Path(path)
    with open_regular(path, "demonstrations file") as f:
        if f.read(len(_NPY_MAGIC)) == _NPY_MAGIC:
            raise ModelError(f"{path} is a single .npy array, not an .npz archive of the arrays "
                             f"that Demonstrations.save writes")
        f.seek(0)
        try:
            with zipfile.ZipFile(f) as zf:
                return _read_members(path, zf)
        except ModelError:
            raise
        except _READ_ERRORS as exc:
            raise ModelError(f"{path} is not a readable demonstrations .npz file ({exc})") \
                from exc

"""Files, safely: atomic writes that never replace what is not a regular file, and reads of
regular files only, bounded in size.

* :func:`atomic_write` writes a temporary file beside the target, fsyncs it, gives it the mode
  of the file it replaces (new files: ``0666 & ~umask``) and renames it over the target; a
  symbolic link is written through (its target is replaced, the link kept). An existing target
  that is not a regular file (a device such as ``/dev/null``, a FIFO, a directory) is refused:
  renaming over it would replace it. Errors name the target, not the temporary file.
* Temporary files are named ``.{name}.{pid}-{random}.tmp``; one left by a process that died
  (``kill -9``) is removed by the next write to the same target.
* :func:`check_output` checks, before any long computation, that a later write will work:
  suffix, not one of the inputs, not a non-regular file, directory present and writable (a
  probe file is created and removed).
* :func:`open_regular` / :func:`read_bytes` open only regular files (a symlink to
  ``/dev/urandom`` or a FIFO is refused without blocking) and read at most a given size.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import BinaryIO

from .errors import ModelError

__all__ = ["atomic_write", "check_output", "open_regular", "read_bytes", "same_file",
           "stale_temporaries"]

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _target(path: str | os.PathLike) -> tuple[Path, os.stat_result | None]:
    """The file a write to ``path`` replaces (symlinks resolved) and its stat, or None if it
    does not exist yet; ModelError for an existing target that is not a regular file."""
    path = Path(path)
    target = Path(os.path.realpath(path))
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target, None
    if not stat.S_ISREG(st.st_mode):
        via = f" (the link {path} points to it)" if target != path.absolute() else ""
        raise ModelError(f"cannot write {target}{via}: it exists and is {_kind(st.st_mode)}, "
                         f"which a write would replace; choose a regular file name")
    return target, st


def _temporary(target: Path) -> tuple[int, str]:
    """A new temporary file ``.{name}.{pid}-{random}.tmp`` beside ``target``: (fd, path)."""
    return tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.{os.getpid()}-",
                            suffix=".tmp")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except PermissionError:  # another user's process
        return True
    except (ProcessLookupError, OverflowError):  # gone, or a pid beyond the system's range
        return False
    return True


def stale_temporaries(target: Path) -> list[Path]:
    """Temporary files of ``target`` left by processes that no longer run."""
    pattern = re.compile(re.escape(f".{target.name}.") + r"(\d{1,10})-[A-Za-z0-9_]+\.tmp")
    try:
        names = os.listdir(target.parent)
    except OSError:
        return []
    return [target.parent / n for n in names
            if (m := pattern.fullmatch(n)) and not _alive(int(m.group(1)))]


def _remove_stale(target: Path) -> None:
    for tmp in stale_temporaries(target):
        try:
            os.unlink(tmp)
        except OSError:
            pass  # another writer removed it first, or we may not: harmless


def _mode(existing: os.stat_result | None) -> int:
    if existing is not None:
        return stat.S_IMODE(existing.st_mode)
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot sync a directory
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Call ``write(binary_file)`` on a temporary file beside ``path``, then rename it over.

    Readers see the old file or the complete new one, never a part; on any error (or Ctrl-C)
    the old file is intact and the temporary removed. Returns the file written: ``path``, or
    the target of the symbolic link ``path``. Raises ModelError for an existing target that is
    not a regular file or a missing directory, and OSError naming the target (not the
    temporary) when writing fails.
    """
    target, existing = _target(path)
    if not target.parent.is_dir():
        raise ModelError(f"cannot write {path}: the directory {target.parent} does not exist")
    _remove_stale(target)
    tmp = None
    try:
        fd, tmp = _temporary(target)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _mode(existing))  # mkstemp makes 0600
        if existing is not None and os.geteuid() == 0:
            try:
                os.chown(tmp, existing.st_uid, existing.st_gid)
            except OSError:
                pass
        _target(path)  # it may have changed meanwhile: never rename over a device
        os.replace(tmp, target)
        tmp = None
        _fsync_directory(target.parent)
    except OSError as exc:
        if exc.filename in (None, tmp) and exc.strerror:
            raise OSError(exc.errno, exc.strerror, str(target)) from exc
        raise
    finally:
        if tmp is not None and os.path.lexists(tmp):
            os.unlink(tmp)
    return target


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether ``a`` and ``b`` name the same file (the same inode if both exist, else the same
    resolved path)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_output(path: str | os.PathLike, suffixes: Iterable[str] = (), *,
                 what: str = "the output", inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check now that :func:`atomic_write` to ``path`` can work later; returns ``Path(path)``.

    Raises ModelError when ``path`` lacks one of ``suffixes`` (case-insensitive), names the
    same file as one of ``inputs``, exists and is not a regular file, or lies in a directory
    that is missing or not writable (a probe file is created there and removed).
    """
    path = Path(path)
    suffixes = tuple(suffixes)
    if suffixes and path.suffix.lower() not in suffixes:
        raise ModelError(f"{what} {path} must end in {' or '.join(suffixes)}")
    for source in inputs:
        if same_file(path, source):
            raise ModelError(f"{what} {path} is the same file as the input {source}; writing "
                             f"it would destroy the input: choose another name")
    target, _ = _target(path)
    if not target.parent.is_dir():
        raise ModelError(f"cannot write {path}: the directory {target.parent} does not exist")
    try:
        fd, probe = _temporary(target)
    except OSError as exc:
        raise ModelError(f"cannot write {path}: the directory {target.parent} is not "
                         f"writable ({exc.strerror})") from exc
    os.close(fd)
    os.unlink(probe)
    return path


def open_regular(path: str | os.PathLike, what: str = "file") -> BinaryIO:
    """``path`` opened for binary reading if it is a regular file (symlinks followed); a FIFO
    is refused without waiting for a writer. ModelError naming ``what`` otherwise."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ModelError(f"no such {what}: {path}") from None
    except OSError as exc:
        raise ModelError(f"cannot read the {what} {path}: {exc.strerror}") from exc
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise ModelError(f"{path} is {_kind(mode)}, not a {what}; give a regular file")
    if hasattr(os, "set_blocking"):
        os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def read_bytes(path: str | os.PathLike, limit: int, what: str = "file") -> bytes:
    """The content of the regular file ``path``, refused (ModelError) above ``limit`` bytes."""
    with open_regular(path, what) as f:
        size = os.fstat(f.fileno()).st_size
        data = f.read(limit + 1) if size <= limit else b""
    if size > limit or len(data) > limit:
        raise ModelError(f"{path} is larger than {limit / 2**20:g} MiB, the most a {what} may "
                         f"hold; it is not one, or split it")
    return data

"""The tutorials, executed once: where their executed copies live and how they are made.

The test run (``tests/docs/test_tutorials.py``) executes each ``tutorials/*.ipynb`` with
:func:`execute` and writes the executed copy to :func:`executed_dir` (``build/tutorials/``);
the site (``docs/hooks/pgm_site.py``) renders that copy, so the notebooks run once and the
site shows their real outputs. A copy records the SHA-256 of the notebook it was executed from
(:func:`is_fresh`), so an edited notebook is never shown with stale outputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TUTORIALS = ROOT / "tutorials"
#: Environment variable: the build folder (default ``build``); executed copies go to its
#: ``tutorials/`` folder.
BUILD_VARIABLE = "PGM_DOCS_BUILD"
#: Environment variable: seconds one notebook may run in all (default :data:`TIMEOUT`).
TIMEOUT_VARIABLE = "PGM_NOTEBOOK_TIMEOUT"
TIMEOUT = 300
#: The metadata key of an executed copy: ``{"source_sha256", "status", "seconds"}``.
KEY = "pgm_executed"
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def sources() -> list[Path]:
    """The tutorial notebooks, in their numbered order (the file names sort that way)."""
    return sorted(TUTORIALS.glob("*.ipynb"))


def build_dir() -> Path:
    """The build folder (``$PGM_DOCS_BUILD``, default ``build/``)."""
    return Path(os.environ.get(BUILD_VARIABLE) or ROOT / "build").resolve()


def executed_dir() -> Path:
    """Where executed copies are written and read: the build folder's ``tutorials/``."""
    return build_dir() / "tutorials"


def digest(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def executed_copy(source: Path) -> Path:
    """The path of ``source``'s executed copy (which may not exist)."""
    return executed_dir() / source.name


def is_fresh(source: Path) -> bool:
    """Whether ``source`` has an executed copy made from its current content."""
    copy = executed_copy(source)
    if not copy.is_file():
        return False
    try:
        meta = json.loads(copy.read_text(encoding="utf-8"))["metadata"].get(KEY, {})
    except (ValueError, KeyError, TypeError):
        return False
    return meta.get("source_sha256") == digest(source)


@dataclass(frozen=True)
class Outcome:
    """One notebook's execution: its executed copy, the time it took, and the failure (a
    message naming the cell, with its source and traceback) or ``None``."""

    source: Path
    copy: Path
    seconds: float
    error: str | None


def timeout() -> float:
    """Seconds one notebook may run (``$PGM_NOTEBOOK_TIMEOUT``, default :data:`TIMEOUT`)."""
    return float(os.environ.get(TIMEOUT_VARIABLE) or TIMEOUT)


def execute(source: Path, limit: float | None = None) -> Outcome:
    """Run ``source`` top to bottom in a fresh kernel (working directory: its folder) within
    ``limit`` seconds in all, and write the executed copy (outputs up to the failing cell, if
    one fails) to :func:`executed_copy`."""
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

    limit = timeout() if limit is None else limit
    nb = nbformat.read(source, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", allow_errors=False,
                            resources={"metadata": {"path": str(source.parent)}})
    start = time.monotonic()
    current = {"index": None}
    client.timeout_func = lambda cell: max(1, int(limit - (time.monotonic() - start)))
    client.on_cell_start = lambda cell, cell_index: current.update(index=cell_index)
    error = None
    try:
        client.execute()
    except (CellExecutionError, CellTimeoutError, DeadKernelError) as exc:
        error = _failure(source, nb, current["index"], exc, limit)
    seconds = time.monotonic() - start
    nb.metadata[KEY] = {"source_sha256": digest(source), "seconds": round(seconds, 2),
                        "status": "ok" if error is None else "error"}
    copy = executed_copy(source)
    copy.parent.mkdir(parents=True, exist_ok=True)
    partial = copy.with_name(copy.name + ".part")
    nbformat.write(nb, partial)
    os.replace(partial, copy)
    return Outcome(source, copy, seconds, error)


def run(source: Path, limit: float | None = None) -> Outcome:
    """:func:`execute`, with any other error (a kernel that does not start, a file that is not a
    notebook) returned as the outcome's error instead of raised."""
    start = time.monotonic()
    try:
        return execute(source, limit)
    except Exception:
        return Outcome(source, executed_copy(source), time.monotonic() - start,
                       f"{source} could not be executed:\n{traceback.format_exc()}")


def _failure(source: Path, nb, index: int | None, exc: Exception, limit: float) -> str:
    """The failure message: notebook, cell number, what happened, the cell and traceback."""
    from nbclient.exceptions import CellTimeoutError

    name = source.relative_to(ROOT) if source.is_relative_to(ROOT) else source
    where = f"{name}, cell {index}" if index is not None else str(name)
    if isinstance(exc, CellTimeoutError):
        cell = nb.cells[index].source if index is not None else ""
        return (f"{where}: the notebook ran past its time limit of {limit:g} s "
                f"(${TIMEOUT_VARIABLE} sets it) in this cell:\n{cell}")
    return f"{where} failed:\n{_ANSI.sub('', str(exc))}"

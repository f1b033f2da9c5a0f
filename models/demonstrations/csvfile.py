"""The ``.csv`` file of :class:`~models.Demonstrations`.

Columns ``trajectory,time,observation`` (or ``y0,y1,...`` for vector observations) and
optional ``state,action``; a first line ``# pgm {json}`` carries the metadata. Reading is
strict: a regular file of at most :data:`MAX_CSV_BYTES`; each column once; ``trajectory``,
``time``, ``state`` and ``action`` plain ASCII integers (``1_0`` and non-ASCII digits are
refused, not read as 10 or 12); an observation an ASCII integer (an integral float such as
``3.0``, as spreadsheets write, is accepted), or empty / ``nan`` / ``-1`` for a missing one;
vector entries ASCII decimal floats. Errors name the file, the real line number (metadata and
blank lines counted) and the column.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from pathlib import Path

import numpy as np

from pgm.errors import ModelError
from pgm.files import read_bytes

__all__ = ["CSV_MAGIC", "MAX_CSV_BYTES", "csv_text", "parse_meta", "read_csv"]

CSV_MAGIC = "# pgm "
#: Most bytes a demonstrations ``.csv`` may hold.
MAX_CSV_BYTES = 2**26
_INTEGER = re.compile(r"[+-]?[0-9]+", re.ASCII)
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[+-]?(?:nan|inf|"
                    r"infinity)", re.ASCII | re.IGNORECASE)
_TRUTH = ("state", "action")


def parse_meta(text: str, where: str) -> dict:
    """The metadata dict stored as JSON ``text`` in a file; ModelError naming ``where`` if it is
    corrupt (bad JSON, nesting too deep, integers of over 4300 digits) or not a JSON object."""
    try:
        meta = json.loads(text)
    except (ValueError, RecursionError) as exc:  # ValueError includes JSONDecodeError
        raise ModelError(f"{where}: corrupt metadata ({type(exc).__name__}: {exc})") from exc
    if not isinstance(meta, dict):
        raise ModelError(f"{where}: corrupt metadata (a JSON {type(meta).__name__}, expected an "
                         f"object {{...}})")
    return meta


def csv_text(demos) -> str:
    """The CSV text of ``demos`` (what :meth:`Demonstrations.save` writes to a ``.csv``)."""
    out = io.StringIO()
    out.write(CSV_MAGIC + json.dumps(demos.meta) + "\n")
    writer = csv.writer(out, lineterminator="\n")
    value_cols = ["observation"] if demos.discrete else \
        [f"y{i}" for i in range(demos.observations[0].shape[1])]
    truth = [n for n in _TRUTH if getattr(demos, n + "s") is not None]
    writer.writerow(["trajectory", "time", *value_cols, *truth])
    for b, y in enumerate(demos.observations):
        columns = [getattr(demos, n + "s")[b].tolist() for n in truth]
        rows = y.tolist()
        for t in range(len(y)):
            values = [rows[t]] if demos.discrete else [repr(float(v)) for v in rows[t]]
            writer.writerow([b, t, *values, *(c[t] for c in columns)])
    return out.getvalue()


class _Cells:
    """Reads the typed cells of one row; errors name file, line and column."""

    def __init__(self, path: Path, columns: list[str]):
        self.path, self.columns = path, columns
        self.line = 0

    def fail(self, j: int, problem: str) -> ModelError:
        return ModelError(f"{self.path}, line {self.line}, column {j + 1} "
                          f"({self.columns[j]}): {problem}")

    def integer(self, row: list[str], j: int) -> int:
        cell = row[j].strip()
        if not _INTEGER.fullmatch(cell) or len(cell) > 20 or not -(2**63) <= int(cell) < 2**63:
            raise self.fail(j, f"{row[j]!r:.40} is not a plain integer in int64 (ASCII digits "
                               f"only)")
        return int(cell)

    def symbol(self, row: list[str], j: int) -> int:
        """A discrete observation: int64, or -1 for an empty or NaN (missing) cell."""
        cell = row[j].strip()
        if cell == "" or cell.lower() in ("nan", "+nan", "-nan"):
            return -1
        if _INTEGER.fullmatch(cell):
            value = int(cell) if len(cell) <= 20 else None
        elif _FLOAT.fullmatch(cell) and float(cell).is_integer():
            value = int(float(cell))
        else:
            value = None
        if value is None or not -(2**63) <= value < 2**63:
            raise self.fail(j, f"observation {row[j]!r:.40} is not an integer symbol in int64 "
                               f"(0..Y-1, or -1 / empty for missing)")
        return value

    def real(self, row: list[str], j: int) -> float:
        cell = row[j].strip()
        if cell == "":
            return float("nan")
        if not _FLOAT.fullmatch(cell):
            raise self.fail(j, f"{row[j]!r:.40} is not a decimal number (ASCII)")
        return float(cell)


def _columns(path: Path, header: list[str], line: int) -> tuple[list[int], bool]:
    """(the value columns, discrete?) of a header row; ModelError for a bad header."""
    if header[:2] != ["trajectory", "time"]:
        raise ModelError(f"{path}, line {line}: expected a header 'trajectory,time,observation' "
                         f"(or y0,y1,...; optional state,action)")
    seen = set()
    for name in header:
        if name in seen:
            raise ModelError(f"{path}, line {line}: the column {name!r} appears twice")
        seen.add(name)
    discrete = [i for i, c in enumerate(header) if c == "observation"]
    vector = [i for i, c in enumerate(header) if re.fullmatch(r"y[0-9]+", c, re.ASCII)]
    if discrete and vector:
        raise ModelError(f"{path}, line {line}: both an 'observation' column and vector columns "
                         f"y0, y1, ...: give one kind")
    if not discrete and not vector:
        raise ModelError(f"{path}, line {line}: no 'observation' or 'y0, y1, ...' column")
    if vector and sorted(header[i] for i in vector) != sorted(f"y{k}" for k in
                                                               range(len(vector))):
        raise ModelError(f"{path}, line {line}: vector columns must be y0..y{len(vector) - 1}")
    if vector:
        vector.sort(key=lambda i: int(header[i][1:]))
    return discrete or vector, bool(discrete)


def _text(path: Path) -> tuple[str, dict, int]:
    """(the CSV body, the metadata, lines before the body) of a file."""
    try:
        text = read_bytes(path, MAX_CSV_BYTES, "demonstrations .csv file").decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{path} is not a readable UTF-8 CSV file ({exc})") from exc
    if text.startswith(CSV_MAGIC):
        header, _, text = text.partition("\n")
        return text, parse_meta(header[len(CSV_MAGIC):], f"{path}, line 1"), 1
    return text, {}, 0


def read_csv(path: str | os.PathLike):
    """``(observations, states, actions, meta)`` of a demonstrations ``.csv`` file: lists with
    one array-like per trajectory (states / actions None without their column)."""
    path = Path(path)
    text, meta, skipped = _text(path)
    reader = csv.reader(io.StringIO(text))
    traj: dict[int, dict[str, list]] = {}
    cells = columns = value_cols = None
    last = 0  # the physical line where the previous record ended
    try:
        for row in reader:
            line, last = last + 1 + skipped, reader.line_num  # a record may span lines
            if not row:
                continue  # a blank line
            if columns is None:
                columns, (value_cols, discrete) = row, _columns(path, row, line)
                cells = _Cells(path, columns)
                continue
            cells.line = line
            _row(cells, row, traj, value_cols, discrete)
    except csv.Error as exc:
        raise ModelError(f"{path}, line {reader.line_num + skipped}: malformed CSV ({exc})") \
            from exc
    if columns is None:
        raise ModelError(f"{path}: expected a header 'trajectory,time,observation' (or "
                         f"y0,y1,...; optional state,action)")
    return _assemble(path, traj, columns, discrete) + (meta,)


def _row(cells: _Cells, row: list[str], traj: dict, value_cols: list[int],
         discrete: bool) -> None:
    columns = cells.columns
    if len(row) != len(columns):
        raise ModelError(f"{cells.path}, line {cells.line}: {len(row)} fields, expected "
                         f"{len(columns)} ({','.join(columns)})")
    b, t = cells.integer(row, 0), cells.integer(row, 1)
    rec = traj.setdefault(b, {"y": [], "state": [], "action": []})
    if t != len(rec["y"]):
        raise ModelError(f"{cells.path}, line {cells.line}: trajectory {b} jumps to time {t}, "
                         f"expected {len(rec['y'])} (rows must be in time order)")
    if discrete:
        rec["y"].append(cells.symbol(row, value_cols[0]))
    else:
        rec["y"].append([cells.real(row, j) for j in value_cols])
    for j, name in enumerate(columns):
        if name in _TRUTH:
            rec[name].append(cells.integer(row, j))


def _assemble(path: Path, traj: dict, columns: list[str], discrete: bool):
    if not traj:
        raise ModelError(f"{path}: no data rows")
    ids = sorted(traj)
    if ids != list(range(len(ids))):
        raise ModelError(f"{path}: trajectory ids must be 0..{len(ids) - 1}, got {ids[:10]}")
    obs = [np.asarray(traj[b]["y"], dtype=np.int64 if discrete else np.float64) for b in ids]
    truth = [[traj[b][c] for b in ids] if c in columns else None for c in _TRUTH]
    return obs, truth[0], truth[1]

"""Demonstrations: the observed trajectories (and, for simulated data, the hidden truth).

Files: ``.npz`` (arrays plus a JSON header, loaded without pickle) or ``.csv`` with columns
``trajectory,time,observation`` (``y0,y1,...`` for vector observations) and optional
``state,action``; a first comment line ``# pgm {json}`` carries the metadata, e.g. the model
description that lets ``pgm fit`` run on the file alone. Writes are atomic (temporary file,
then rename).
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pgm.checks import as_int64, integer
from pgm.errors import ModelError

__all__ = ["Demonstrations", "atomic_write"]

_CSV_MAGIC = "# pgm "


def atomic_write(path: str | os.PathLike, write) -> None:
    """Call ``write(file_object)`` on a temporary file beside ``path``, then rename it over."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".",
                               prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _parse_meta(text: str, where: str) -> dict:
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


def _symbol(cell: str, value: float, where: str) -> int:
    """The discrete observation in a CSV ``cell`` (``value``: its float): the int64 it spells,
    or -1 (missing) for an empty or NaN cell; ModelError naming ``where`` otherwise."""
    if value != value:
        return -1
    try:
        symbol = int(cell)  # exact, unlike int(value) beyond 2**53
    except ValueError:  # "3.0", "1e3", "inf", "0.5"
        symbol = int(value) if value.is_integer() else None
    if symbol is None or not -(2**63) <= symbol < 2**63:
        raise ModelError(f"{where}: observation {cell!r} is not an integer symbol in int64 "
                         f"(0..Y-1, or -1 / empty for missing)")
    return symbol


def _trajectories(seqs, what: str) -> list:
    """The list of per-trajectory sequences ``seqs`` (ModelError if it is not iterable)."""
    if isinstance(seqs, Tensor | np.ndarray) and seqs.ndim == 1:
        seqs = [seqs]
    try:
        return list(seqs)
    except TypeError as exc:
        raise ModelError(f"{what} must be a sequence with one array per trajectory, got "
                         f"{type(seqs).__name__}; e.g. [[0, 1, 2], [3, 4]] for two "
                         f"trajectories") from exc


def _as_sequence(x, trajectory: int, what: str) -> Tensor:
    try:
        t = torch.as_tensor(np.asarray(x))
    except (TypeError, ValueError) as exc:
        raise ModelError(f"trajectory {trajectory}: {what} is not a numeric array") from exc
    if t.dim() == 0:
        raise ModelError(f"trajectory {trajectory}: {what} is the single number {x!r}, not a "
                         f"sequence over time steps; pass one sequence per trajectory, e.g. "
                         f"[[0, 1, 2]] for one trajectory of three steps")
    if t.dtype == torch.bool or t.is_complex():
        raise ModelError(f"trajectory {trajectory}: {what} has dtype {t.dtype}; expected "
                         f"integers or floats")
    if t.is_floating_point() and t.dim() == 1 and what != "observations":
        raise ModelError(f"trajectory {trajectory}: {what} must be integers, got {t.dtype}")
    return t.to(torch.float64) if t.is_floating_point() else t.to(torch.long)


class Demonstrations:
    """A list of observed trajectories of possibly different lengths.

    Args:
        observations: one sequence per trajectory: 1-D ints (-1 = missing) for discrete
            observations, or (T, d) floats (NaN row = missing) for continuous ones.
        states: optional true state sequences (same lengths), e.g. from simulation.
        actions: optional true action sequences (same lengths; the last carries no information).
        meta: optional JSON-able dict, e.g. ``{"model": PolicyRecognition.describe()}``.
    """

    def __init__(self, observations: Sequence, states: Sequence | None = None,
                 actions: Sequence | None = None, meta: dict | None = None):
        observations = _trajectories(observations, "observations")
        if not observations:
            raise ModelError("Demonstrations need at least one trajectory")
        self.observations = [_as_sequence(y, b, "observations") for b, y in enumerate(observations)]
        kinds = {(y.is_floating_point(), y.dim(), tuple(y.shape[1:])) for y in self.observations}
        if len(kinds) != 1:
            raise ModelError(f"all trajectories must have observations of one kind (ints, or "
                             f"float vectors of one size); found {sorted(kinds)}")
        for b, y in enumerate(self.observations):
            if len(y) == 0:
                raise ModelError(f"trajectory {b} is empty; every trajectory needs at least one "
                                 f"time step (use -1 / NaN for a missing observation)")
            if not y.is_floating_point() and y.dim() != 1:
                raise ModelError(f"trajectory {b}: integer observations must be 1-D, got shape "
                                 f"{tuple(y.shape)}")
            if y.is_floating_point() and y.dim() != 2:
                raise ModelError(f"trajectory {b}: float observations must be (T, d), got shape "
                                 f"{tuple(y.shape)}; reshape 1-D values to (T, 1)")
        self.states = self._truth(states, "states")
        self.actions = self._truth(actions, "actions")
        if meta is not None and not isinstance(meta, dict):
            raise ModelError(f"meta must be a dict (a JSON object), got {type(meta).__name__}; "
                             f"e.g. {{'note': ...}}")
        self.meta = dict(meta or {})

    def _truth(self, seqs, what: str) -> list[Tensor] | None:
        if seqs is None:
            return None
        seqs = [_as_sequence(x, b, what) for b, x in enumerate(_trajectories(seqs, what))]
        if len(seqs) != len(self.observations):
            raise ModelError(f"{len(seqs)} {what} sequences for {len(self.observations)} "
                             f"trajectories")
        for b, (x, y) in enumerate(zip(seqs, self.observations, strict=True)):
            if x.shape != (len(y),):
                raise ModelError(f"trajectory {b}: {what} has shape {tuple(x.shape)} but there "
                                 f"are {len(y)} observations")
        return seqs

    # ----------------------------------------------------------------------------- views
    def __len__(self) -> int:
        return len(self.observations)

    def __getitem__(self, index) -> Demonstrations:
        """A subset of trajectories (an int, slice or list of ints)."""
        if isinstance(index, slice):
            idx = list(range(len(self))[index])
        else:
            scalar = hasattr(index, "__index__") and getattr(index, "ndim", 0) == 0
            try:
                items = [index] if scalar else list(index)
            except TypeError as exc:
                raise ModelError(f"trajectories are indexed by an int, a slice or a sequence "
                                 f"of ints, got {index!r:.80}") from exc
            idx = [integer(i, "a trajectory index", hint="Index by an int, a slice or a "
                           "sequence of ints (for a boolean mask: np.flatnonzero(mask)).")
                   for i in items]
        if any(not -len(self) <= i < len(self) for i in idx):
            raise ModelError(f"trajectory index out of range for {len(self)} trajectories: {idx}")
        pick = [self.observations[i] for i in idx]
        return Demonstrations(pick,
                              None if self.states is None else [self.states[i] for i in idx],
                              None if self.actions is None else [self.actions[i] for i in idx],
                              self.meta)

    @property
    def lengths(self) -> Tensor:
        """(B,) int64 number of time steps per trajectory."""
        return torch.tensor([len(y) for y in self.observations], dtype=torch.long)

    @property
    def discrete(self) -> bool:
        return not self.observations[0].is_floating_point()

    def padded(self) -> Tensor:
        """Observations padded to (B, T) int64 with -1, or (B, T, d) float64 with NaN."""
        fill = float("nan") if not self.discrete else -1
        return torch.nn.utils.rnn.pad_sequence(self.observations, batch_first=True,
                                               padding_value=fill)

    def visited(self, n_states: int) -> Tensor:
        """(S,) bool: states where the true agent took an informative action (t < T - 1).

        Raises ModelError naming the trajectory and step of a true state outside
        ``0..n_states-1``.
        """
        if self.states is None:
            raise ModelError("these demonstrations carry no true states (only simulated data do)")
        n_states = integer(n_states, "n_states", 1)
        seen = torch.zeros(n_states, dtype=torch.bool)
        for b, s in enumerate(self.states):
            bad = (s < 0) | (s >= n_states)
            if bad.any():
                t = int(bad.nonzero()[0, 0])
                raise ModelError(f"trajectory {b}, step {t}: true state {int(s[t])} is not a "
                                 f"state of a model with {n_states} states (0.."
                                 f"{n_states - 1}); these demonstrations belong to another "
                                 f"model")
            seen[s[:-1]] = True
        return seen

    def __repr__(self) -> str:
        lengths = self.lengths
        kind = "discrete" if self.discrete else f"{self.observations[0].shape[1]}-d"
        return (f"Demonstrations({len(self)} trajectories, {kind} observations, lengths "
                f"{int(lengths.min())}..{int(lengths.max())}, "
                f"{'with' if self.states is not None else 'no'} true states)")

    # ----------------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> None:
        """Write to ``.npz`` or ``.csv`` (by suffix), atomically."""
        path = Path(path)
        if path.suffix == ".npz":
            arrays = {"observations": torch.cat(self.observations).numpy(),
                      "lengths": self.lengths.numpy(),
                      "meta": np.array(json.dumps(self.meta))}
            for name in ("states", "actions"):
                seqs = getattr(self, name)
                if seqs is not None:
                    arrays[name] = torch.cat(seqs).numpy()
            atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
        elif path.suffix == ".csv":
            atomic_write(path, lambda f: f.write(self._csv_text().encode()))
        else:
            raise ModelError(f"unknown demonstrations format {path.suffix!r} for {path}; use "
                             f".npz or .csv")

    def _csv_text(self) -> str:
        out = io.StringIO()
        out.write(_CSV_MAGIC + json.dumps(self.meta) + "\n")
        writer = csv.writer(out, lineterminator="\n")
        value_cols = ["observation"] if self.discrete else \
            [f"y{i}" for i in range(self.observations[0].shape[1])]
        truth = [n for n in ("state", "action") if getattr(self, n + "s") is not None]
        writer.writerow(["trajectory", "time", *value_cols, *truth])
        for b, y in enumerate(self.observations):
            for t in range(len(y)):
                values = [int(y[t])] if self.discrete else [repr(float(v)) for v in y[t]]
                extra = [int(getattr(self, n + "s")[b][t]) for n in truth]
                writer.writerow([b, t, *values, *extra])
        return out.getvalue()

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstrations:
        """Read a file written by :meth:`save` (or a hand-made CSV with the same columns)."""
        path = Path(path)
        if not path.exists():
            raise ModelError(f"no such demonstrations file: {path}")
        if path.suffix == ".npz":
            return cls._load_npz(path)
        if path.suffix == ".csv":
            return cls._load_csv(path)
        raise ModelError(f"unknown demonstrations format {path.suffix!r} for {path}; use "
                         f".npz or .csv")

    @classmethod
    def _load_npz(cls, path: Path) -> Demonstrations:
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error,
                NotImplementedError, RuntimeError) as exc:  # RuntimeError: "encrypted" entries
            reason = "not a zip archive of arrays" if "pickle" in str(exc) else str(exc)
            raise ModelError(f"{path} is not a readable demonstrations .npz file ({reason})") \
                from exc
        for key in ("observations", "lengths"):
            if key not in arrays:
                raise ModelError(f"{path} has no {key!r} array; it was not written by "
                                 f"Demonstrations.save")
        for key in ("observations", "states", "actions"):
            if key in arrays and arrays[key].ndim == 0:
                raise ModelError(f"{path}: the {key!r} array is a single value, not one entry "
                                 f"per time step; the file is corrupt")
        total = len(arrays["observations"])
        lengths = as_int64(arrays["lengths"], f"{path}: lengths", 1, total,
                           hint="Each is the number of time steps of one trajectory.").numpy()
        if lengths.ndim != 1 or lengths.sum() != total:
            raise ModelError(f"{path}: lengths (shape {lengths.shape}, sum {int(lengths.sum())}) "
                             f"disagree with the {total} stored observations")
        split = np.cumsum(lengths)[:-1]

        def parts(key):
            return None if key not in arrays else np.split(arrays[key], split)

        meta = _parse_meta(str(arrays["meta"]), str(path)) if "meta" in arrays else {}
        return cls(parts("observations"), parts("states"), parts("actions"), meta)

    @classmethod
    def _load_csv(cls, path: Path) -> Demonstrations:
        try:
            text = path.read_text(encoding="utf-8-sig")  # -sig: a byte order mark is skipped
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"{path} is not a readable UTF-8 CSV file ({exc})") from exc
        meta = {}
        if text.startswith(_CSV_MAGIC):
            header, _, text = text.partition("\n")
            meta = _parse_meta(header[len(_CSV_MAGIC):], f"{path}, line 1")
        try:
            rows = list(csv.reader(io.StringIO(text)))
        except csv.Error as exc:
            raise ModelError(f"{path}: malformed CSV ({exc})") from exc
        if not rows or rows[0][:2] != ["trajectory", "time"]:
            raise ModelError(f"{path}: expected a header 'trajectory,time,observation' "
                             f"(or y0,y1,...; optional state,action)")
        columns, body = rows[0], [r for r in rows[1:] if r]
        value_cols = [i for i, c in enumerate(columns) if c == "observation" or
                      (c.startswith("y") and c[1:].isdigit())]
        if not value_cols:
            raise ModelError(f"{path}: no 'observation' or 'y0, y1, ...' column")
        discrete = columns[value_cols[0]] == "observation"
        traj: dict[int, dict[str, list]] = {}
        for line, row in enumerate(body, start=2):
            if len(row) != len(columns):
                raise ModelError(f"{path}, line {line}: {len(row)} fields, expected "
                                 f"{len(columns)} ({','.join(columns)})")
            try:
                b, t = int(row[0]), int(row[1])
                values = [float(row[i]) if row[i] != "" else float("nan") for i in value_cols]
                extra = {c: int(row[i]) for i, c in enumerate(columns) if c in ("state", "action")}
            except ValueError as exc:
                raise ModelError(f"{path}, line {line}: {exc}") from exc
            rec = traj.setdefault(b, {"time": [], "y": [], "state": [], "action": []})
            if t != len(rec["time"]):
                raise ModelError(f"{path}, line {line}: trajectory {b} jumps to time {t}, "
                                 f"expected {len(rec['time'])} (rows must be in time order)")
            rec["time"].append(t)
            if discrete:
                rec["y"].append(_symbol(row[value_cols[0]], values[0], f"{path}, line {line}"))
            else:
                rec["y"].append(values)
            for c, v in extra.items():
                rec[c].append(v)
        if not traj:
            raise ModelError(f"{path}: no data rows")
        ids = sorted(traj)
        if ids != list(range(len(ids))):
            raise ModelError(f"{path}: trajectory ids must be 0..{len(ids) - 1}, got {ids[:10]}")
        obs = [np.asarray(traj[b]["y"], dtype=np.int64 if discrete else np.float64) for b in ids]
        truth = {c: [traj[b][c] for b in ids] if c in columns else None
                 for c in ("state", "action")}
        return cls(obs, truth["state"], truth["action"], meta)

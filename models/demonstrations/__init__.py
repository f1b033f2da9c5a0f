"""Demonstrations: the observed trajectories (and, for simulated data, the hidden truth).

Files: ``.npz`` (arrays plus a JSON header, loaded without pickle; :mod:`.npzfile`) or
``.csv`` with columns ``trajectory,time,observation`` (``y0,y1,...`` for vector observations)
and optional ``state,action``; a first comment line ``# pgm {json}`` carries the metadata, e.g.
the model description that lets ``pgm fit`` run on the file alone (:mod:`.csvfile`). Writes are
atomic (:func:`pgm.files.atomic_write`); reads accept regular files only, bounded in size.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pgm.checks import as_int64, integer
from pgm.errors import ModelError
from pgm.files import atomic_write

from .csvfile import csv_text, parse_meta, read_csv
from .npzfile import read_npz, write_npz

__all__ = ["Demonstrations", "atomic_write"]  # atomic_write: re-exported from pgm.files

_INT64_MAX = 2**63 - 1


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


def _array(x, trajectory: int, what: str) -> np.ndarray:
    """``x`` as a numpy array; a tensor is detached (``requires_grad`` is dropped: the data are
    constants) and copied to the CPU; sparse and meta tensors are refused."""
    if isinstance(x, Tensor):
        if x.layout != torch.strided or x.is_meta:
            raise ModelError(f"trajectory {trajectory}: {what} is a {x.layout} tensor on "
                             f"{x.device}; pass a dense tensor with values (x.to_dense())")
        x = x.detach().cpu()
        x = (x.double() if x.dtype == torch.bfloat16 else x).numpy()
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ModelError(f"trajectory {trajectory}: {what} is not a numeric array") from exc
    if arr.dtype.kind == "u" and arr.size and int(arr.max()) > _INT64_MAX:
        t = int(np.unravel_index(np.argmax(arr > _INT64_MAX), arr.shape)[0]) if arr.ndim else 0
        raise ModelError(f"trajectory {trajectory}, step {t}: {what} holds an unsigned value "
                         f"beyond the int64 range")
    return arr


def _as_sequence(x, trajectory: int, what: str) -> Tensor:
    arr = _array(x, trajectory, what)
    if arr.dtype == object or arr.dtype.kind not in "biufc":
        raise ModelError(f"trajectory {trajectory}: {what} is not a numeric array (dtype "
                         f"{arr.dtype})")
    t = torch.as_tensor(arr.astype(np.int64) if arr.dtype.kind == "u" else arr)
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
    def save(self, path: str | os.PathLike) -> Path:
        """Write to ``.npz`` or ``.csv`` (by suffix), atomically; returns the file written (the
        target of ``path`` when it is a symbolic link)."""
        path = Path(path)
        if path.suffix == ".npz":
            arrays = {"observations": torch.cat(self.observations).numpy(),
                      "lengths": self.lengths.numpy(),
                      "meta": np.array(json.dumps(self.meta))}
            for name in ("states", "actions"):
                seqs = getattr(self, name)
                if seqs is not None:
                    arrays[name] = torch.cat(seqs).numpy()
            return write_npz(path, arrays)
        if path.suffix == ".csv":
            return atomic_write(path, lambda f: f.write(csv_text(self).encode()))
        raise ModelError(f"unknown demonstrations format {path.suffix!r} for {path}; use "
                         f".npz or .csv")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstrations:
        """Read a file written by :meth:`save` (or a hand-made CSV with the same columns).

        Only regular files are read, and only their known content (see
        :mod:`models.demonstrations.npzfile` and :mod:`models.demonstrations.csvfile` for the
        checks and size caps). A file in which every observation is missing loads with a
        warning: it carries no evidence (every log-likelihood is 0).
        """
        path = Path(path)
        if path.suffix not in (".npz", ".csv"):
            raise ModelError(f"unknown demonstrations format {path.suffix!r} for {path}; use "
                             f".npz or .csv")
        parts = cls._npz_parts(path, read_npz(path)) if path.suffix == ".npz" else \
            read_csv(path)
        try:
            demos = cls(*parts)
        except ModelError as exc:  # e.g. states of another length: name the file
            raise ModelError(f"{path}: {exc}") from exc
        if all(bool(demos.missing(b).all()) for b in range(len(demos))):
            warnings.warn(f"{path}: every observation is missing; the data carry no evidence "
                          f"(every policy has log-likelihood 0)", UserWarning, stacklevel=2)
        return demos

    def missing(self, trajectory: int) -> Tensor:
        """(T_b,) bool: the missing observations of one trajectory (-1, or a NaN row)."""
        y = self.observations[integer(trajectory, "trajectory", -len(self), len(self) - 1)]
        return y < 0 if self.discrete else torch.isnan(y).any(-1)

    def check_truth(self, n_states: int, n_actions: int) -> None:
        """Raise ModelError naming trajectory and step of a true state outside
        ``0..n_states-1`` or a true action outside ``0..n_actions-1`` (nothing to check for
        data without them)."""
        for what, seqs, n in (("state", self.states, n_states),
                              ("action", self.actions, n_actions)):
            for b, x in enumerate(seqs or ()):
                bad = (x < 0) | (x >= n)
                if bad.any():
                    t = int(bad.nonzero()[0, 0])
                    raise ModelError(f"trajectory {b}, step {t}: true {what} {int(x[t])} is "
                                     f"outside 0..{n - 1} of the model; the file's {what}s "
                                     f"belong to another model or are corrupt")

    @staticmethod
    def _npz_parts(path: Path, arrays: dict) -> tuple:
        """(observations, states, actions, meta) of the arrays of a ``.npz`` file."""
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

        meta = parse_meta(str(arrays["meta"]), str(path)) if "meta" in arrays else {}
        return parts("observations"), parts("states"), parts("actions"), meta

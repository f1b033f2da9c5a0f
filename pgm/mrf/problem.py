"""The shared problem representation and validation of the Potts MAP solvers (see
:mod:`pgm.mrf`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..checks import as_float64, beats
from ..errors import ModelError

#: Finite s-t capacities are scaled so that their total is at most this many integer units
#: (scipy's max-flow works in int32), and a forbidden assignment costs ``_INF_CAP > total``.
_CAP_TOTAL = 2**29
_INF_CAP = 2**30

METHODS = ("icm", "expansion", "bp")


# --------------------------------------------------------------------------------------------
# Validation and the shared problem representation
# --------------------------------------------------------------------------------------------


def _beta(beta: Any) -> float:
    """The validated smoothing strength: a finite float >= 0."""
    try:
        b = float(beta.item() if isinstance(beta, Tensor | np.ndarray) else beta)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ModelError(f"beta must be a finite number >= 0, got {beta!r}") from exc
    if not math.isfinite(b) or b < 0:
        raise ModelError(f"beta must be a finite number >= 0, got {b}")
    return b


class _Problem:
    """A validated Potts problem in numpy float64 with its CSR adjacency (private)."""

    def __init__(self, unary: Any, edges: Any, weights: Any, beta: Any):
        u = as_float64(unary, "unary")
        if u.dim() != 2 or u.shape[0] == 0 or u.shape[1] == 0:
            raise ModelError(f"unary must be a non-empty (state, label) array of shape (S, A), "
                             f"got shape {tuple(u.shape)}")
        self.unary = u.numpy()
        self.S, self.A = self.unary.shape
        for bad, problem in ((np.isnan(self.unary), "NaN"),
                             (self.unary == np.inf, "+inf")):
            if bad.any():
                s, a = (int(k) for k in np.argwhere(bad)[0])
                raise ModelError(f"unary[{s}, {a}] (state {s}, label {a}) is {problem}; unary "
                                 f"holds log-potentials: finite, or -inf to forbid a label")
        dead = np.isneginf(self.unary).all(axis=1)
        if dead.any():
            s = int(np.flatnonzero(dead)[0])
            raise ModelError(f"unary[{s}] (state {s}) is -inf for every label, so every labeling "
                             f"has score -inf ({int(dead.sum())} such states); allow at least "
                             f"one label at every state")

        self.edges = _int_array(edges, "edges")
        if self.edges.size == 0:
            self.edges = np.zeros((0, 2), dtype=np.int64)
        if self.edges.ndim != 2 or self.edges.shape[1] != 2:
            raise ModelError(f"edges must be an (E, 2) integer array of state pairs, got shape "
                             f"{self.edges.shape}")
        self.E = self.edges.shape[0]
        out = (self.edges < 0) | (self.edges >= self.S)
        if out.any():
            k, side = (int(x) for x in np.argwhere(out)[0])
            raise ModelError(f"edges[{k}] = {tuple(self.edges[k].tolist())} refers to state "
                             f"{int(self.edges[k, side])}, outside 0..{self.S - 1} (S = {self.S} "
                             f"rows of unary)")
        loop = self.edges[:, 0] == self.edges[:, 1]
        if loop.any():
            k = int(np.flatnonzero(loop)[0])
            raise ModelError(f"edges[{k}] = {tuple(self.edges[k].tolist())} is a self-loop; a "
                             f"Potts edge must join two different states")

        self.weights = self._weights(weights)
        self.beta = _beta(beta)
        #: (E,) pairwise strengths c_e = beta * w_e (the bonus for equal labels across e).
        self.c = self.beta * self.weights
        self._colours: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] | None = None

    def _weights(self, weights: Any) -> np.ndarray:
        """The validated (E,) float64 edge weights."""
        w = as_float64(weights, "weights")
        if self.E == 0 and w.numel() == 0:
            w = w.reshape(0)
        if tuple(w.shape) != (self.E,):
            raise ModelError(f"weights must have shape (E,) = ({self.E},) to match edges, got "
                             f"shape {tuple(w.shape)}")
        w = w.numpy()
        for bad, problem in ((~np.isfinite(w), "not finite"), (w < 0, "negative")):
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise ModelError(f"weights[{k}] (edge {k} = {tuple(self.edges[k].tolist())}) is "
                                 f"{w[k]}: {problem}; Potts weights must be finite and >= 0")
        return w

    # -- adjacency ---------------------------------------------------------------------------

    def csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indptr (S+1,), neighbour (2E,), strength (2E,)): both directions of every edge."""
        i, j = self.edges[:, 0], self.edges[:, 1]
        rows = np.concatenate([i, j])
        nbr = np.concatenate([j, i])
        strength = np.concatenate([self.c, self.c])
        order = np.argsort(rows, kind="stable")
        indptr = np.zeros(self.S + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=self.S), out=indptr[1:])
        return indptr, nbr[order], strength[order]

    def colour_classes(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Greedy colouring (states in index order, smallest free colour), computed once.

        Returns one ``(states, flat_base, neighbour, strength)`` per colour: the states of that
        colour (no two adjacent), and for each of their adjacency entries the offset
        ``local_row * A`` into a flattened (n_states, A) table, the neighbour and ``c_e``.
        """
        if self._colours is not None:
            return self._colours
        indptr, nbr, strength = self.csr()
        colour = [-1] * self.S
        nbr_list, ptr = nbr.tolist(), indptr.tolist()
        for s in range(self.S):
            used = {colour[t] for t in nbr_list[ptr[s]:ptr[s + 1]]}
            k = 0
            while k in used:
                k += 1
            colour[s] = k
        colour_arr = np.asarray(colour, dtype=np.int64)
        row = np.repeat(np.arange(self.S), np.diff(indptr))
        local = np.zeros(self.S, dtype=np.int64)
        classes = []
        for k in range(int(colour_arr.max()) + 1):
            states = np.flatnonzero(colour_arr == k)
            local[states] = np.arange(states.size)
            mask = colour_arr[row] == k
            classes.append((states, local[row[mask]] * self.A, nbr[mask], strength[mask]))
        self._colours = classes
        return classes

    # -- scores ------------------------------------------------------------------------------

    def score(self, labels: np.ndarray) -> float:
        """F(labels) in float64 (``-inf`` if some state has an impossible label)."""
        u = float(self.unary[np.arange(self.S), labels].sum())
        if self.E == 0:
            return u
        same = labels[self.edges[:, 0]] == labels[self.edges[:, 1]]
        return u + float(self.c[same].sum())

    def labels(self, x: Any, what: str) -> np.ndarray:
        """``x`` validated as an (S,) labeling in 0..A-1 (a fresh int64 numpy array)."""
        lab = _int_array(x, what)
        if lab.shape != (self.S,):
            raise ModelError(f"{what} must be an (S,) = ({self.S},) integer labeling, got shape "
                             f"{lab.shape}")
        bad = (lab < 0) | (lab >= self.A)
        if bad.any():
            s = int(np.flatnonzero(bad)[0])
            raise ModelError(f"{what}[{s}] = {int(lab[s])} (state {s}) is not a label in "
                             f"0..{self.A - 1} (A = {self.A} columns of unary)")
        return lab.copy()

    def start(self, init: Any) -> np.ndarray:
        """``init`` validated, or the per-state argmax of U when ``init`` is None."""
        if init is None:
            return self.unary.argmax(axis=1).astype(np.int64)
        return self.labels(init, "init")


def _int_array(x: Any, what: str) -> np.ndarray:
    """An int64 numpy copy of an integer array-like (empty input gives a float-free empty)."""
    if isinstance(x, Tensor):
        if x.is_floating_point() or x.is_complex() or x.dtype == torch.bool:
            raise ModelError(f"{what} must hold integers, got a tensor of dtype {x.dtype}")
        return x.detach().cpu().numpy().astype(np.int64)
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{what} could not be converted to an integer array ({exc})") from exc
    if arr.size == 0:
        return arr.astype(np.int64)
    if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
        raise ModelError(f"{what} must hold integers, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _positive_int(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or x < 1:
        raise ModelError(f"{what} must be a positive integer, got {x!r}")
    return int(x)


def _improves(new: float, old: float) -> bool:
    """``new > old`` by more than the tie tolerance (``-inf`` old: any finite new improves)."""
    return bool(beats(new, old))


def _out(labels: np.ndarray) -> Tensor:
    return torch.as_tensor(labels, dtype=torch.int64).clone()

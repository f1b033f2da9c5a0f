"""The :class:`Environment`: a finite controlled Markov process (an MDP without reward).

Conventions: ``transitions[a, s, s'] = p(s' | s, a)``, float64 ``(A, S, S)`` (built on demand
from the sparse successor table ``index (S, K), probs (A, S, K)`` that large environments use);
``coords`` ``(S, 2)`` positions; ``neighbors`` ``(E, 2)`` undirected edges ``i < j``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from pgm.checks import as_float64, as_int64, probability_table
from pgm.errors import ModelError

__all__ = ["DENSE_LIMIT_BYTES", "Environment", "grid_edges"]


def _norm_edges(neighbors: Any, n_states: int) -> torch.Tensor:
    """Validate and normalise undirected edges to a sorted, de-duplicated (E, 2) int64 tensor."""
    try:
        arr = np.asarray(
            neighbors.detach().cpu().numpy() if isinstance(neighbors, torch.Tensor) else neighbors
        )
    except (TypeError, ValueError) as exc:
        raise ModelError(
            f"neighbors could not be read as an (E, 2) array of ints ({exc})."
        ) from exc
    if arr.size == 0:
        return torch.zeros((0, 2), dtype=torch.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ModelError(
            f"neighbors must have shape (E, 2), got shape {tuple(arr.shape)}; pass one (i, j) "
            "pair of state indices per undirected edge."
        )
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.bool_)):
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)) or \
                not np.all(arr == np.round(arr)):
            raise ModelError(
                f"neighbors must hold integer state indices (finite whole numbers), got dtype "
                f"{arr.dtype}; pass ints."
            )
    bad = np.nonzero((arr < 0) | (arr >= n_states))
    if bad[0].size:
        e, k = int(bad[0][0]), int(bad[1][0])
        raise ModelError(
            f"neighbors[{e}] = {arr[e].tolist()} refers to state {int(arr[e, k])}, outside "
            f"0..{n_states - 1}; edges must join existing states."
        )
    arr = arr.astype(np.int64)
    loops = np.nonzero(arr[:, 0] == arr[:, 1])[0]
    if loops.size:
        e = int(loops[0])
        raise ModelError(
            f"neighbors[{e}] = {arr[e].tolist()} is a self-loop; an edge must join two different "
            "states, remove it."
        )
    arr = np.unique(np.sort(arr, axis=1), axis=0)
    return torch.as_tensor(arr, dtype=torch.int64)


def grid_edges(cells: Sequence[tuple[int, int]]) -> torch.Tensor:
    """4-neighbour edges (i < j) between the listed cells; state i is ``cells[i]``."""
    index = {c: i for i, c in enumerate(cells)}
    edges = []
    for i, (r, c) in enumerate(cells):
        for nb in ((r + 1, c), (r, c + 1)):
            j = index.get(nb)
            if j is not None:
                edges.append((min(i, j), max(i, j)))
    if not edges:
        return torch.zeros((0, 2), dtype=torch.int64)
    return torch.as_tensor(sorted(edges), dtype=torch.int64)


#: Largest dense (A, S, S) float64 transition table that ``Environment.transitions`` builds.
DENSE_LIMIT_BYTES = 2**30


def _check_dense(transitions: Any) -> torch.Tensor:
    """Validate a dense (A, S, S) table of p(s' | s, a)."""
    T = as_float64(transitions, "transitions")
    if T.dim() != 3:
        raise ModelError(
            f"transitions must be 3-D with shape (A, S, S) = (actions, states, next states), "
            f"got {T.dim()}-D shape {tuple(T.shape)}; for a single action use T[None]."
        )
    A, S, S2 = T.shape
    if S != S2:
        raise ModelError(
            f"transitions must have shape (A, S, S) with square last two axes, got "
            f"{tuple(T.shape)}; axis order is T[a, s, s'] = p(s' | s, a)."
        )
    if A < 1 or S < 1:
        raise ModelError(
            f"transitions has shape {tuple(T.shape)}: need at least 1 action and 1 state."
        )
    T = probability_table(
        T, "transitions", ("action", "state", "next state"),
        hint="Each row is p(. | s, a): normalise with T / T.sum(-1, keepdim=True), and check "
             "the axis order is T[a, s, s'].")
    return T


def _successor_form(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(index (S, K), probs (A, S, K)) of a dense (A, S, S) table, K = the widest support."""
    A, S, _ = T.shape
    support = (T > 0).any(0)  # (S, S)
    K = max(int(support.sum(-1).max()), 1)
    index = torch.argsort((~support).to(torch.int8), dim=-1, stable=True)[:, :K]
    return index, T.gather(2, index.expand(A, S, K))


def _check_successors(successors: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a successor table ``(index, probs)``: index (S, K) ints in 0..S-1, probs
    (A, S, K) rows sum to 1."""
    if not isinstance(successors, (tuple, list)) or len(successors) != 2:
        raise ModelError(f"successors must be an (index, probs) pair: index (S, K) successor "
                         f"states of each state and probs (A, S, K) with probs[a, s, k] = "
                         f"p(index[s, k] | s, a); got {successors!r:.80}")
    index, probs = successors
    index = as_int64(index, "successor index", axes=("state", "slot"),
                     hint="Pass a rectangular (S, K) array of successor states.")
    if index.dim() != 2 or index.numel() == 0:
        raise ModelError(f"successor index must be a non-empty (S, K) integer array, got shape "
                         f"{tuple(index.shape)}")
    S, K = index.shape
    bad = (index < 0) | (index >= S)
    if bad.any():
        s = int(bad.nonzero()[0, 0])
        raise ModelError(f"successor index row {s} refers to a state outside 0..{S - 1}: "
                         f"{index[s].tolist()}")
    probs = probability_table(probs, "successor probs", ("action", "state", "slot"),
                              hint="Each row is p(. | s, a) over the row's successor slots.")
    if probs.shape[1:] != (S, K):
        raise ModelError(f"successor probs must have shape (A, S, K) = (A, {S}, {K}), got "
                         f"{tuple(probs.shape)}")
    return index, probs


class Environment:
    """A finite controlled Markov process: states, actions and ``p(s' | s, a)``.

    Args:
        transitions: array-like of shape ``(A, S, S)`` (list, numpy array or torch tensor) with
            ``transitions[a, s, s'] = p(s' | s, a)``. Every entry must be finite and
            non-negative and every row ``transitions[a, s, :]`` must sum to one (within 1e-8).
        coords: optional ``(S, 2)`` array of finite positions for the states (e.g. ``(row, col)``).
        neighbors: optional ``(E, 2)`` array of undirected edges between states; stored
            normalised as ``i < j``, sorted and without duplicates.
        action_names: optional list of ``A`` distinct strings; default ``["a0", "a1", ...]``.
        name: optional human-readable name.

    Raises:
        ModelError: on any malformed argument; the message says which action / state / row.

    Attributes:
        transitions: float64 tensor ``(A, S, S)``.
        n_states: ``S``.  n_actions: ``A``.
        coords: float64 tensor ``(S, 2)`` or None.  neighbors: int64 tensor ``(E, 2)`` or None.
        action_names: list of ``A`` str.  name: str or None.
    """

    def __init__(
        self,
        transitions: Any = None,
        *,
        successors: tuple[Any, Any] | None = None,
        coords: Any = None,
        neighbors: Any = None,
        action_names: Sequence[str] | None = None,
        name: str | None = None,
    ) -> None:
        if (transitions is None) == (successors is None):
            raise ModelError("give either transitions (A, S, S) or successors=(index (S, K), "
                             "probs (A, S, K)), not both or neither")
        if transitions is None:
            self._succ_index, self._succ_probs = _check_successors(successors)
            self._dense: torch.Tensor | None = None
        else:
            self._dense = _check_dense(transitions)
            self._succ_index, self._succ_probs = _successor_form(self._dense)
        A, S = self.n_actions, self.n_states
        self._init_annotations(coords, neighbors, action_names, name, S, A)

    def _init_annotations(self, coords, neighbors, action_names, name, S: int, A: int) -> None:
        if coords is None:
            self._coords = None
        else:
            C = as_float64(coords, "coords")
            if C.shape != (S, 2):
                raise ModelError(
                    f"coords must have shape (S, 2) = ({S}, 2), got {tuple(C.shape)}; give one "
                    "(x, y) or (row, col) pair per state."
                )
            if not bool(torch.isfinite(C).all()):
                s = int((~torch.isfinite(C)).any(-1).nonzero()[0, 0])
                raise ModelError(f"coords[{s}] = {C[s].tolist()} is not finite; fix state {s}.")
            self._coords = C

        self._neighbors = None if neighbors is None else _norm_edges(neighbors, S)

        if action_names is None:
            names = [f"a{i}" for i in range(A)]
        else:
            if isinstance(action_names, str):
                raise ModelError(
                    "action_names must be a list of strings, got a single string; e.g. "
                    '["up", "down"].'
                )
            try:
                names = list(action_names)
            except TypeError as exc:
                raise ModelError(
                    f"action_names must be a list of {A} strings, got {action_names!r:.80}."
                ) from exc
            if len(names) != A:
                raise ModelError(
                    f"action_names has {len(names)} entries but transitions has {A} actions; "
                    "give exactly one name per action."
                )
            for i, nm in enumerate(names):
                if not isinstance(nm, str):
                    raise ModelError(f"action_names[{i}] = {nm!r} is not a str.")
            if len(set(names)) != len(names):
                dup = next(nm for nm in names if names.count(nm) > 1)
                raise ModelError(f"action_names has duplicate name {dup!r}; names must differ.")
        self._action_names = names

        if name is not None and not isinstance(name, str):
            raise ModelError(f"name must be a str or None, got {type(name).__name__}.")
        self._name = name
        self._successors: list[torch.Tensor] | None = None
        # Set by from_gymnasium so describe() can name the gymnasium source instead of the table.
        self._source: dict[str, Any] | None = None

    # -- basic properties ---------------------------------------------------------------------

    @property
    def transitions(self) -> torch.Tensor:
        """float64 tensor ``(A, S, S)``, ``transitions[a, s, s'] = p(s' | s, a)``.

        Built from the successor table on first use; refused (ModelError) above
        ``DENSE_LIMIT_BYTES``, where the successor table is the only form.
        """
        if self._dense is None:
            A, S = self.n_actions, self.n_states
            if A * S * S * 8 > DENSE_LIMIT_BYTES:
                raise ModelError(
                    f"the dense (A, S, S) = ({A}, {S}, {S}) transition table would take "
                    f"{A * S * S * 8 / 2**30:.1f} GiB; use env.successor_table() (the sparse "
                    f"form that the engine and EM use for large environments)")
            index = self._succ_index.expand(A, S, -1)
            self._dense = torch.zeros(A, S, S, dtype=torch.float64).scatter_add_(
                2, index, self._succ_probs)
        return self._dense

    def successor_table(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The sparse form: ``index`` (S, K) int64 successor states of each state (the union
        over actions) and ``probs`` (A, S, K) with ``probs[a, s, k] = p(index[s, k] | s, a)``.

        Unused slots of a row have probability 0 (and may repeat a column). Treat as read-only.
        """
        return self._succ_index, self._succ_probs

    @property
    def max_successors(self) -> int:
        """K: the largest number of successor states of any state."""
        return int(self._succ_index.shape[1])

    @property
    def n_states(self) -> int:
        """Number of states ``S``."""
        return int(self._succ_index.shape[0])

    @property
    def n_actions(self) -> int:
        """Number of actions ``A``."""
        return int(self._succ_probs.shape[0])

    @property
    def coords(self) -> torch.Tensor | None:
        """float64 tensor ``(S, 2)`` of state positions, or None."""
        return self._coords

    @property
    def neighbors(self) -> torch.Tensor | None:
        """int64 tensor ``(E, 2)`` of undirected edges ``i < j``, or None."""
        return self._neighbors

    @property
    def action_names(self) -> list[str]:
        """List of ``A`` action names."""
        return list(self._action_names)

    @property
    def name(self) -> str | None:
        """Human-readable name, or None."""
        return self._name

    # -- structure ------------------------------------------------------------------------------

    def successors(self) -> list[torch.Tensor]:
        """States reachable in one step from each state under any action.

        Returns:
            list of length ``S``; entry ``s`` is a sorted int64 tensor of the states ``s'`` with
            ``transitions[a, s, s'] > 0`` for some action ``a``.
        """
        if self._successors is None:
            reach = (self._succ_probs > 0).any(0)  # (S, K)
            self._successors = [torch.unique(self._succ_index[s][reach[s]])
                                for s in range(self.n_states)]
        return [t.clone() for t in self._successors]

    # -- serialisation --------------------------------------------------------------------------

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description; :func:`environment_from_description` inverts it.

        Plain environments give ``{"kind": "tabular", "transitions": nested (A, S, S) list,
        "coords": ..., "neighbors": ..., "action_names": [...], "name": ...}``; environments made
        by :func:`from_gymnasium` from a registered id give ``{"kind": "gymnasium", "id": ...,
        "kwargs": {...}}``.
        """
        if self._source is not None:
            return json.loads(json.dumps(self._source))
        return {
            "kind": "tabular",
            "transitions": self.transitions.tolist(),
            "coords": None if self._coords is None else self._coords.tolist(),
            "neighbors": None if self._neighbors is None else self._neighbors.tolist(),
            "action_names": list(self._action_names),
            "name": self._name,
        }

    def __repr__(self) -> str:
        nm = f"{self._name!r}, " if self._name else ""
        return f"{type(self).__name__}({nm}n_states={self.n_states}, n_actions={self.n_actions})"

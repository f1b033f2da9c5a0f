"""Environments: controlled Markov processes (an MDP without reward) that an agent moves in.

Conventions used throughout the framework:

* ``S`` states, numbered ``0 .. S-1``; ``A`` actions, numbered ``0 .. A-1``.
* ``transitions`` has shape ``(A, S, S)`` and ``transitions[a, s, s'] = p(s' | s, a)``; it is a
  float64 ``torch.Tensor`` and every row ``transitions[a, s, :]`` sums to one.
* ``coords`` (optional) has shape ``(S, 2)``: a position for each state, e.g. ``(row, col)``.
* ``neighbors`` (optional) has shape ``(E, 2)``, int64: undirected edges ``(i, j)`` with ``i < j``
  between states that are spatially adjacent (used by smoothness priors over policies).

Three ways to get one:

* :class:`Environment` from any ``(A, S, S)`` array;
* :class:`GridWorld` for a rectangular grid with walls, slip and an optional stay action;
* :func:`from_gymnasium` for a finite gymnasium environment with a transition table ``P``
  (FrozenLake, CliffWalking, Taxi).

:meth:`Environment.describe` returns a JSON-serialisable dict and
:func:`environment_from_description` rebuilds the environment from it.
"""

from __future__ import annotations

import json
import math
import numbers
import operator
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import torch

from pgm.checks import ROW_SUM_TOL, as_float64, as_int64, probability_table
from pgm.errors import ModelError

__all__ = [
    "Environment",
    "GridWorld",
    "from_gymnasium",
    "environment_from_description",
]



# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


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


def _grid_edges(cells: Sequence[tuple[int, int]]) -> torch.Tensor:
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


# --------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# GridWorld
# --------------------------------------------------------------------------------------------

_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1), (0, 0))  # up, down, left, right, stay
_MOVE_NAMES = ("up", "down", "left", "right", "stay")


#: Most cells (height * width, walls included) of a :class:`GridWorld`: building one takes
#: about 25 s and 1 GiB per million cells (the tables are made cell by cell in Python).
GRID_MAX_CELLS = 10**6


def _pos_int(x: Any, what: str) -> int:
    if isinstance(x, bool):
        raise ModelError(f"{what} must be a positive int, got {x!r}.")
    try:
        v = operator.index(x)
    except TypeError as exc:
        raise ModelError(f"{what} must be a positive int, got {x!r}.") from exc
    if v < 1:
        raise ModelError(f"{what} must be a positive int (>= 1), got {v}.")
    return int(v)


class GridWorld(Environment):
    """A rectangular grid world with walls, optional slip and an optional stay action.

    States are the free (non-wall) cells numbered in row-major order. Actions are
    ``0 up (row-1), 1 down (row+1), 2 left (col-1), 3 right (col+1)`` and, if ``stay``,
    ``4 stay``. A move into a wall or off the border leaves the agent where it is.

    With probability ``1 - slip`` the intended action executes; with probability ``slip`` one of
    the ``A - 1`` other actions (stay included, if present) executes, chosen uniformly. Outcomes
    that land on the same cell add up.

    Args:
        height: number of rows (positive int).
        width: number of columns (positive int); ``height * width`` is at most
            ``GRID_MAX_CELLS``.
        walls: iterable of ``(row, col)`` cells that are walls (not states).
        slip: probability in ``[0, 1)`` that a uniformly random other action executes.
        stay: whether to add a fifth action "stay".

    Attributes (besides :class:`Environment`'s):
        height, width: grid size.  walls: sorted tuple of ``(row, col)`` wall cells.
        slip: float.  stay: bool.
        coords: float64 ``(S, 2)`` ``(row, col)`` of each state.
        neighbors: int64 ``(E, 2)`` 4-neighbour edges between free cells.
    """

    def __init__(
        self,
        height: int,
        width: int,
        *,
        walls: Iterable[tuple[int, int]] = (),
        slip: float = 0.0,
        stay: bool = False,
    ) -> None:
        H = _pos_int(height, "height")
        W = _pos_int(width, "width")
        if H * W > GRID_MAX_CELLS:
            raise ModelError(
                f"a {H}x{W} grid has {H * W} cells, more than GRID_MAX_CELLS = "
                f"{GRID_MAX_CELLS}; use a smaller height or width (or build an Environment "
                "from a successor table)."
            )
        if not isinstance(slip, numbers.Real) or isinstance(slip, bool):
            raise ModelError(f"slip must be a real number in [0, 1), got {slip!r}.")
        slip = float(slip)
        if not (math.isfinite(slip) and 0.0 <= slip < 1.0):
            raise ModelError(
                f"slip = {slip} is outside [0, 1); it is the probability that a random other "
                "action executes instead of the intended one."
            )
        if not isinstance(stay, (bool, np.bool_)):
            raise ModelError(f"stay must be True or False, got {stay!r}.")
        stay = bool(stay)

        wall_set: set[tuple[int, int]] = set()
        if walls is None:
            walls = ()
        try:
            wall_list = list(walls)
        except TypeError as exc:
            raise ModelError(
                f"walls must be an iterable of (row, col) pairs, got {walls!r}."
            ) from exc
        for k, cell in enumerate(wall_list):
            try:
                r, c = cell
                r, c = operator.index(r), operator.index(c)
            except (TypeError, ValueError) as exc:
                raise ModelError(
                    f"walls[{k}] = {cell!r} is not a (row, col) pair of ints."
                ) from exc
            if not (0 <= r < H and 0 <= c < W):
                raise ModelError(
                    f"walls[{k}] = ({r}, {c}) is outside the {H}x{W} grid; rows are 0..{H - 1} "
                    f"and columns 0..{W - 1}."
                )
            wall_set.add((int(r), int(c)))
        cells = [(r, c) for r in range(H) for c in range(W) if (r, c) not in wall_set]
        if not cells:
            raise ModelError(
                f"every cell of the {H}x{W} grid is a wall; leave at least one cell free."
            )

        self._height, self._width = H, W
        self._walls = tuple(sorted(wall_set))
        self._slip, self._stay = slip, stay
        self._cells = cells
        self._index = {cell: i for i, cell in enumerate(cells)}

        A = 5 if stay else 4
        S = len(cells)
        # target[a, s]: the state reached from s when action a executes.
        target = np.empty((A, S), dtype=np.int64)
        for s, (r, c) in enumerate(cells):
            for a in range(A):
                dr, dc = _MOVES[a]
                target[a, s] = self._index.get((r + dr, c + dc), s)
        # weight[a, b]: probability that action b executes when a is intended.
        other = slip / (A - 1)
        weight = np.full((A, A), other)
        np.fill_diagonal(weight, 1.0 - slip)
        # successors of s: the distinct targets over executed actions (K <= A), padded with
        # the first one at probability 0
        K = max(len(set(target[:, s].tolist())) for s in range(S))
        index = np.empty((S, K), dtype=np.int64)
        probs = np.zeros((A, S, K))
        for s in range(S):
            distinct = sorted(set(target[:, s].tolist()))
            index[s] = distinct + [distinct[0]] * (K - len(distinct))
            for b in range(A):
                k = distinct.index(int(target[b, s]))
                probs[:, s, k] += weight[:, b]
        # Remove the last-ulp drift of the float sums so rows are exactly normalised.
        probs /= probs.sum(-1, keepdims=True)
        super().__init__(
            successors=(torch.as_tensor(index), torch.as_tensor(probs)),
            coords=np.asarray(cells, dtype=np.float64),
            neighbors=_grid_edges(cells),
            action_names=list(_MOVE_NAMES[:A]),
            name=f"GridWorld({H}x{W})",
        )

    @property
    def height(self) -> int:
        """Number of rows."""
        return self._height

    @property
    def width(self) -> int:
        """Number of columns."""
        return self._width

    @property
    def walls(self) -> tuple[tuple[int, int], ...]:
        """Sorted tuple of ``(row, col)`` wall cells."""
        return self._walls

    @property
    def slip(self) -> float:
        """Probability that a random other action executes."""
        return self._slip

    @property
    def stay(self) -> bool:
        """Whether there is a fifth "stay" action."""
        return self._stay

    def cell_of(self, state: int) -> tuple[int, int]:
        """``(row, col)`` of ``state``; ModelError if it is not a state index."""
        try:
            s = operator.index(state)
        except TypeError as exc:
            raise ModelError(f"state must be an int, got {state!r}.") from exc
        if not 0 <= s < self.n_states:
            raise ModelError(
                f"state {s} is outside 0..{self.n_states - 1} of this {self._height}x"
                f"{self._width} grid world."
            )
        return self._cells[s]

    def state_of(self, row: int, col: int) -> int:
        """State index of cell ``(row, col)``; ModelError for a wall or out-of-range cell."""
        try:
            r, c = operator.index(row), operator.index(col)
        except TypeError as exc:
            raise ModelError(f"row and col must be ints, got ({row!r}, {col!r}).") from exc
        if not (0 <= r < self._height and 0 <= c < self._width):
            raise ModelError(
                f"cell ({r}, {c}) is outside the {self._height}x{self._width} grid; rows are "
                f"0..{self._height - 1} and columns 0..{self._width - 1}."
            )
        s = self._index.get((r, c))
        if s is None:
            raise ModelError(f"cell ({r}, {c}) is a wall, not a state; pick a free cell.")
        return s

    def describe(self) -> dict[str, Any]:
        """``{"kind": "gridworld", "height", "width", "walls": [[r, c], ...], "slip", "stay"}``."""
        return {
            "kind": "gridworld",
            "height": self._height,
            "width": self._width,
            "walls": [list(w) for w in self._walls],
            "slip": self._slip,
            "stay": self._stay,
        }

    def __repr__(self) -> str:
        return (
            f"GridWorld({self._height}, {self._width}, walls={len(self._walls)}, "
            f"slip={self._slip}, stay={self._stay})"
        )


# --------------------------------------------------------------------------------------------
# gymnasium
# --------------------------------------------------------------------------------------------

_GYM_ACTION_NAMES = {
    "FrozenLakeEnv": ["left", "down", "right", "up"],
    "CliffWalkingEnv": ["up", "right", "down", "left"],
    "TaxiEnv": ["south", "north", "east", "west", "pickup", "dropoff"],
}


def _import_gymnasium():
    try:
        import gymnasium
    except ImportError as exc:
        raise ModelError(
            "gymnasium is not installed; it is an optional dependency: "
            "pip install gymnasium (or pip install 'policy-recognition[gym]')."
        ) from exc
    return gymnasium


def _make_gym(gymnasium, env_id: str, kwargs: dict[str, Any]):
    try:
        return gymnasium.make(env_id, **kwargs)
    except gymnasium.error.Error as exc:
        raise ModelError(
            f"gymnasium could not make {env_id!r} with kwargs {kwargs}: {exc}"
        ) from exc


def _grid_shape(u: Any, n_states: int) -> tuple[int, int] | None:
    """(rows, cols) of a grid-like gymnasium env whose states are row-major cells, else None."""
    cls = type(u).__name__
    if cls == "TaxiEnv":
        return None
    cands = []
    if cls == "FrozenLakeEnv" and getattr(u, "desc", None) is not None:
        cands.append(tuple(np.asarray(u.desc).shape))
    if getattr(u, "nrow", None) is not None and getattr(u, "ncol", None) is not None:
        cands.append((u.nrow, u.ncol))
    shape = getattr(u, "shape", None)
    if isinstance(shape, (tuple, list)):
        cands.append(tuple(shape))
    for cand in cands:
        if len(cand) == 2:
            try:
                r, c = int(cand[0]), int(cand[1])
            except (TypeError, ValueError):
                continue
            if r * c == n_states:
                return r, c
    return None


def _jsonable_kwargs(kwargs: dict[str, Any]) -> dict[str, Any] | None:
    """Spec kwargs without render_mode, converted to JSON types; None if not representable."""
    out: dict[str, Any] = {}
    for k, v in kwargs.items():
        if k == "render_mode":
            continue
        if isinstance(v, np.ndarray):
            if v.dtype.kind == "S":  # e.g. a FrozenLake desc as bytes characters
                v = [b"".join(row).decode() if v.ndim == 2 else row.decode() for row in v]
            else:
                v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        out[k] = v
    try:
        return json.loads(json.dumps(out))
    except (TypeError, ValueError):
        return None


def from_gymnasium(env: Any, **kwargs: Any) -> Environment:
    """Build an :class:`Environment` from a finite gymnasium environment's transition table.

    Args:
        env: a gymnasium environment object (wrapped or not) whose ``env.unwrapped.P`` is a dict
            ``P[s][a] = [(prob, next_state, reward, terminated), ...]`` (FrozenLake, CliffWalking,
            Taxi, ...), or a registered id string such as ``"FrozenLake-v1"``.
        **kwargs: passed to ``gymnasium.make(env, **kwargs)`` when ``env`` is an id string
            (e.g. ``map_name="8x8"``, ``is_slippery=False``); not allowed with an env object.

    Returns:
        Environment with ``transitions[a, s, s'] = sum of prob over entries of P[s][a] with
        next_state s'`` (reward and termination are dropped; terminal states keep gymnasium's
        self-loop). For FrozenLake / CliffWalking ``coords`` are ``(row, col)`` (float64, (S, 2))
        and ``neighbors`` the 4-neighbour grid edges; for Taxi both are None. ``action_names``
        are the documented ones for FrozenLake, CliffWalking and Taxi, else ``a0, a1, ...``.

    Raises:
        ModelError: gymnasium missing, env without a finite ``P`` table, a ``P[s][a]`` that is
            empty, names an out-of-range next state, or does not sum to one.
    """
    gymnasium = _import_gymnasium()
    if isinstance(env, str):
        gym_env = _make_gym(gymnasium, env, kwargs)
        try:
            return from_gymnasium(gym_env)
        finally:
            gym_env.close()
    if kwargs:
        raise ModelError(
            f"keyword arguments {sorted(kwargs)} are only used with an id string; with an env "
            "object, pass them to gymnasium.make yourself."
        )

    u = getattr(env, "unwrapped", env)
    P = getattr(u, "P", None)
    if not isinstance(P, dict) or not P:
        raise ModelError(
            f"{type(u).__name__} has no transition table env.unwrapped.P (a dict P[s][a] = "
            "[(prob, next_state, reward, terminated), ...]); only finite tabular gymnasium "
            "environments such as FrozenLake, CliffWalking and Taxi can be converted."
        )
    S = len(P)
    obs_n = getattr(getattr(u, "observation_space", None), "n", None)
    if obs_n is not None and int(obs_n) != S:
        raise ModelError(
            f"{type(u).__name__}: P has {S} states but observation_space.n = {int(obs_n)}; "
            "the transition table must cover every state."
        )
    keys = sorted(int(k) for k in P)
    if keys != list(range(S)):
        missing = sorted(set(range(S)) - set(keys))
        raise ModelError(
            f"{type(u).__name__}: P's state keys are not 0..{S - 1} (missing {missing[:5]}); "
            "states must be numbered consecutively."
        )
    act_n = getattr(getattr(u, "action_space", None), "n", None)
    A = int(act_n) if act_n is not None else max(len(P[s]) for s in P)

    T = np.zeros((A, S, S))
    for s in range(S):
        row = P[s]
        for a in range(A):
            entries = row.get(a) if isinstance(row, dict) else (row[a] if a < len(row) else None)
            if not entries:
                raise ModelError(
                    f"{type(u).__name__}: P[{s}][{a}] (state {s}, action {a}) is missing or empty, "
                    "so p(. | s, a) is undefined; every state needs an outcome for every action."
                )
            for k, entry in enumerate(entries):
                prob, nxt = float(entry[0]), int(entry[1])
                if not 0 <= nxt < S:
                    raise ModelError(
                        f"{type(u).__name__}: P[{s}][{a}][{k}] (state {s}, action {a}) goes to "
                        f"next state {nxt}, outside 0..{S - 1}."
                    )
                if not (math.isfinite(prob) and prob >= 0):
                    raise ModelError(
                        f"{type(u).__name__}: P[{s}][{a}][{k}] (state {s}, action {a}) has "
                        f"probability {prob}; probabilities must be finite and non-negative."
                    )
                T[a, s, nxt] += prob
            total = T[a, s].sum()
            if abs(total - 1.0) > ROW_SUM_TOL:
                raise ModelError(
                    f"{type(u).__name__}: P[{s}][{a}] (state {s}, action {a}) probabilities sum "
                    f"to {total:.12g}, not 1; gymnasium's table is not a distribution here, fix "
                    "the environment or renormalise its P before converting."
                )

    cls = type(u).__name__
    shape = _grid_shape(u, S)
    coords = neighbors = None
    if shape is not None:
        cells = [(r, c) for r in range(shape[0]) for c in range(shape[1])]
        coords = np.asarray(cells, dtype=np.float64)
        neighbors = _grid_edges(cells)
    names = _GYM_ACTION_NAMES.get(cls)
    if names is not None and len(names) != A:
        names = None

    spec = getattr(env, "spec", None) or getattr(u, "spec", None)
    name = spec.id if spec is not None else cls
    out = Environment(T, coords=coords, neighbors=neighbors, action_names=names, name=name)
    if spec is not None and spec.id:
        spec_kwargs = _jsonable_kwargs(dict(spec.kwargs or {}))
        if spec_kwargs is not None:
            out._source = {"kind": "gymnasium", "id": spec.id, "kwargs": spec_kwargs}
    return out


# --------------------------------------------------------------------------------------------
# describe() inverse
# --------------------------------------------------------------------------------------------


def environment_from_description(d: dict[str, Any]) -> Environment:
    """Rebuild an environment from :meth:`Environment.describe`'s dict.

    Kinds: ``"gridworld"`` -> :class:`GridWorld`; ``"tabular"`` -> :class:`Environment`;
    ``"gymnasium"`` -> :func:`from_gymnasium` of ``gymnasium.make(d["id"], **d["kwargs"])``.
    """
    if not isinstance(d, dict) or "kind" not in d:
        raise ModelError(
            f"an environment description must be a dict with a 'kind' key, got {d!r:.80}; "
            "use Environment.describe() to make one."
        )
    kind = d["kind"]

    def need(key: str) -> Any:
        if key not in d:
            raise ModelError(f"{kind!r} environment description lacks the {key!r} key.")
        return d[key]

    if kind == "gridworld":
        return GridWorld(
            need("height"),
            need("width"),
            walls=d.get("walls", ()),
            slip=d.get("slip", 0.0),
            stay=d.get("stay", False),
        )
    if kind == "tabular":
        return Environment(
            need("transitions"),
            coords=d.get("coords"),
            neighbors=d.get("neighbors"),
            action_names=d.get("action_names"),
            name=d.get("name"),
        )
    if kind == "gymnasium":
        kwargs = d.get("kwargs") or {}
        if not isinstance(kwargs, dict):
            raise ModelError(f"gymnasium description 'kwargs' must be a dict, got {kwargs!r}.")
        return from_gymnasium(need("id"), **kwargs)
    raise ModelError(
        f"unknown environment kind {kind!r}; expected 'gridworld', 'tabular' or 'gymnasium'."
    )

"""Grid worlds: free cells of a rectangle, moves up / down / left / right (and stay), slip."""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

from pgm.errors import ModelError

from .base import Environment, grid_edges

__all__ = ["GRID_MAX_CELLS", "GridWorld"]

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


def _wall_cells(walls: Any, H: int, W: int) -> set[tuple[int, int]]:
    """The set of (row, col) wall cells of an H x W grid; ModelError for a bad one."""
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
    return wall_set


def _successors(cells: list, state_of: dict, A: int,
                slip: float) -> tuple[np.ndarray, np.ndarray]:
    """(index (S, K), probs (A, S, K)) of the grid's moves: the intended action with
    probability 1 - slip, each other one with slip / (A - 1)."""
    S = len(cells)
    # target[a, s]: the state reached from s when action a executes.
    target = np.empty((A, S), dtype=np.int64)
    for s, (r, c) in enumerate(cells):
        for a in range(A):
            dr, dc = _MOVES[a]
            target[a, s] = state_of.get((r + dr, c + dc), s)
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
    return index, probs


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

        wall_set = _wall_cells(walls, H, W)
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

        index, probs = _successors(cells, self._index, 5 if stay else 4, slip)
        super().__init__(
            successors=(torch.as_tensor(index), torch.as_tensor(probs)),
            coords=np.asarray(cells, dtype=np.float64),
            neighbors=grid_edges(cells),
            action_names=list(_MOVE_NAMES[:probs.shape[0]]),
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

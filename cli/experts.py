"""Expert policies for simulated demonstrations: goal seeking on a grid
(:func:`models.planning.shortest_path_policy`), random."""

from __future__ import annotations

import torch
from torch import Tensor

from models.environments import Environment, GridWorld
from models.planning import shortest_path_policy

__all__ = ["goal_policy", "random_policy", "deterministic_moves"]

#: (row, col) displacement of each named grid action; "stay" does not move.
MOVES = {"up": (-1, 0), "down": (1, 0), "left": (0, -1), "right": (0, 1), "stay": (0, 0)}


def deterministic_moves(env: GridWorld) -> list[list[int]]:
    """``moves[s][a]``: the state reached from ``s`` when action ``a`` executes without slip.

    A move into a wall or off the border leaves the agent where it is (GridWorld's rule).
    """
    index = {(int(r), int(c)): s for s, (r, c) in enumerate(env.coords.long().tolist())}
    moves = []
    for s, (r, c) in enumerate(env.coords.long().tolist()):
        row = []
        for name in env.action_names:
            dr, dc = MOVES[name]
            row.append(index.get((r + dr, c + dc), s))
        moves.append(row)
    return moves


#: The (S,) shortest-path policy towards ``goal_cell = (row, col)`` on a GridWorld: the name
#: the command line had for :func:`models.planning.shortest_path_policy`, which computes the
#: same table (same tie-break: the first closer action in ``env.action_names`` order; at the
#: goal "stay", else the first action that bumps, else 0), as tests/cli checks on random grids.
goal_policy = shortest_path_policy


def random_policy(env: Environment, seed: int | None = 0) -> Tensor:
    """A uniformly random deterministic (S,) policy, reproducible from ``seed``."""
    gen = torch.Generator().manual_seed(0 if seed is None else int(seed))
    return torch.randint(env.n_actions, (env.n_states,), generator=gen)

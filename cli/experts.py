"""Expert policies for simulated demonstrations: goal seeking on a grid, random."""

from __future__ import annotations

from collections import deque

import torch
from torch import Tensor

from models.environments import Environment, GridWorld
from pgm.errors import ModelError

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


def goal_policy(env: GridWorld, goal_cell) -> Tensor:
    """The (S,) shortest-path policy towards ``goal_cell = (row, col)`` on a GridWorld.

    Distances come from a breadth-first search over the grid's deterministic moves (slip
    ignored). Each state takes the first action, in the order up, down, left, right, that
    moves one step closer to the goal, so ties are broken deterministically. At the goal the
    agent stays: action "stay" if the grid has it, else the first action that bumps into a wall
    or the border (and so keeps the agent in place), else action 0 ("up").

    Raises:
        ModelError: ``env`` is not a GridWorld, the goal is a wall or off the grid, or some free
            cell cannot reach the goal (walls cut it off).
    """
    if not isinstance(env, GridWorld):
        raise ModelError(f"goal policies need a GridWorld, got {type(env).__name__}; use a "
                         f"random policy or a policy file for other environments")
    try:
        row, col = goal_cell
    except (TypeError, ValueError) as exc:
        raise ModelError(f"the goal must be a (row, col) cell, got {goal_cell!r}") from exc
    goal = env.state_of(row, col)
    moves = deterministic_moves(env)
    S = env.n_states
    # BFS from the goal along reversed moves: dist[s] = fewest steps from s to the goal.
    predecessors: list[set[int]] = [set() for _ in range(S)]
    for s in range(S):
        for nxt in moves[s]:
            if nxt != s:
                predecessors[nxt].add(s)
    dist = [-1] * S
    dist[goal] = 0
    queue = deque([goal])
    while queue:
        s = queue.popleft()
        for p in sorted(predecessors[s]):
            if dist[p] < 0:
                dist[p] = dist[s] + 1
                queue.append(p)
    unreachable = [s for s in range(S) if dist[s] < 0]
    if unreachable:
        cells = [env.cell_of(s) for s in unreachable[:5]]
        raise ModelError(f"{len(unreachable)} free cell(s) cannot reach the goal {(row, col)}, "
                         f"e.g. {cells}; remove walls so every free cell is connected to it")
    names = env.action_names
    policy = torch.empty(S, dtype=torch.long)
    for s in range(S):
        if s == goal:
            if "stay" in names:
                policy[s] = names.index("stay")
            else:
                bumps = [a for a in range(len(names)) if moves[s][a] == s]
                policy[s] = bumps[0] if bumps else 0
            continue
        policy[s] = next(a for a in range(len(names)) if dist[moves[s][a]] == dist[s] - 1)
    return policy


def random_policy(env: Environment, seed: int | None = 0) -> Tensor:
    """A uniformly random deterministic (S,) policy, reproducible from ``seed``."""
    gen = torch.Generator().manual_seed(0 if seed is None else int(seed))
    return torch.randint(env.n_actions, (env.n_states,), generator=gen)

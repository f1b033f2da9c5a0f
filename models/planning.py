"""Planning in the environment: optimal action values toward a goal or a reward.

This is the intentional view of an agent (what is it trying to reach?) that the goal-directed
prior turns into beliefs about its per-state actions.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse import csr_array
from scipy.sparse.csgraph import shortest_path
from torch import Tensor

from pgm.checks import as_float64, integer, real_number
from pgm.errors import ModelError

from .environments import Environment, GridWorld

__all__ = ["goal_reward", "shortest_path_actions", "shortest_path_policy", "value_iteration"]


def goal_reward(env: Environment, goal: int, step_cost: float = 1.0) -> tuple[Tensor, Tensor]:
    """Reward (S, A) of ``-step_cost`` per move and the (S,) terminal mask of reaching ``goal``
    (a state index: a Python, numpy or 0-d tensor integer; not a bool or a float)."""
    index = integer(goal, "goal", 0, env.n_states - 1, hint="It is a state index.")
    step_cost = real_number(step_cost, "step_cost", hint="It is the cost of one move.")
    reward = torch.full((env.n_states, env.n_actions), -step_cost, dtype=torch.float64)
    terminal = torch.zeros(env.n_states, dtype=torch.bool)
    terminal[index] = True
    reward[index] = 0.0
    return reward, terminal


def value_iteration(env: Environment, reward, *, terminal=None, gamma: float = 0.95,
                    tol: float = 1e-10, max_iter: int = 10_000) -> Tensor:
    """Optimal action values ``Q*(s, a) = r(s, a) + gamma sum_s' T[a, s, s'] max_a' Q*(s', a')``.

    Args:
        env: the environment (transitions (A, S, S)).
        reward: (S, A) or (S,) (the same for every action) rewards.
        terminal: optional (S,) bool; a terminal state earns its reward and nothing after.
        gamma: discount in (0, 1].  With gamma = 1 every state must reach a terminal state.

    Returns:
        (S, A) float64 Q*.
    """
    S, A = env.n_states, env.n_actions
    reward = as_float64(reward, "reward")
    if reward.shape == (S,):
        reward = reward[:, None].expand(S, A)
    if reward.shape != (S, A) or not torch.isfinite(reward).all():
        raise ModelError(f"reward must be a finite (S, A) = ({S}, {A}) or (S,) table, got "
                         f"shape {tuple(reward.shape)}")
    gamma = real_number(gamma, "gamma", 0, 1, open_low=True,
                        hint="It is the discount of the planning problem, e.g. 0.95.")
    go_on = torch.ones(S, 1, dtype=torch.float64)
    if terminal is not None:
        go_on = (~torch.as_tensor(terminal, dtype=torch.bool)).double()[:, None]
    index, probs = env.successor_table()  # (S, K), (A, S, K)
    value = torch.zeros(S, dtype=torch.float64)
    for _ in range(max_iter):
        q = reward + gamma * go_on * torch.einsum("ask,sk->sa", probs, value[index])
        new = q.max(-1).values
        if (new - value).abs().max() <= tol * (1 + new.abs().max()):
            return q
        value = new
    raise ModelError(f"value iteration did not converge in {max_iter} sweeps (gamma = {gamma});"
                     f" with gamma = 1 every state must be able to reach a terminal state")


def _slip_free_moves(env: GridWorld) -> np.ndarray:
    """(A, S) the state each action reaches on ``env`` without slip (walls and borders stay)."""
    if not isinstance(env, GridWorld):
        raise ModelError(f"shortest paths need a GridWorld (cells and moves), got "
                         f"{type(env).__name__}")
    exact = GridWorld(env.height, env.width, walls=env.walls, stay=env.stay)
    return exact.transitions.argmax(-1).numpy()


def shortest_path_actions(env: GridWorld, goal_cell) -> Tensor:
    """(S, A) bool: ``True`` where action ``a`` moves ``s`` one step closer to ``goal_cell``.

    Distances are fewest moves on the grid without slip (walls and borders block); at the goal
    only the actions that keep the agent there are marked. ModelError if ``env`` is not a
    GridWorld, the goal is not a free cell, or a free cell cannot reach the goal.
    """
    try:
        row, col = goal_cell
    except (TypeError, ValueError) as exc:
        raise ModelError(f"the goal must be a (row, col) cell, got {goal_cell!r}") from exc
    moves = _slip_free_moves(env)  # (A, S)
    goal = env.state_of(row, col)
    A, S = moves.shape
    origin = np.tile(np.arange(S), A)
    graph = csr_array((np.ones(A * S), (moves.reshape(-1), origin)), shape=(S, S))
    dist = shortest_path(graph, indices=goal, unweighted=True)  # from the goal, edges reversed
    if np.isinf(dist).any():
        cells = [env.cell_of(int(s)) for s in np.flatnonzero(np.isinf(dist))[:5]]
        raise ModelError(f"{int(np.isinf(dist).sum())} free cell(s) cannot reach the goal "
                         f"{(row, col)}, e.g. {cells}; every free cell must be connected to it")
    closer = dist[moves.T] == dist[:, None] - 1  # (S, A)
    closer[goal] = moves[:, goal] == goal
    return torch.as_tensor(closer)


def shortest_path_policy(env: GridWorld, goal_cell) -> Tensor:
    """The (S,) policy of an agent that walks a shortest path to ``goal_cell = (row, col)``.

    Each state takes the first action (in ``env.action_names`` order: up, down, left, right,
    stay) of :func:`shortest_path_actions`; at the goal it stays ("stay", else the first action
    that bumps into a wall or the border, else action 0).
    """
    closer = shortest_path_actions(env, goal_cell)
    policy = closer.double().argmax(-1)  # the first True in each row (0 where none)
    goal = env.state_of(*goal_cell)
    if env.stay:
        policy[goal] = env.action_names.index("stay")
    return policy

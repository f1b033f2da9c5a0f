"""Planning in the environment: optimal action values toward a goal or a reward.

This is the intentional view of an agent (what is it trying to reach?) that the goal-directed
prior turns into beliefs about its per-state actions.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pgm.checks import as_float64, integer, real_number
from pgm.errors import ModelError

from .environments import Environment

__all__ = ["value_iteration", "goal_reward"]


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

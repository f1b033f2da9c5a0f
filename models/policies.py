"""Policies: what the agent does in each state.

A deterministic policy is an (S,) integer tensor of actions ``pi[s]``; a stochastic one is an
(S, A) table of probabilities ``pi[s, a] = p(a | s)``. Internally both become the (S, A) table
(a deterministic policy is one-hot), so every model and estimator handles the two alike.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pgm.checks import probability_table
from pgm.errors import ModelError

__all__ = ["action_probabilities", "is_deterministic", "policy_transitions",
           "policy_successor_probs"]


def is_deterministic(policy) -> bool:
    """True for an (S,) integer action assignment, False for an (S, A) probability table."""
    policy = torch.as_tensor(policy)
    return policy.dim() == 1 and not policy.is_floating_point()


def action_probabilities(policy, n_states: int, n_actions: int) -> Tensor:
    """The (S, A) float64 table ``p(a | s)`` of a deterministic (S,) or stochastic (S, A) policy.

    Raises ModelError naming the state for out-of-range actions or rows that are not
    distributions.
    """
    policy = torch.as_tensor(policy)
    if policy.dim() == 1:
        if policy.is_floating_point():
            if not torch.isfinite(policy).all() or (policy != policy.round()).any():
                raise ModelError("a deterministic policy must be an (S,) integer tensor of "
                                 "actions; got non-integer values")
            policy = policy.long()
        if policy.shape != (n_states,):
            raise ModelError(f"a deterministic policy needs one action per state: shape "
                             f"({n_states},), got {tuple(policy.shape)}")
        bad = (policy < 0) | (policy >= n_actions)
        if bad.any():
            s = int(bad.nonzero()[0, 0])
            raise ModelError(f"policy[{s}] = {int(policy[s])} is not an action (0.."
                             f"{n_actions - 1}) at state {s}")
        return torch.nn.functional.one_hot(policy.long(), n_actions).to(torch.float64)
    if policy.dim() == 2:
        if policy.shape != (n_states, n_actions):
            raise ModelError(f"a stochastic policy must have shape (S, A) = ({n_states}, "
                             f"{n_actions}), got {tuple(policy.shape)}")
        probs = probability_table(policy, "policy", ("state", "action"),
                                  hint="Each row is p(a | s): normalise it.")
        return probs
    raise ModelError(f"a policy is an (S,) int tensor or an (S, A) table, got shape "
                     f"{tuple(policy.shape)}")


def policy_transitions(transitions: Tensor, action_probs: Tensor) -> Tensor:
    """The state chain under a policy: ``P[s, s'] = sum_a pi[s, a] T[a, s, s']`` (S, S)."""
    return torch.einsum("sa,asj->sj", action_probs, transitions)


def policy_successor_probs(successor_probs: Tensor, action_probs: Tensor) -> Tensor:
    """The same chain on the successor table: ``P[s, k] = sum_a pi[s, a] probs[a, s, k]`` (S, K)."""
    return torch.einsum("sa,ask->sk", action_probs, successor_probs)

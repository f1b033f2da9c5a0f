"""Policies: what the agent does in each state.

A deterministic policy is an (S,) integer tensor of actions ``pi[s]``; a stochastic one is an
(S, A) table of probabilities ``pi[s, a] = p(a | s)``. Internally both become the (S, A) table
(a deterministic policy is one-hot), so every model and estimator handles the two alike.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from pgm.checks import probability_table
from pgm.errors import ModelError

__all__ = ["action_probabilities", "as_policy", "is_deterministic", "policy_transitions",
           "policy_successor_probs"]


_EXPECTED = "pass an (S,) integer array of actions or an (S, A) table of probabilities p(a | s)"

#: What a numpy dtype kind that is not a real number holds, for messages.
_NOT_REAL = {"O": "Python objects (None, mixed types or integers beyond int64)",
             "U": "strings", "S": "bytes", "c": "complex numbers"}


def as_policy(policy) -> Tensor:
    """``policy`` as a CPU tensor of bools, int64 or floats.

    Raises ModelError saying what the policy holds for None, strings, ragged nested lists,
    complex numbers and integers beyond int64.
    """
    if policy is None:
        raise ModelError(f"policy is None; {_EXPECTED}")
    if isinstance(policy, Tensor):
        if policy.is_complex():
            raise ModelError(f"policy has complex dtype {policy.dtype}; {_EXPECTED}")
        policy = policy.detach().cpu()
        policy = (policy.float() if policy.dtype == torch.bfloat16 else policy).numpy()
    try:
        arr = np.asarray(policy)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ModelError(f"policy is not a rectangular array ({exc}); {_EXPECTED}") from exc
    if arr.dtype.kind not in "biuf":
        raise ModelError(f"policy holds {_NOT_REAL.get(arr.dtype.kind, 'non-numbers')} "
                         f"(dtype {arr.dtype}); {_EXPECTED}")
    if arr.dtype.kind == "u":  # torch cannot compare uint16..uint64 tensors
        if arr.size and arr.max() > np.iinfo(np.int64).max:
            raise ModelError(f"policy holds {arr.max()}, beyond int64; {_EXPECTED}")
        arr = arr.astype(np.int64)
    return torch.as_tensor(arr)


def is_deterministic(policy) -> bool:
    """True for an (S,) integer action assignment, False for an (S, A) probability table."""
    policy = as_policy(policy)
    return policy.dim() == 1 and not policy.is_floating_point()


def action_probabilities(policy, n_states: int, n_actions: int) -> Tensor:
    """The (S, A) float64 table ``p(a | s)`` of a deterministic (S,) or stochastic (S, A) policy.

    Raises ModelError naming the state for out-of-range actions or rows that are not
    distributions, and saying what the policy holds if it is not an array of real numbers.
    """
    policy = as_policy(policy)
    if policy.dim() == 1:
        if policy.is_floating_point() and (not torch.isfinite(policy).all()
                                           or (policy != policy.round()).any()):
            raise ModelError("a deterministic policy must be an (S,) integer tensor of "
                             "actions; got non-integer values")
        if policy.shape != (n_states,):
            raise ModelError(f"a deterministic policy needs one action per state: shape "
                             f"({n_states},), got {tuple(policy.shape)}")
        bad = (policy < 0) | (policy >= n_actions)  # before .long(): huge floats would wrap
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

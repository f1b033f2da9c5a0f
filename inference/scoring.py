"""Exact log-likelihoods of many candidate policies at once (the model's batched score)."""

from __future__ import annotations

from torch import Tensor

from models.demonstrations import Demonstrations
from models.protocol import PolicyModel

__all__ = ["policy_log_likelihoods"]


def policy_log_likelihoods(model: PolicyModel, demos: Demonstrations, policies) -> Tensor:
    """(N,) ``sum_b log p(y_b | pi_n)`` for N candidate tables (``model.score`` summed over
    trajectories); -inf for a table under which some trajectory is impossible."""
    return model.score(demos, policies).sum(-1)

"""Priors over deterministic policies ``pi`` (S,) and the M-steps they imply.

A prior is a small class with two methods:

* ``log_prob(policy, n_actions) -> float``: ``log p(pi)``;
* ``m_step(Q, current) -> (S,) policy``: ``argmax_pi sum_s Q[s, pi[s]] + log p(pi)`` (or any
  policy that does not lower that objective below ``current``'s), given the expected
  complete-data log-likelihood table ``Q`` (S, A) from the E-step.

With a prior, EM is generalised EM: the log posterior ``log p(y | pi) + log p(pi)`` never
decreases. A factorised prior decouples the M-step per state.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import torch
from torch import Tensor

from pgm.checks import as_float64, probability_table
from pgm.errors import ModelError

__all__ = ["Prior", "Factorised", "Uniform", "Categorical", "argmax_keep"]


def argmax_keep(scores: Tensor, current: Tensor | None, rtol: float = 1e-9) -> Tensor:
    """Per-row argmax of (S, A) ``scores`` with deterministic tie-breaking.

    Scores within ``rtol * (1 + |max|)`` of a row's maximum count as ties (so round-off cannot
    pick the winner); among ties ``current[s]`` is kept, else the lowest action wins. Keeping
    the incumbent makes EM stop instead of cycling between equal policies.
    """
    top = scores.max(-1, keepdim=True).values
    slack = rtol * (1 + top.abs())
    tied = (scores >= top - torch.where(torch.isfinite(slack), slack, 0.0)) | (scores == top)
    best = tied.double().argmax(-1)  # first tied action
    if current is None:
        return best
    keep = tied.gather(-1, current[:, None]).squeeze(-1)
    return torch.where(keep, current, best)


class Prior(ABC):
    """Base class of priors over deterministic policies."""

    @abstractmethod
    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        """log p(pi) of an (S,) int policy."""

    @abstractmethod
    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        """argmax_pi sum_s Q[s, pi[s]] + log p(pi) (S,), not worse than ``current``."""

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        """(N,) log p(pi) of (N, S) policies (override for speed)."""
        return torch.tensor([self.log_prob(p, n_actions) for p in policies], dtype=torch.float64)


class Factorised(Prior):
    """``p(pi) = prod_s p_s(pi[s])``: the M-step is a per-state argmax of ``Q + log p_s``."""

    @abstractmethod
    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        """(S, A) table of ``log p_s(a)``."""

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        table = self.log_table(policies.shape[-1], n_actions)  # (S, A)
        return table.gather(-1, policies.T).sum(0)

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        return argmax_keep(Q + self.log_table(*Q.shape), current)


class Uniform(Factorised):
    """Every policy equally likely, ``p(pi) = A^-S``: MAP = maximum likelihood."""

    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        return torch.full((n_states, n_actions), -math.log(n_actions), dtype=torch.float64)


class Categorical(Factorised):
    """Independent per-state action preferences ``p(pi[s] = a) = probs[s, a]``.

    Args:
        probs: (A,) shared by all states, or (S, A) per state; rows must sum to one.
    """

    def __init__(self, probs):
        probs = as_float64(probs, "Categorical prior probs")
        axes = ("action",) if probs.dim() == 1 else ("state", "action")
        probs = probability_table(probs, "Categorical prior probs", axes)
        self.probs = probs

    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        if self.probs.shape[-1] != n_actions or (self.probs.dim() == 2
                                                 and self.probs.shape[0] != n_states):
            raise ModelError(f"Categorical prior has shape {tuple(self.probs.shape)}; the model "
                             f"has S = {n_states} states and A = {n_actions} actions")
        return self.probs.log().expand(n_states, n_actions)

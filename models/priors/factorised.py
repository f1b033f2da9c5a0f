"""Factorised priors ``p(pi) = prod_s p_s(pi_s)``: a per-state argmax M-step."""

from __future__ import annotations

import math
from abc import abstractmethod

import torch
from torch import Tensor

from pgm.checks import as_float64, probability_table
from pgm.errors import ModelError

from ..registry import register
from .base import Prior, argmax_keep

__all__ = ["Factorised", "Uniform", "Categorical"]


def _field(description: dict, key: str):
    """``description[key]``, or a ModelError naming the prior and the missing key."""
    if key not in description:
        raise ModelError(f"the {description.get('kind')!r} prior description lacks {key!r}")
    return description[key]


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


@register("prior", "uniform")
class Uniform(Factorised):
    """Every policy equally likely, ``p(pi) = A^-S``: MAP = maximum likelihood."""

    def describe(self) -> dict:
        return {"kind": "uniform"}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Uniform:
        return cls()

    def __repr__(self) -> str:
        return "Uniform()"

    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        return torch.full((n_states, n_actions), -math.log(n_actions), dtype=torch.float64)


@register("prior", "categorical")
class Categorical(Factorised):
    """Independent per-state action preferences ``p(pi[s] = a) = probs[s, a]``.

    Args:
        probs: (A,) shared by all states, or (S, A) per state; rows must sum to one.
    """

    def __init__(self, probs):
        probs = as_float64(probs, "Categorical prior probs")
        axes = ("action",) if probs.dim() == 1 else ("state", "action")
        probs = probability_table(probs, "Categorical prior probs", axes)
        # rows checked to sum to one within a tolerance (float32 input passes); renormalised so
        # that log p(pi) is normalised to round-off (DESIGN convention 8)
        self.probs = probs / probs.sum(-1, keepdim=True)

    def describe(self) -> dict:
        return {"kind": "categorical", "probs": self.probs.tolist()}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Categorical:
        return cls(_field(description, "probs"))

    def __repr__(self) -> str:
        return f"Categorical(probs of shape {tuple(self.probs.shape)})"

    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        if self.probs.shape[-1] != n_actions or (self.probs.dim() == 2
                                                 and self.probs.shape[0] != n_states):
            raise ModelError(f"Categorical prior has shape {tuple(self.probs.shape)}; the model "
                             f"has S = {n_states} states and A = {n_actions} actions")
        return self.probs.log().expand(n_states, n_actions)

"""A prior over K policies: one prior applied to each of them independently.

Models with several policies (a mixture of experts, a switching policy) have a (K, S) table.
``p(pi_1, ..., pi_K) = prod_k p(pi_k)`` with one prior for every policy; its latent state is
the list of the K latent states, its M-step is the prior's M-step on each ``Q[k]``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pgm.errors import ModelError

from ..registry import build, register
from .base import Prior

__all__ = ["Independent", "for_table"]


@register("prior", "independent")
class Independent(Prior):
    """``prior`` on each of ``n_policies`` policies: tables (K, S) (or (K, S, A) stochastic)."""

    def __init__(self, prior: Prior, n_policies: int):
        if not isinstance(prior, Prior):
            raise ModelError(f"Independent needs a models.priors.Prior, got "
                             f"{type(prior).__name__}")
        self.prior, self.n_policies = prior, int(n_policies)
        self.stochastic = getattr(prior, "stochastic", False)

    def __repr__(self) -> str:
        return f"Independent({self.prior!r}, n_policies={self.n_policies})"

    def describe(self) -> dict:
        return {"kind": "independent", "n_policies": self.n_policies,
                "prior": self.prior.describe()}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Independent:
        return cls(build("prior", description.get("prior"), env=env),
                   description.get("n_policies"))

    def state_to_json(self, state):
        return None if state is None else [self.prior.state_to_json(z) for z in state]

    def state_from_json(self, data, n_states: int, n_actions: int):
        if data is None:
            return None
        if not isinstance(data, list) or len(data) != self.n_policies:
            raise ModelError(f"the latent state of {self.n_policies} policies is a list of "
                             f"{self.n_policies}, got {data!r:.60}")
        return [self.prior.state_from_json(z, n_states, n_actions) for z in data]

    def _split(self, table: Tensor) -> Tensor:
        table = torch.as_tensor(table)
        if table.shape[0] != self.n_policies:
            raise ModelError(f"the prior is over {self.n_policies} policies, got a table of "
                             f"shape {tuple(table.shape)}")
        return table

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return sum(self.prior.log_prob(p, n_actions) for p in self._split(policy))

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        N, K = policies.shape[:2]
        flat = self.prior.log_prob_many(policies.reshape(N * K, *policies.shape[2:]), n_actions)
        return flat.reshape(N, K).sum(-1)

    def vectorised(self, n_states: int) -> bool:
        return self.prior.vectorised(n_states)

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        current = [None] * self.n_policies if current is None else self._split(current)
        return torch.stack([self.prior.m_step(q, c) for q, c in zip(self._split(Q), current,
                                                                       strict=True)])

    def start(self, policy: Tensor, n_actions: int):
        return [self.prior.start(p, n_actions) for p in self._split(policy)]

    def log_joint(self, policy: Tensor, state, n_actions: int) -> float:
        state = [None] * self.n_policies if state is None else state
        return sum(self.prior.log_joint(p, z, n_actions)
                   for p, z in zip(self._split(policy), state, strict=True))

    def m_step_joint(self, Q: Tensor, current: Tensor | None = None, state=None):
        K = self.n_policies
        current = [None] * K if current is None else self._split(current)
        state = [None] * K if state is None else state
        results = [self.prior.m_step_joint(q, c, z)
                   for q, c, z in zip(self._split(Q), current, state, strict=True)]
        policies = torch.stack([p for p, _ in results])
        states = [z for _, z in results]
        return policies, (None if all(z is None for z in states) else states)


def for_table(prior: Prior, policy_shape: tuple[int, ...]) -> Prior:
    """The prior over tables of ``policy_shape``: ``prior`` itself for (S,), else
    :class:`Independent` over the K policies of a (K, S) table."""
    return prior if len(policy_shape) == 1 else Independent(prior, policy_shape[0])

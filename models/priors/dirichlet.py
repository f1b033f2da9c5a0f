"""The Dirichlet prior over stochastic policies ``pi[s, :] ~ Dirichlet(alpha[s, :])``.

A prior over (S, A) probability tables, independent per state, with normalised log density

    log p(pi) = sum_s [ lgamma(sum_a alpha[s, a]) - sum_a lgamma(alpha[s, a])
                        + sum_a (alpha[s, a] - 1) log pi[s, a] ].

Concentrations (DESIGN convention 10): ``alpha = 1`` is uniform on each simplex, so MAP-EM
with ``Dirichlet(1)`` is stochastic maximum likelihood; larger values pull each row towards
``alpha / sum(alpha)``. Its M-step takes the E-step's expected action counts ``C[s, a]``
(conjugacy): ``pi[s] ∝ C[s] + alpha[s] - 1``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from pgm.checks import as_float64
from pgm.errors import ModelError

from ..registry import register
from .base import Prior

__all__ = ["Dirichlet"]


@register("prior", "dirichlet")
class Dirichlet(Prior):
    """Independent Dirichlet rows over a stochastic policy (module docstring).

    Args:
        alpha: concentration: a positive number, an (A,) vector shared by every state or an
            (S, A) table, finite and > 0.
    """

    #: A prior over (S, A) probability tables: its M-step takes expected action counts.
    stochastic = True

    def __init__(self, alpha=1.0):
        alpha = as_float64(alpha, "Dirichlet concentration alpha")
        if alpha.dim() > 2:
            raise ModelError(f"Dirichlet alpha must be a number, an (A,) vector or an (S, A) "
                             f"table, got shape {tuple(alpha.shape)}")
        bad = ~(torch.isfinite(alpha) & (alpha > 0))
        if bad.any():
            where = tuple(int(i) for i in bad.nonzero()[0]) if alpha.dim() else ()
            raise ModelError(f"Dirichlet alpha must be finite and > 0; alpha{list(where)} = "
                             f"{float(alpha[where] if where else alpha)}")
        self.alpha = alpha

    def __repr__(self) -> str:
        shown = float(self.alpha) if self.alpha.dim() == 0 else tuple(self.alpha.shape)
        return f"Dirichlet(alpha={shown})"

    def describe(self) -> dict:
        return {"kind": "dirichlet", "alpha": self.alpha.tolist()}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Dirichlet:
        return cls(description.get("alpha", 1.0))

    def concentration(self, n_states: int, n_actions: int) -> Tensor:
        """(S, A) concentrations ``alpha[s, a]``."""
        a = self.alpha
        if (a.dim() >= 1 and a.shape[-1] != n_actions) or (a.dim() == 2 and a.shape[0] != n_states):
            raise ModelError(f"Dirichlet alpha has shape {tuple(a.shape)}; the model has "
                             f"S = {n_states} states and A = {n_actions} actions")
        return a.expand(n_states, n_actions)

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        """(N,) normalised ``log p(pi)`` of (N, S, A) probability tables."""
        policies = torch.as_tensor(policies, dtype=torch.float64)
        if policies.dim() != 3:
            raise ModelError(f"the Dirichlet prior scores (N, S, A) probability tables, got "
                             f"shape {tuple(policies.shape)}")
        alpha = self.concentration(policies.shape[1], n_actions)
        norm = (torch.lgamma(alpha.sum(-1)) - torch.lgamma(alpha).sum(-1)).sum()
        return norm + torch.xlogy(alpha - 1, policies).sum((-1, -2))

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        """The MAP table given the expected action counts ``Q = C`` (S, A):
        ``pi[s] ∝ C[s] + alpha[s] - 1``; a row without counts and with every ``alpha = 1``
        (a flat posterior) keeps ``current``'s row (uniform if None).

        Raises ModelError where ``C[s, a] + alpha[s, a] < 1`` (the posterior density is then
        unbounded at the face ``pi[s, a] = 0``, so the MAP does not exist); sample the
        posterior instead (``inference.sample_posterior``).
        """
        counts = torch.as_tensor(Q, dtype=torch.float64)
        S, A = counts.shape
        m = counts + (self.concentration(S, A) - 1)  # not (C + alpha) - 1: C ~ 1e-20 survives
        bad = m < -1e-12
        if bad.any():
            s, a = (int(i) for i in bad.nonzero()[0])
            raise ModelError(f"state {s}, action {a}: expected count {float(counts[s, a]):.3g} "
                             f"+ alpha {float(self.concentration(S, A)[s, a]):.3g} < 1, so the "
                             f"posterior density is unbounded at pi[{s}, {a}] = 0 and has no "
                             f"MAP; use alpha >= 1 or inference.sample_posterior")
        m = m.clamp(min=0)
        total = m.sum(-1, keepdim=True)
        keep = torch.full((S, A), 1.0 / A, dtype=torch.float64) if current is None else \
            torch.as_tensor(current, dtype=torch.float64)
        return torch.where(total > 1e-200, m / total.clamp(min=1e-300), keep)

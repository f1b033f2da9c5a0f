"""The prior interface: ``log p(pi)`` and the M-step it implies."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor

from pgm.errors import ModelError

__all__ = ["MAX_LOG_PROB", "Prior", "argmax_keep", "check_log_prob_bound"]

#: The largest ``|log p(pi)|`` a prior may assign: priors reject parameters (a huge ``beta``)
#: that could take it further, where float64 sums of log-probabilities overflow to inf.
MAX_LOG_PROB = 1e300


def check_log_prob_bound(bound: float, what: str, fix: str) -> None:
    """ModelError unless ``bound``, a bound on ``|log p(pi)|`` computed as ``what`` from a
    prior's parameters, is at most :data:`MAX_LOG_PROB` (a NaN bound, e.g. ``0 * inf``, fails).
    ``fix`` says how to fix it."""
    if not bound <= MAX_LOG_PROB:
        raise ModelError(f"{what} = {bound:g} exceeds {MAX_LOG_PROB:g}, beyond which log p(pi) "
                         f"overflows float64; {fix}")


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

    # Priors with latent variables z (regions, shared controllers) override the three methods
    # below; EM then maximises log p(y | pi) + log p(pi, z) jointly over (pi, z) and carries z
    # between iterations. Stateless priors keep these defaults (z = None).

    def start(self, policy: Tensor, n_actions: int):
        """The latent state that best explains ``policy`` (None for stateless priors)."""
        return None

    def log_joint(self, policy: Tensor, state, n_actions: int) -> float:
        """log p(pi, z); equals :meth:`log_prob` for stateless priors."""
        return self.log_prob(policy, n_actions)

    def m_step_joint(self, Q: Tensor, current: Tensor | None = None, state=None):
        """(pi, z) maximising ``sum_s Q[s, pi_s] + log p(pi, z)``, not worse than the current."""
        return self.m_step(Q, current), None

"""The prior interface: ``log p(pi)`` and the M-step it implies."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor

from pgm.checks import TIE_RTOL
from pgm.errors import ModelError

__all__ = ["MAX_LOG_PROB", "TIE_RTOL", "Prior", "argmax_keep", "check_log_prob_bound", "ties"]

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




def ties(scores: Tensor, rtol: float = TIE_RTOL) -> Tensor:
    """(..., A) bool: the entries of each row of ``scores`` tied with the row's maximum, i.e.
    within ``rtol * (1 + |max|)`` of it (so that round-off cannot pick a winner)."""
    top = scores.max(-1, keepdim=True).values
    slack = rtol * (1 + top.abs())
    return (scores >= top - torch.where(torch.isfinite(slack), slack, 0.0)) | (scores == top)


def argmax_keep(scores: Tensor, current: Tensor | None, rtol: float = TIE_RTOL) -> Tensor:
    """Per-row argmax of (S, A) ``scores`` with deterministic tie-breaking.

    Among the entries :func:`ties` counts as tied with the maximum, ``current[s]`` is kept,
    else the lowest action wins. Keeping the incumbent makes EM stop instead of cycling
    between equal policies.
    """
    tied = ties(scores, rtol)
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

    def vectorised(self, n_states: int) -> bool:
        """Whether :meth:`log_prob_many` scores many policies of ``n_states`` states at array
        speed (so that exhaustive search may call it on every policy of a tiny problem)."""
        return type(self).log_prob_many is not Prior.log_prob_many

    # -- descriptions (files): every registered prior implements describe / from_description

    def describe(self) -> dict:
        """A JSON-able ``{"kind": ..., hyperparameters}`` that :func:`models.registry.build`
        (category ``"prior"``) turns back into the prior."""
        raise ModelError(f"{type(self).__name__} cannot describe itself; implement describe() "
                         f"and from_description() and register it with "
                         f"models.registry.register('prior', name) to save it in files")

    def state_to_json(self, state):
        """The latent ``state`` as JSON data (None for stateless priors)."""
        if state is not None:
            raise ModelError(f"{type(self).__name__} has no JSON form for its latent state")
        return None

    def state_from_json(self, data, n_states: int, n_actions: int):
        """The latent state from :meth:`state_to_json`'s data, checked against the sizes."""
        if data is not None:
            raise ModelError(f"{type(self).__name__} is stateless, but the file holds a "
                             f"latent state {data!r:.60}")
        return None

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

"""The normalised prior densities the evidence integrates against (DESIGN convention 8).

Most priors' ``log_prob_many`` is already the normalised ``log p(pi)``; the regions priors'
``log_prob`` is the profile ``max_{z, c} log p(pi, z, c)`` (what MAP-EM maximises), so the
evidence uses their generative marginal ``log_marginal_many`` instead. :class:`Normalised`
wraps a prior so that the samplers' conditionals use the same density.
"""

from __future__ import annotations

import torch
from torch import Tensor

from models.priors import Dirichlet, Independent, Prior, for_table
from pgm.errors import ModelError

__all__ = ["Normalised", "family", "log_prior_many", "normaliser_status", "table_prior"]


def _inner(prior: Prior) -> tuple[Prior, int | None]:
    return (prior.prior, prior.n_policies) if isinstance(prior, Independent) else (prior, None)


def family(model, prior: Prior) -> str:
    """``"deterministic"`` or ``"dirichlet"``; ModelError naming model and prior otherwise."""
    inner, _ = _inner(prior)
    if getattr(inner, "clustered", False):
        raise ModelError(f"log_evidence does not integrate clustered-controller priors "
                         f"({prior!r} on {type(model).__name__}): their tables have tied rows, "
                         f"so p(pi) has no density on (S, A) tables; compare them by "
                         f"inference.sample_posterior's log-likelihoods instead")
    if isinstance(inner, Dirichlet):
        if len(model.policy_shape) != 1:
            raise ModelError(f"log_evidence integrates a Dirichlet prior for models of one "
                             f"policy table (S, A); {type(model).__name__} has tables of shape "
                             f"{model.policy_shape}")
        return "dirichlet"
    if getattr(inner, "stochastic", False):
        raise ModelError(f"log_evidence supports deterministic-policy priors and Dirichlet; "
                         f"got {prior!r}")
    return "deterministic"


def log_prior_many(prior: Prior, policies: Tensor, n_actions: int) -> Tensor:
    """(N,) normalised ``log p(pi)`` of (N, *shape) deterministic tables under ``prior``
    (over whole tables, as :func:`models.priors.for_table` gives)."""
    inner, K = _inner(prior)
    score = getattr(inner, "log_marginal_many", inner.log_prob_many)
    if K is None:
        return score(policies, n_actions)
    N = policies.shape[0]
    return score(policies.reshape(N * K, *policies.shape[2:]), n_actions).reshape(N, K).sum(-1)


def normaliser_status(prior: Prior, n_states: int, n_actions: int) -> tuple[bool, float]:
    """(whether a normaliser inside the prior's density is estimated, its standard error,
    multiplied by the number of policies it enters)."""
    inner, K = _inner(prior)
    get = getattr(inner, "normaliser", None)
    if get is None:
        return False, 0.0
    norm = get(n_states, n_actions)
    return bool(norm.estimated), float(norm.stderr) * (K or 1)


class Normalised(Prior):
    """``prior`` with :func:`log_prior_many` as its ``log_prob_many`` (for the samplers'
    conditionals; the M-step is the wrapped prior's)."""

    def __init__(self, prior: Prior):
        self.prior = prior

    def __repr__(self) -> str:
        return f"Normalised({self.prior!r})"

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        return log_prior_many(self.prior, torch.as_tensor(policies), n_actions)

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        return self.prior.m_step(Q, current)


def table_prior(model, prior: Prior | None) -> Prior:
    """The prior over whole tables of ``model`` (None: Uniform)."""
    from models.priors import Uniform
    return for_table(prior if prior is not None else Uniform(), model.policy_shape)

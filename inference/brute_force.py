"""Exact posterior over every deterministic policy of a tiny problem (the oracle).

``p(pi | y) = p(pi) p(y | pi) / p(y)`` over all ``A^S`` policies, each likelihood from the fast
engine, evaluated in batches (one engine call scores many policies at once).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
from torch import Tensor

from models.demonstrations import Demonstrations
from models.priors import Prior, Uniform
from models.recognition import PolicyRecognition
from pgm.errors import ModelError

from .scoring import policy_log_likelihoods

__all__ = ["BruteForceResult", "brute_force"]


@dataclass(frozen=True)
class BruteForceResult:
    """Every policy with its score.

    Attributes:
        policies: (N, S) int64, all ``N = A^S`` policies in lexicographic order.
        log_likelihood: (N,) log p(y | pi), summed over trajectories (-inf if impossible).
        log_prior: (N,) log p(pi), normalised over all N policies by enumeration.
        log_posterior: (N,) log p(pi | y), normalised.
        log_evidence: log sum_pi p(pi) p(y | pi).
        map_policy: (S,) the policy of highest posterior (first in order on ties).
        action_marginals: (S, A) p(pi[s] = a | y).
    """

    policies: Tensor
    log_likelihood: Tensor
    log_prior: Tensor
    log_posterior: Tensor
    log_evidence: float
    map_policy: Tensor
    action_marginals: Tensor


def brute_force(model: PolicyRecognition, demos: Demonstrations, prior: Prior | None = None,
                *, max_policies: int = 200_000, batch: int = 512) -> BruteForceResult:
    """Score all ``A^S`` deterministic policies exactly.

    Raises ModelError if ``A^S`` exceeds ``max_policies`` or no policy explains the data.
    """
    prior = prior or Uniform()
    model.check(demos)
    S, A = model.n_states, model.n_actions
    if A**S > max_policies:
        raise ModelError(f"brute force needs A^S = {A}^{S} = {A**S} policies, more than "
                         f"max_policies = {max_policies}; use inference.em for this problem")
    policies = torch.tensor(list(itertools.product(range(A), repeat=S)), dtype=torch.long)
    log_lik = policy_log_likelihoods(model, demos, policies, batch=batch)
    log_prior = prior.log_prob_many(policies, A)
    log_prior = log_prior - torch.logsumexp(log_prior, 0)  # exact normaliser (e.g. Potts' log Z)
    joint = log_lik + log_prior
    log_evidence = torch.logsumexp(joint, 0)
    if not torch.isfinite(log_evidence):
        raise ModelError("no deterministic policy gives the demonstrations non-zero probability")
    log_post = joint - log_evidence
    post = log_post.exp()
    marginals = torch.stack([torch.zeros(A, dtype=torch.float64).index_add_(0, policies[:, s], post)
                             for s in range(S)])
    return BruteForceResult(policies=policies, log_likelihood=log_lik, log_prior=log_prior,
                            log_posterior=log_post, log_evidence=float(log_evidence),
                            map_policy=policies[int(joint.argmax())], action_marginals=marginals)

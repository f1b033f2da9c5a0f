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
from models.priors import Prior, Uniform, for_table
from models.protocol import PolicyModel
from pgm.checks import integer
from pgm.errors import ModelError

__all__ = ["BruteForceResult", "brute_force"]


@dataclass(frozen=True)
class BruteForceResult:
    """Every policy with its score.

    Attributes:
        policies: (N, *policy_shape) int64, all ``N = A^size`` tables in lexicographic order.
        log_likelihood: (N,) log p(y | pi), summed over trajectories (-inf if impossible).
        log_prior: (N,) log p(pi), normalised over all N policies by enumeration.
        log_posterior: (N,) log p(pi | y), normalised.
        log_evidence: log sum_pi p(pi) p(y | pi).
        map_policy: (*policy_shape,) the table of highest posterior (first in order on ties).
        action_marginals: (*policy_shape, A) p(pi[s] = a | y).
    """

    policies: Tensor
    log_likelihood: Tensor
    log_prior: Tensor
    log_posterior: Tensor
    log_evidence: float
    map_policy: Tensor
    action_marginals: Tensor


def brute_force(model: PolicyModel, demos: Demonstrations, prior: Prior | None = None,
                *, max_policies: int = 200_000, batch: int = 512) -> BruteForceResult:
    """Score all ``A ** size`` deterministic tables of ``model.policy_shape`` exactly.

    ``(S,)`` for the Figure 3.1 model (``A^S`` policies), ``(K, S)`` for a model of K policies.
    ``batch`` tables are scored per call of ``model.score``.

    Raises ModelError if there are more than ``max_policies`` tables or no table explains the
    data.
    """
    if not isinstance(model, PolicyModel):
        raise ModelError(f"model must implement models.PolicyModel, got {type(model).__name__}")
    if prior is not None and not isinstance(prior, Prior):
        raise ModelError(f"prior must be a models.priors.Prior or None, got {prior!r:.60}")
    max_policies = integer(max_policies, "max_policies", 1, 10**9, hint="Enumerating more "
                           "tables than that does not fit in memory; use inference.em.")
    batch = integer(batch, "batch", 1, 10**6)
    model.check(demos)
    shape, A = model.policy_shape, model.n_actions
    size = 1
    for n in shape:
        size *= n
    if A**size > max_policies:
        raise ModelError(f"brute force needs A^{size} = {A}^{size} = {A**size} policies, more "
                         f"than max_policies = {max_policies}; use inference.em for this problem")
    prior = for_table(prior or Uniform(), shape)
    flat = torch.tensor(list(itertools.product(range(A), repeat=size)), dtype=torch.long)
    policies = flat.reshape(-1, *shape)
    log_lik = torch.cat([model.score(demos, policies[i:i + batch]).sum(-1)
                         for i in range(0, len(policies), batch)])
    log_prior = prior.log_prob_many(policies, A)
    log_prior = log_prior - torch.logsumexp(log_prior, 0)  # exact normaliser (e.g. Potts' log Z)
    joint = log_lik + log_prior
    log_evidence = torch.logsumexp(joint, 0)
    if not torch.isfinite(log_evidence):
        raise ModelError("no deterministic policy gives the demonstrations non-zero probability")
    log_post = joint - log_evidence
    post = log_post.exp()
    marginals = torch.zeros(size, A, dtype=torch.float64)
    for i in range(size):
        marginals[i].index_add_(0, flat[:, i], post)
    return BruteForceResult(policies=policies, log_likelihood=log_lik, log_prior=log_prior,
                            log_posterior=log_post, log_evidence=float(log_evidence),
                            map_policy=policies[int(joint.argmax())],
                            action_marginals=marginals.reshape(*shape, A))

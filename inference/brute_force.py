"""Exact posterior over every deterministic policy of a tiny problem (the oracle).

``p(pi | y) = p(pi) p(y | pi) / p(y)`` over all ``A^S`` policies, each likelihood from the fast
engine, evaluated in batches (one engine call scores many policies at once).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
from torch import Tensor

import pgm
from models.demonstrations import Demonstrations
from models.priors import Prior, Uniform
from models.recognition import PolicyRecognition
from pgm.errors import ModelError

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


def _batch_log_likelihood(model: PolicyRecognition, demos: Demonstrations,
                          policies: Tensor) -> Tensor:
    """(P,) total log-likelihood of each of P policies, one engine call per batch."""
    log_obs = model.observation_log_likelihood(demos)  # (B, T, S)
    B, T, S = log_obs.shape
    P = policies.shape[0]
    onehot = torch.nn.functional.one_hot(policies, model.n_actions).double()  # (P, S, A)
    trans = torch.einsum("psa,asj->psj", onehot, model.env.transitions)
    log_trans = trans.log().repeat_interleave(B, dim=0)  # (P * B, S, S)
    chain_obs = log_obs.repeat(P, 1, 1)
    lengths = demos.lengths.repeat(P)
    out = torch.empty(P * B, dtype=torch.float64)
    ok = torch.ones(P * B, dtype=torch.bool)
    try:
        out = pgm.log_likelihood(model.initial.log(), log_trans, chain_obs, lengths)
    except ModelError:
        # some policies make the data impossible: score them one trajectory-batch at a time
        for p in range(P):
            rows = slice(p * B, (p + 1) * B)
            try:
                out[rows] = pgm.log_likelihood(model.initial.log(), log_trans[rows],
                                               chain_obs[rows], lengths[rows])
            except ModelError:
                ok[rows] = False
        out = torch.where(ok, out, torch.full_like(out, -math.inf))
    return out.reshape(P, B).sum(-1)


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
    log_lik = torch.cat([_batch_log_likelihood(model, demos, policies[i:i + batch])
                         for i in range(0, len(policies), batch)])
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

"""Exact log-likelihoods of many candidate policies at once."""

from __future__ import annotations

import torch
from torch import Tensor

import pgm
from models.demonstrations import Demonstrations
from models.recognition import PolicyRecognition

__all__ = ["policy_log_likelihoods"]


def policy_log_likelihoods(model: PolicyRecognition, demos: Demonstrations, policies: Tensor, *,
                           log_obs: Tensor | pgm.SparseEvidence | None = None,
                           batch: int = 512) -> Tensor:
    """(N,) ``log p(y | pi_n)`` summed over trajectories for (N, S) deterministic policies.

    On sparse evidence (``model.sparse_evidence``, or a :class:`pgm.SparseEvidence` passed as
    ``log_obs``) each policy is one compiled pass over the data with the model's own (dense or
    row-sparse) transitions. Otherwise each batch of policies is one engine call over
    (batch * B) chains with per-chain dense transitions, and ``log_obs`` (B, T, S) may be
    passed to skip recomputing the observation likelihoods. A policy under which the data are
    impossible scores -inf.
    """
    if log_obs is None:
        log_obs = model.sparse_evidence(demos)
    if isinstance(log_obs, pgm.SparseEvidence):
        return torch.stack([pgm.log_likelihood(model.initial.log(),
                                               model.chain_log_transitions(policy), log_obs,
                                               demos.lengths, impossible="-inf").sum()
                            for policy in policies])
    if log_obs is None:
        log_obs = model.observation_log_likelihood(demos)
    B = log_obs.shape[0]
    out = []
    for start in range(0, len(policies), batch):
        chunk = policies[start:start + batch]
        onehot = torch.nn.functional.one_hot(chunk, model.n_actions).double()  # (P, S, A)
        trans = torch.einsum("psa,asj->psj", onehot, model.env.transitions)
        log_lik = pgm.log_likelihood(model.initial.log(), trans.log().repeat_interleave(B, 0),
                                     log_obs.repeat(len(chunk), 1, 1),
                                     demos.lengths.repeat(len(chunk)), impossible="-inf")
        out.append(log_lik.reshape(len(chunk), B).sum(-1))
    return torch.cat(out)

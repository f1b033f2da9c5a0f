"""Collapsed Gibbs sampling of a deterministic policy table: the states are summed out exactly.

One update redraws the action of one entry (state ``s``, of policy ``k`` for a model of
several) from its full conditional

    p(pi_s = a | pi_-s, y) ∝ p(y | pi with pi_s = a) p(pi with pi_s = a),

scoring the A candidates with the model's exact, batched :meth:`~models.PolicyModel.score` (the
hidden states are marginalised by the forward pass, not sampled) and the prior's
``log_prob_many`` (normalisers cancel). A sweep updates every entry once, in a given order.
These are the building blocks of :func:`inference.sample_posterior` (chains, diagnostics) and of
Chib's evidence estimator (the conditionals at a fixed table).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from pgm.errors import ImpossibleData

__all__ = ["conditional", "sweep"]


def conditional(model, demos, prior, policy: Tensor, index: int) -> Tensor:
    """(A,) ``log p(pi[index] = a | pi[-index], y)``, normalised, for the flat ``index`` of the
    (*policy_shape,) integer table ``policy`` under ``prior`` (over whole tables, e.g.
    :func:`models.priors.for_table`). Impossible actions get -inf."""
    A = model.n_actions
    flat = policy.reshape(-1)
    candidates = flat.repeat(A, 1)
    candidates[:, index] = torch.arange(A)
    candidates = candidates.reshape(A, *policy.shape)
    joint = model.score(demos, candidates).sum(-1) + prior.log_prob_many(candidates, A)
    total = torch.logsumexp(joint, 0)
    if total == -math.inf:
        raise ImpossibleData(f"no action at entry {index} makes the data possible given the "
                             f"other entries of the table: start the sampler from a table "
                             f"under which the data are possible (e.g. inference.em's)")
    return joint - total


def sweep(model, demos, prior, policy: Tensor, order: Tensor, generator: torch.Generator,
          record: list | None = None) -> Tensor:
    """One systematic-scan sweep: redraw ``policy``'s entries in ``order`` (flat indices) from
    their full conditionals; returns the new table. With ``record``, appends each update's
    (index, (A,) log conditional) to it."""
    policy = policy.clone()
    flat = policy.reshape(-1)
    for index in order.tolist():
        log_p = conditional(model, demos, prior, policy, index)
        if record is not None:
            record.append((index, log_p))
        p = torch.exp(log_p - log_p.max())
        flat[index] = int(torch.multinomial(p, 1, generator=generator))
    return policy

"""Collapsed Gibbs sampling of a deterministic policy table: the states are summed out exactly.

One update redraws the action of one entry (state ``s``, of policy ``k`` for a model of
several) from its full conditional

    p(pi_s = a | pi_-s, y) ∝ p(y | pi with pi_s = a) p(pi with pi_s = a),

scoring the A candidates exactly (the hidden states are marginalised by the forward pass, not
sampled) and with the prior's ``log_prob_many`` (normalisers cancel). A sweep updates every
entry once, in a given order, each draw by inverse CDF from one uniform of ``generator``.

For :class:`models.PolicyRecognition` the likelihood ratios come from cached messages
(:mod:`.messages`: only the trajectories and steps where the observations allow ``s`` are
re-run, and only accepted changes refresh the cache), and a sweep under a factorised, one-goal
Boltzmann or Potts prior runs as one compiled loop; other models score the candidates with
their batched :meth:`~models.PolicyModel.score`. Both give the same conditionals (to rounding)
and, from the same generator state, the same draws. These are the building blocks of
:func:`inference.sample_posterior` (chains, diagnostics) and of Chib's evidence estimator (the
conditionals at a fixed table).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from models.priors import Boltzmann, Factorised, Potts
from pgm.errors import ImpossibleData

from .messages import messages
from .support import supported

__all__ = ["conditional", "sweep"]


def _candidates(policy: Tensor, index: int, A: int) -> Tensor:
    candidates = policy.reshape(-1).repeat(A, 1)
    candidates[:, index] = torch.arange(A)
    return candidates.reshape(A, *policy.shape)


def _synced(model, demos, policy: Tensor):
    """The message cache at ``policy``, or None where the fast path does not apply (another
    model, or data impossible under ``policy``)."""
    if not supported(model) or policy.dim() != 1:
        return None
    cache = messages(model, demos)
    try:
        cache.sync(policy.numpy())
    except ImpossibleData:
        return None
    return cache


def conditional(model, demos, prior, policy: Tensor, index: int) -> Tensor:
    """(A,) ``log p(pi[index] = a | pi[-index], y)``, normalised, for the flat ``index`` of the
    (*policy_shape,) integer table ``policy`` under ``prior`` (over whole tables, e.g.
    :func:`models.priors.for_table`). Impossible actions get -inf."""
    A = model.n_actions
    policy = torch.as_tensor(policy)
    candidates = _candidates(policy, index, A)
    cache = _synced(model, demos, policy)
    lik = model.score(demos, candidates).sum(-1) if cache is None else \
        torch.from_numpy(cache.deltas(index))
    joint = lik + prior.log_prob_many(candidates, A)
    total = torch.logsumexp(joint, 0)
    if total == -math.inf:
        raise ImpossibleData(f"no action at entry {index} makes the data possible given the "
                             f"other entries of the table: start the sampler from a table "
                             f"under which the data are possible (e.g. inference.em's)")
    return joint - total


def compiled_prior(prior, n_states: int, n_actions: int):
    """(unary (S, A), Potts CSR (ptr, neighbours, weights x beta)) of a prior whose
    conditional the compiled sweep evaluates, or None."""
    empty = (np.zeros(n_states + 1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
    if isinstance(prior, Factorised):
        return prior.log_table(n_states, n_actions).numpy().copy(), empty
    if isinstance(prior, Boltzmann) and len(prior.log_tables) == 1:
        prior.log_prob_many(torch.zeros(1, n_states, dtype=torch.long), n_actions)  # checks
        return prior.log_tables[0].numpy().copy(), empty
    if isinstance(prior, Potts):
        prior.log_prob_many(torch.zeros(1, n_states, dtype=torch.long), n_actions)  # checks
        e = prior.edges.numpy().astype(np.int64)
        w = prior.weights.numpy() * prior.beta
        src, dst = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
        order = np.argsort(src, kind="stable")
        ptr = np.zeros(n_states + 1, dtype=np.int64)
        np.add.at(ptr, src + 1, 1)
        return np.zeros((n_states, n_actions)), (np.cumsum(ptr), dst[order].copy(),
                                                  np.concatenate([w, w])[order].copy())
    return None


def _draw(log_p: Tensor, u: float) -> int:
    """Inverse-CDF draw from the normalised log probabilities ``log_p`` by the uniform ``u``."""
    p = torch.exp(log_p - log_p.max())
    cdf = p.cumsum(0)
    return int(min(int((cdf <= u * cdf[-1]).sum()), int(p.nonzero().max())))


def sweep(model, demos, prior, policy: Tensor, order: Tensor, generator: torch.Generator,
          record: list | None = None) -> Tensor:
    """One systematic-scan sweep: redraw ``policy``'s entries in ``order`` (flat indices) from
    their full conditionals; returns the new table. With ``record``, appends each update's
    (index, (A,) log conditional) to it."""
    policy = torch.as_tensor(policy).clone()
    u = torch.rand(len(order), generator=generator, dtype=torch.float64)
    pairs = compiled_prior(prior, model.n_states, model.n_actions) if supported(model) else None
    cache = _synced(model, demos, policy) if pairs is not None else None
    if cache is not None:
        rec = cache.sweep(order.numpy().astype(np.int64), u.numpy(), *pairs)
        if record is not None:
            record.extend(zip(order.tolist(), torch.from_numpy(rec), strict=True))
        return torch.from_numpy(cache.policy.copy())
    flat = policy.reshape(-1)
    for n, index in enumerate(order.tolist()):
        log_p = conditional(model, demos, prior, policy, index)
        if record is not None:
            record.append((index, log_p))
        flat[index] = _draw(log_p, float(u[n]))
    return policy

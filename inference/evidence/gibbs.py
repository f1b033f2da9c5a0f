"""Collapsed Gibbs chains over deterministic tables for the evidence estimators.

Chains run :func:`inference.samplers.collapsed.sweep` (the states summed out exactly, the
compiled path on PolicyRecognition) under the *normalised* prior of :mod:`.priors` (wrapped in
:class:`.priors.Normalised` where ``log_prob`` is a profile, so that the conditionals are the
generative prior's). Chain ``c`` draws from ``SeedSequence(seed).spawn(n_chains)[c]``.
"""

from __future__ import annotations

import math

import torch

from ..samplers.collapsed import compiled_prior, sweep
from ..samplers.posterior import streams  # (re-exported: the estimators draw their chains from it)
from ..samplers.support import supported
from .priors import Normalised, _inner, log_prior_many

__all__ = ["joint", "run", "run_chains", "sampling_prior", "starts", "streams"]

#: Random starts tried per chain before falling back to the best table seen by EM.
_TRIES = 50


def sampling_prior(prior):
    """The prior whose ``log_prob_many`` is the normalised density (``prior`` itself, or it
    wrapped in :class:`Normalised` for the regions priors)."""
    inner, _ = _inner(prior)
    return Normalised(prior) if hasattr(inner, "log_marginal_many") else prior


def joint(model, demos, prior, tables: torch.Tensor) -> torch.Tensor:
    """(N,) ``log p(y | pi) + log p(pi)`` of (N, *shape) tables (batched)."""
    out = [model.score(demos, tables[i:i + 512]).sum(-1)
           + log_prior_many(prior, tables[i:i + 512], model.n_actions)
           for i in range(0, len(tables), 512)]
    return torch.cat(out)


def starts(model, demos, prior, rngs) -> list[torch.Tensor]:
    """A start per chain: a uniformly random table of finite joint (else inference.em's)."""
    out, fit = [], []
    for rng in rngs:
        for _ in range(_TRIES):
            table = torch.from_numpy(rng.integers(0, model.n_actions, size=model.policy_shape))
            if math.isfinite(float(joint(model, demos, prior, table[None])[0])):
                out.append(table)
                break
        else:
            if not fit:
                from ..em import em
                inner, _ = _inner(prior)
                fit.append(em(model, demos, inner).policy)
            out.append(fit[0].clone())
    return out


def compiled(model, prior) -> bool:
    """Whether the collapsed sweep runs compiled (PolicyRecognition, a prior it knows)."""
    return supported(model) and len(model.policy_shape) == 1 and \
        compiled_prior(prior, model.n_states, model.n_actions) is not None


def run_chains(model, demos, prior, policies, order, streams_, n_sweeps: int,
               record_index=None):
    """Sweeps of every chain from ``policies`` (C, *shape): (draws (C, n_sweeps, *shape),
    conditionals (C, n_sweeps, A) of entry ``record_index`` or None). Chains run one by one on
    the compiled path, else together (one batched ``score`` of C x A candidates per entry,
    uniforms from the first stream's numpy generator)."""
    if compiled(model, prior):
        out = [run(model, demos, prior, p, order, gen, n_sweeps, record_index)
               for p, (gen, _) in zip(policies, streams_, strict=True)]
        draws = torch.stack([d for d, _ in out])
        return draws, (None if record_index is None else torch.stack([c for _, c in out]))
    rng = streams_[0][1]
    A = model.n_actions
    pol = torch.stack([torch.as_tensor(p).clone() for p in policies])  # (C, *shape)
    C, shape = len(pol), pol.shape[1:]
    draws, conds = [], []
    for _ in range(n_sweeps):
        for i in order.tolist():
            cand = pol.reshape(C, -1).repeat_interleave(A, 0)
            cand[:, i] = torch.arange(A).repeat(C)
            lp = joint(model, demos, prior, cand.reshape(C * A, *shape)).reshape(C, A)
            lp = lp - torch.logsumexp(lp, -1, keepdim=True)
            if i == record_index:
                conds.append(lp)
            cdf = lp.exp().cumsum(-1)
            u = torch.from_numpy(rng.random((C, 1))) * cdf[:, -1:]
            pick = torch.minimum((cdf < u).sum(-1), (lp > -math.inf).long().cumsum(-1).argmax(-1))
            pol.reshape(C, -1)[:, i] = pick
        draws.append(pol.clone())
    return torch.stack(draws, 1), (torch.stack(conds, 1) if conds else None)


def run(model, demos, prior, policy, order, gen, n_sweeps: int, record_index=None):
    """``n_sweeps`` sweeps over the flat entries ``order`` from ``policy``. Returns (draws
    (n_sweeps, *shape), (n_sweeps, A) conditionals of entry ``record_index`` or None)."""
    draws, conds = [], []
    for _ in range(n_sweeps):
        record: list = [] if record_index is not None else None
        policy = sweep(model, demos, prior, policy, order, gen, record)
        draws.append(policy.clone())
        if record is not None:
            conds.append(next(lp for i, lp in record if i == record_index))
    return torch.stack(draws), (torch.stack(conds) if conds else None)

"""What one fit is scored on: accuracy by evidence class, fair where the fit decides nothing.

The states of a data set fall into *visited* (the true agent left them at least once in the
training trajectories) and *unvisited*; the unvisited ones split by the evidence the data hold
about their action (:func:`inference.evidence_classes` of the expected departures under the
true policy): *none* (exactly 0 expected departures: the likelihood is flat there for every
policy), *faint* (above 0, below ``inference.metrics.FAINT`` = 0.1: the action marginals are
about uniform, yet a hard argmax follows the leaked mass) and *some* (the rest).

Where a fit's own M-step objective is flat in the action at a state, the action it reports is
a tie-break (EM keeps the lowest action, "up"), not an estimate; no fixed tie-break may be
scored there, so such states score chance, ``1 / A`` (:func:`inference.policy_accuracy` with a
``determined`` mask). For maximum likelihood that is exactly ``EMResult.determined`` (the Q row
is flat); for a prior the objective is ``Q[s, a] + log p(pi with pi_s = a)`` at the fit (with
the prior's latent state, e.g. region labels, held fixed), flat e.g. for Potts with beta = 0.
The raw accuracy of the reported actions is kept beside it (``raw_*``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

import inference
from models.priors import ties

#: the state classes a record is scored on; the last three partition "unvisited".
CLASSES = ("visited", "unvisited", "none", "faint", "some")


def state_classes(model, demos, expert: Tensor) -> dict[str, Tensor]:
    """(S,) bool masks of :data:`CLASSES` for one data set (evidence from the E-step at the
    true policy ``expert``)."""
    visited = demos.visited(model.n_states)
    evidence = inference.evidence_classes(model.statistics(demos, expert).departures)
    out = {"visited": visited, "unvisited": ~visited}
    out.update({name: ~visited & mask for name, mask in evidence.items()})
    return out


def undetermined(fit, prior, n_actions: int, chunk: int = 64) -> Tensor:
    """(S,) bool: states where the fit's single-state objective is flat in the action.

    ``Q[s, a] + log p(pi with pi_s = a)`` (latent prior state held at ``fit.prior_state``);
    only states with a flat Q row (``~fit.determined``) can be flat (the prior would have to
    cancel the likelihood exactly otherwise). ``prior`` None: maximum likelihood.
    """
    flat = ~fit.determined
    if prior is None or not flat.any():
        return flat
    states = flat.nonzero().flatten()
    A = int(n_actions)
    variants = fit.policy.repeat(len(states) * A, 1)
    variants[torch.arange(len(variants)), states.repeat_interleave(A)] = \
        torch.arange(A).repeat(len(states))
    if fit.prior_state is not None:
        scores = torch.tensor([prior.log_joint(p, fit.prior_state, A) for p in variants],
                              dtype=torch.float64)
    else:
        scores = torch.cat([prior.log_prob_many(variants[i:i + chunk], A)
                            for i in range(0, len(variants), chunk)])
    out = torch.zeros_like(flat)
    out[states] = ties(scores.reshape(len(states), A)).all(-1)
    return out


def _mean(x: Tensor) -> float:
    return float(x.double().mean()) if len(x) else math.nan


def score(fit, prior, expert: Tensor, classes: dict[str, Tensor], n_actions: int,
          shortest: Tensor | None = None) -> dict:
    """The accuracy metrics of one fit.

    For each class ``k`` of ``classes``: ``n_k`` (states), ``acc_k`` (undetermined states at
    chance), ``raw_k`` (the reported actions as they are) and ``undetermined_k`` (the share of
    the class where the fit is a tie-break); ``acc_all``; with ``shortest`` ((S, A) bool, the
    actions on a shortest path to the goal), ``sp_unvisited`` (an undetermined state credited
    the share of its actions on a shortest path) and ``sp_unvisited_raw``.
    """
    undet = undetermined(fit, prior, n_actions)
    rec = {"acc_all": inference.policy_accuracy(fit.policy, expert, determined=~undet,
                                                n_actions=n_actions)}
    for name, mask in classes.items():
        rec[f"n_{name}"] = int(mask.sum())
        rec[f"acc_{name}"] = inference.policy_accuracy(fit.policy, expert, mask,
                                                       determined=~undet, n_actions=n_actions)
        rec[f"raw_{name}"] = inference.policy_accuracy(fit.policy, expert, mask)
        rec[f"undetermined_{name}"] = _mean(undet[mask])
    if shortest is not None:
        hit = shortest[torch.arange(len(expert)), fit.policy].double()
        fair = torch.where(undet, shortest.double().mean(-1), hit)
        unvisited = classes["unvisited"]
        rec["sp_unvisited"] = _mean(fair[unvisited])
        rec["sp_unvisited_raw"] = _mean(hit[unvisited])
    return rec

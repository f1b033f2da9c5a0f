"""The search moves of EM over deterministic tables: repair, kicks, polishing, enumeration.

Hard EM is a local search that stays where it starts. These moves, each scored by the exact
objective ``log p(y | pi) + log p(pi)`` (the model's batched :meth:`~models.PolicyModel.score`),
let it escape:

* :func:`repair`: a start under which the data are impossible is repaired state by state with
  the change that makes most trajectories possible (then the highest likelihood), so that no
  restart starts from, or ends at, an impossible table when a possible one is at hand;
* :func:`kick`: an iterated local search redraws a fraction of the best table's actions (and
  repairs the result);
* :func:`polish`: every single-state change at the states the data leave, then every pair of
  changes, the best one taken while it improves (coordinate ascent beyond hard EM's fixed
  points);
* :func:`exhaustive`: on tiny problems, every table (``A ** size``), so that EM returns the
  exact optimum.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor

import pgm

__all__ = ["exhaustive", "feasibility", "kick", "moves", "n_moves", "n_tables", "repair",
           "step_cost"]

#: Departures above this make a state's action matter to the likelihood (a move candidate).
LEFT = 1e-12
#: Tables enumerated at most by :func:`exhaustive`, and per engine call.
EXHAUSTIVE_MAX = 2**16
_CHUNK = 4096
#: The fixed cost of scoring one candidate (Python, validation, a kernel call), in flops.
CALL_OVERHEAD = 2e5


def step_cost(model, demos, overhead: bool = True) -> float:
    """Estimated engine work (flops) of scoring one candidate table on ``demos``:
    ``B * T * W`` with ``W`` = K H on sparse evidence (K states per symbol), else H^2, plus
    :data:`CALL_OVERHEAD` for a candidate scored on its own (``overhead``; not in batches)."""
    H = getattr(model, "n_hidden", model.n_states)
    evidence = model.evidence(demos) if hasattr(model, "evidence") else None
    width = evidence.index.shape[1] * H if isinstance(evidence, pgm.SparseEvidence) else H * H
    return float(len(demos) * int(demos.lengths.max()) * width) + CALL_OVERHEAD * overhead


def feasibility(scores: Tensor) -> tuple[Tensor, Tensor]:
    """For (N, B) per-trajectory log-likelihoods: the number of possible trajectories (N,) and
    the summed log-likelihood of the possible ones (N,): the lexicographic key of repair."""
    finite = torch.isfinite(scores)
    return finite.sum(-1), torch.where(finite, scores, 0.0).sum(-1)


def n_moves(positions: Tensor, n_actions: int, pairs: bool = False) -> int:
    """How many tables :func:`moves` returns."""
    L = len(positions)
    return L * (L - 1) // 2 * (n_actions - 1) ** 2 if pairs else L * (n_actions - 1)


def moves(policy: Tensor, positions: Tensor, n_actions: int, pairs: bool = False) -> Tensor:
    """(N, *shape) tables differing from ``policy`` at one (or, with ``pairs``, exactly two)
    of the flat ``positions``."""
    flat = policy.reshape(-1)
    out = []
    if not pairs:
        for i in positions.tolist():
            for a in range(n_actions):
                if a != int(flat[i]):
                    c = flat.clone()
                    c[i] = a
                    out.append(c)
    else:
        for i, j in itertools.combinations(positions.tolist(), 2):
            for a in range(n_actions):
                for b in range(n_actions):
                    if a != int(flat[i]) and b != int(flat[j]):
                        c = flat.clone()
                        c[i], c[j] = a, b
                        out.append(c)
    if not out:
        return policy.new_empty((0, *policy.shape))
    return torch.stack(out).reshape(-1, *policy.shape)


def repair(model, demos, policy: Tensor, positions: Tensor, budget: float) -> Tensor | None:
    """``policy`` changed state by state until every trajectory is possible, or None.

    Each round scores every single-state change at the flat ``positions`` (then, if none
    helps, every pair while their cost stays within ``budget`` flops) and takes the one with
    the most possible trajectories, then the highest likelihood among them, if it beats the
    current table on that key.
    """
    A = model.n_actions
    current = feasibility(model.score(demos, policy[None]))
    cost = step_cost(model, demos)
    while int(current[0][0]) < len(demos):
        best = None
        for pairs in (False, True):
            if not n_moves(positions, A, pairs) or \
                    (pairs and n_moves(positions, A, pairs) * cost > budget):
                break
            candidates = moves(policy, positions, A, pairs)
            n_ok, ll = feasibility(model.score(demos, candidates))
            order = torch.argsort(ll, descending=True, stable=True)
            top = order[torch.argmax(n_ok[order])]  # most possible, then highest likelihood
            if (n_ok[top], ll[top]) > (current[0][0], current[1][0]):
                best = (candidates[top], (n_ok[top:top + 1], ll[top:top + 1]))
                break
        if best is None:
            return None
        policy, current = best
    return policy


def kick(policy: Tensor, n_actions: int, fraction: float, generator: torch.Generator) -> Tensor:
    """``policy`` with each entry's action redrawn uniformly with probability ``fraction``."""
    redraw = torch.rand(policy.shape, generator=generator) < fraction
    other = torch.randint(0, n_actions, policy.shape, generator=generator)
    return torch.where(redraw, other, policy)


def n_tables(model) -> int:
    """``A ** (number of entries of the table)``: every deterministic table of the model."""
    return model.n_actions ** math.prod(model.policy_shape)


def exhaustive(model, demos, prior) -> tuple[Tensor, float]:
    """The table maximising ``sum_b log p(y_b | pi) + log p(pi)`` over all of them (the first
    in lexicographic order among exact ties), and its objective."""
    A, shape = model.n_actions, model.policy_shape
    size = math.prod(shape)
    N = A**size
    powers = A ** torch.arange(size - 1, -1, -1)
    best, best_value = None, -math.inf
    for start in range(0, N, _CHUNK):
        codes = torch.arange(start, min(N, start + _CHUNK))
        tables = (codes[:, None] // powers % A).reshape(-1, *shape)
        value = model.score(demos, tables).sum(-1) + prior.log_prob_many(tables, A)
        top = int(value.argmax())
        if value[top] > best_value:
            best, best_value = tables[top], float(value[top])
    return best, best_value

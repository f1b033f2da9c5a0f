"""Polishing: exact single- and pair-state moves after hard EM, rerunning hard EM from each gain."""

from __future__ import annotations

import torch

from . import search
from .result import EMResult
from .steps import Fit

__all__ = ["polish"]

#: Pair moves get this share of the polishing budget (there are ~L^2 A^2 / 2 of them).
PAIR_SHARE = 0.1


def _best_move(fit: Fit, result: EMResult, positions, budget: float):
    """The best single-state change (or, when no single change helps, pair change) of
    ``result.policy`` at the flat ``positions``, scored by the exact objective, if it beats the
    result by more than ``tol``; else None. Rounds costing more than ``budget`` are skipped."""
    model, state = result.model, result.prior_state
    A = model.n_actions
    cost = search.step_cost(model, fit.demos)
    for pairs in (False, True):
        n = search.n_moves(positions, A, pairs)
        if not n or n * cost > budget * (PAIR_SHARE if pairs else 1):
            return None
        candidates = search.moves(result.policy, positions, A, pairs)
        objective = model.score(fit.demos, candidates).sum(-1) + _log_prior(fit.prior,
                                                                           candidates, state, A)
        best = int(objective.argmax())
        if objective[best] > result.log_posterior + fit.tol:
            return candidates[best]
    return None


def _log_prior(prior, candidates, state, n_actions: int):
    """(N,) ``log p(pi, z)`` of candidate tables at the latent state ``state``."""
    if state is None:
        return prior.log_prob_many(candidates, n_actions)
    return torch.tensor([prior.log_joint(c, state, n_actions) for c in candidates],
                        dtype=torch.float64)


def polish(fit: Fit, result: EMResult, max_iter: int, budget: float) -> EMResult:
    """Single-state (then pair) moves scored by the exact objective, and hard EM again from the
    best one, until none helps or ``max_iter`` EM iterations are used.

    Hard EM cannot leave a table whose own posterior supports it; trying every other action at
    every state the data leave (and every pair of such changes) can. A round whose estimated
    cost (candidates x :func:`search.step_cost`) exceeds ``budget`` flops is skipped.
    """
    while True:
        left_iter = max_iter - len(result.history)
        if left_iter < 1:
            return result
        positions = (result.departures.reshape(-1) > search.LEFT).nonzero().squeeze(-1)
        move = _best_move(fit, result, positions, budget)
        if move is None:
            return result
        better = fit.hard(result.model, move, result.prior_state, left_iter)
        if better.log_posterior <= result.log_posterior:
            return result
        better.history = result.history + better.history
        better.n_iter = len(better.history)
        result = better

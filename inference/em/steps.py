"""The E-step, the soft (stochastic-table) phase and the hard (deterministic) phase of EM.

Everything here works on policy tables of the model's ``policy_shape`` (``(S,)`` or
``(K, S)``) through the model protocol (:class:`models.PolicyModel`) and a prior over such
tables (:func:`models.priors.for_table`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from models.priors.base import ties
from models.protocol import PolicyModel, Statistics

from .result import EMResult

__all__ = ["Fit", "soft_update", "soft_scores", "uniform_table"]

#: A state left fewer than this many times in expectation keeps its row in the soft update
#: (dividing subnormal counts would not give a distribution).
_UNVISITED = 1e-200


def uniform_table(model: PolicyModel) -> Tensor:
    """The (*policy_shape, A) uniform stochastic table."""
    A = model.n_actions
    return torch.full((*model.policy_shape, A), 1.0 / A, dtype=torch.float64)


def soft_update(stats: Statistics, w: Tensor) -> Tensor:
    """The M-step of the relaxed table: ``w[s] ∝ C[s]``, the expected action counts (rows of
    states left fewer than ~1e-200 times keep their value)."""
    c = stats.action_counts
    total = c.sum(-1, keepdim=True)
    return torch.where(total > _UNVISITED, c / total.clamp(min=_UNVISITED), w)


def soft_scores(w: Tensor, stats: Statistics) -> Tensor:
    """(*policy_shape, A) scores for the first hard M-step: ``departures[s] * log w[s, a]``,
    the log-likelihood of the soft table's action choices weighted by how often each state was
    left (0 where it was not, so that the prior alone decides there)."""
    return stats.departures[..., None] * torch.log(w.clamp(min=1e-300))


class Fit:
    """One fit's shared state: the data, the prior, the E-step engine and the progress bar.

    Attributes:
        n_estep: E-steps run so far (for the progress bar and the result).
    """

    def __init__(self, demos, prior, engine: str, learn_initial: bool, tol: float, bar):
        self.demos, self.prior, self.engine = demos, prior, engine
        self.learn_initial, self.tol, self.bar = learn_initial, tol, bar
        self.n_estep = 0

    def e_step(self, model: PolicyModel, policy) -> tuple[Statistics, PolicyModel]:
        """Statistics under ``policy``, and the model with its own parameters re-estimated."""
        stats = model.statistics(self.demos, policy, engine=self.engine)
        self.n_estep += 1
        self.bar.set_postfix_str(f"{self.n_estep} E-steps", refresh=False)
        return stats, model.refit(stats, learn_initial=self.learn_initial)

    def soft(self, model: PolicyModel, w: Tensor, n_iter: int, map_prior=None):
        """EM on the stochastic table ``w``: the relaxed start of a deterministic fit
        (``map_prior`` None: ``w ∝ C``), or MAP-EM under a stochastic prior (``w`` = its
        M-step of the expected action counts, objective ``log p(y | w) + log p(w)``).

        Returns (model, w, stats at w, objective history, converged).
        """
        history: list[float] = []
        A = model.n_actions
        converged = False
        for _ in range(n_iter):
            stats, next_model = self.e_step(model, w)
            objective = stats.log_likelihood
            if map_prior is not None:
                objective += map_prior.log_prob(w, A)
            history.append(objective)
            if len(history) > 1 and history[-1] - history[-2] < self.tol:
                converged = True
                break
            model = next_model
            w = soft_update(stats, w) if map_prior is None else \
                map_prior.m_step(stats.action_counts, w)
        return model, w, stats, history, converged

    def hard(self, model: PolicyModel, policy: Tensor, state, max_iter: int) -> EMResult:
        """Hard (MAP-)EM from ``policy`` (and the prior's latent ``state``) until the objective
        ``log p(y | pi) + log p(pi, z)`` gains less than ``tol``; the best iterate is returned."""
        A = model.n_actions
        history: list[float] = []
        best = None
        converged = False
        for _ in range(max_iter):
            stats, next_model = self.e_step(model, policy)
            objective = stats.log_likelihood + self.prior.log_joint(policy, state, A)
            history.append(objective)
            if best is None or objective > best[0]:
                best = (objective, policy, model, state, stats)
            if len(history) > 1 and objective - history[-2] < self.tol:
                converged = True
                break
            new, new_state = self.prior.m_step_joint(stats.q, policy, state)
            if torch.equal(new, policy) and next_model is model and new_state is None:
                converged = True
                break
            policy, model, state = new, next_model, new_state
        objective, policy, model, state, stats = best
        return result_at(policy, objective, stats, model, state, history, converged)


def result_at(policy: Tensor, objective: float, stats: Statistics, model: PolicyModel, state,
              history: list[float], converged: bool) -> EMResult:
    """The :class:`EMResult` of a policy and its E-step statistics."""
    return EMResult(policy=policy, log_likelihood=stats.log_likelihood, log_posterior=objective,
                    history=history, converged=converged, n_iter=len(history),
                    initial=getattr(model, "initial", None), prior_state=state,
                    departures=stats.departures, determined=determined(stats.q), model=model)


def determined(q: Tensor) -> Tensor:
    """(*policy_shape,) bool: rows of the M-step table ``q`` that prefer some action (not
    every entry tied with the row's maximum, :func:`models.priors.base.ties`)."""
    return ~ties(q).all(-1)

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
from pgm.checks import beats
from pgm.errors import ModelError

from .result import EMResult

__all__ = ["Fit", "checked_m_step", "checked_soft_m_step", "soft_update", "soft_scores",
           "uniform_table"]

#: A state left fewer than this many times in expectation keeps its row in the soft update
#: (dividing subnormal counts would not give a distribution).
_UNVISITED = 1e-200


def uniform_table(model: PolicyModel) -> Tensor:
    """The (*policy_shape, A) stochastic table the soft phase starts from: uniform, or the
    model's ``soft_start()`` where it has one (a model of several policies breaks their
    symmetry there: identical policies get identical counts, a fixed point of EM)."""
    start = getattr(model, "soft_start", None)
    if callable(start):
        return start()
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
                checked_soft_m_step(map_prior, stats.action_counts, w, A)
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
            new, new_state = checked_m_step(self.prior, stats.q, policy, state, A)
            if torch.equal(new, policy) and next_model is model and new_state is None:
                converged = True
                break
            policy, model, state = new, next_model, new_state
        objective, policy, model, state, stats = best
        return result_at(policy, objective, stats, model, state, history, converged)


def _prior_name(prior) -> str:
    """The class of the prior whose M-step runs (the one inside ``Independent``)."""
    return type(getattr(prior, "prior", prior)).__name__


def _worse(new: float, old: float) -> bool:
    return bool(beats(old, new))


def checked_m_step(prior, q: Tensor, policy: Tensor | None, state, n_actions: int):
    """The prior's (pi, z) M-step of ``q`` from ``(policy, state)`` (None: a first M-step),
    checked: ModelError naming the prior's class if it fails, returns anything but an integer
    tensor of the table's shape with actions in range, or lowers its own objective
    ``sum_s Q[s, pi_s] + log p(pi, z)`` below the current policy's."""
    name, shape = _prior_name(prior), tuple(q.shape[:-1])
    try:
        new, new_state = prior.m_step_joint(q, policy, state)
    except (TypeError, RuntimeError, IndexError) as exc:
        raise ModelError(f"the M-step of the prior {name} failed ({type(exc).__name__}: "
                         f"{exc}); m_step(Q, current) must return the policy as an integer "
                         f"tensor of shape {shape}") from exc
    if not isinstance(new, Tensor) or new.is_floating_point() or new.dtype == torch.bool \
            or tuple(new.shape) != shape:
        what = f"a {new.dtype} tensor of shape {tuple(new.shape)}" if isinstance(new, Tensor) \
            else f"a {type(new).__name__}"
        raise ModelError(f"{name}.m_step returned {what}; it must return the policy as an "
                         f"integer (torch.long) tensor of shape {shape}")
    if ((new < 0) | (new >= n_actions)).any():
        raise ModelError(f"{name}.m_step returned actions outside 0..{n_actions - 1}")
    new = new.long()

    def objective(p, z) -> float:
        return float(q.gather(-1, p[..., None]).sum()) + prior.log_joint(p, z, n_actions)

    if policy is None:
        return new, new_state
    before, after = objective(policy, state), objective(new, new_state)
    if _worse(after, before):
        raise ModelError(f"{name}.m_step returned a policy that lowers its own objective "
                         f"sum_s Q[s, pi_s] + log p(pi) from {before!r} to {after!r}; an M-step "
                         f"must not (keep the current action where nothing is gained), or EM's "
                         f"objective oscillates")
    return new, new_state


def checked_soft_m_step(prior, counts: Tensor, w: Tensor, n_actions: int) -> Tensor:
    """A stochastic prior's M-step of the expected action counts from the table ``w``,
    checked: a float table of ``w``'s shape whose rows are distributions and that does not
    lower ``sum C log w + log p(w)`` (ModelError naming the prior's class otherwise)."""
    name = _prior_name(prior)
    new = prior.m_step(counts, w)
    if not isinstance(new, Tensor) or not new.is_floating_point() or new.shape != w.shape:
        what = f"shape {tuple(new.shape)}" if isinstance(new, Tensor) else type(new).__name__
        raise ModelError(f"{name}.m_step returned {what}; a stochastic prior's M-step returns "
                         f"a float table of shape {tuple(w.shape)}")
    new = new.double()
    if not (torch.isfinite(new).all() and (new >= 0).all()
            and torch.allclose(new.sum(-1), torch.ones(()).double(), atol=1e-8)):
        raise ModelError(f"{name}.m_step returned a table whose rows are not distributions")

    def objective(table) -> float:
        return float(torch.xlogy(counts, table).sum()) + prior.log_prob(table, n_actions)

    before, after = objective(w), objective(new)
    if _worse(after, before):
        raise ModelError(f"{name}.m_step lowered its objective sum C log w + log p(w) from "
                         f"{before!r} to {after!r}")
    return new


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

"""Boltzmann-rational and goal-directed priors: the intentional view of the agent."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor

from pgm.checks import as_float64, integer, probability_table, real_number
from pgm.errors import ModelError

from ..planning import goal_reward, value_iteration
from ..registry import register
from .base import Prior, argmax_keep, check_log_prob_bound
from .factorised import _field

__all__ = ["Boltzmann", "GoalDirected"]


@register("prior", "boltzmann")
class Boltzmann(Prior):
    """Boltzmann-rational actions, optionally a mixture over hypotheses ``g`` (e.g. goals):

        p(pi) = sum_g p(g) prod_s softmax_a(beta * q[g, s, :])[pi_s].

    With one hypothesis it is factorised. With several, the M-step is minorise-maximise
    (Jensen on the log-sum over g: goal responsibilities at the current policy, then a per-state
    argmax), run from the current policy and from each hypothesis' own best policy; the best
    result is kept, so the M-step never lowers ``sum_s Q[s, pi_s] + log p(pi)``.

    Args:
        q_values: (S, A) or (G, S, A) action values.
        beta: inverse temperature (0 = uniform, large = the greedy policy); ``beta`` times the
            spread ``sum_s (max_a q[g, s] - min_a q[g, s])`` may not exceed
            :data:`~models.priors.base.MAX_LOG_PROB`, so that every ``log p(pi)`` is finite.
        weights: (G,) prior probabilities of the hypotheses; default uniform.
    """

    def __init__(self, q_values, beta: float = 1.0, weights=None):
        q = as_float64(q_values, "q_values")
        if q.dim() == 2:
            q = q[None]
        if q.dim() != 3 or not torch.isfinite(q).all():
            raise ModelError(f"q_values must be a finite (S, A) or (G, S, A) table, got shape "
                             f"{tuple(q.shape)}")
        beta = real_number(beta, "beta", 0, hint="It is the inverse temperature: 0 = uniform, "
                           "large = the greedy policy.")
        spread = float((q.amax(-1) - q.amin(-1)).sum(-1).max())
        check_log_prob_bound(beta * spread, f"beta * sum_s (max_a q - min_a q) = {beta:g} * "
                             f"{spread:g}", "use a smaller beta or rescale q_values")
        G = q.shape[0]
        if weights is None:
            weights = torch.full((G,), 1.0 / G, dtype=torch.float64)
        weights = probability_table(weights, "weights", ("hypothesis",))
        if weights.shape != (G,):
            raise ModelError(f"weights must have shape ({G},), got {tuple(weights.shape)}")
        self.beta = beta
        self.q_values = q
        self.log_weights = weights.log()
        # shifted so that the best action scores 0: beta * q itself may overflow
        shifted = self.beta * (q - q.amax(-1, keepdim=True))
        self.log_tables = torch.log_softmax(shifted, dim=-1)  # (G, S, A)

    def describe(self) -> dict:
        return {"kind": "boltzmann", "q_values": self.q_values.tolist(), "beta": self.beta,
                "weights": self.log_weights.exp().tolist()}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Boltzmann:
        return cls(_field(description, "q_values"), _field(description, "beta"),
                   description.get("weights"))

    def _check(self, n_states: int, n_actions: int) -> None:
        if self.log_tables.shape[1:] != (n_states, n_actions):
            raise ModelError(f"the prior's q_values are over (S, A) = "
                             f"{tuple(self.log_tables.shape[1:])}, the model has "
                             f"({n_states}, {n_actions})")

    def _joint(self, policies: Tensor) -> Tensor:
        """(N, G) log p(g) + log p(pi | g)."""
        S = policies.shape[-1]
        per_state = self.log_tables[:, torch.arange(S)[None], policies]  # (G, N, S)
        return (per_state.sum(-1) + self.log_weights[:, None]).T

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        self._check(policies.shape[-1], n_actions)
        return torch.logsumexp(self._joint(policies), -1)

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def hypothesis_posterior(self, policy: Tensor) -> Tensor:
        """(G,) p(g | pi): which goal (hypothesis) the given policy serves.

        At a fitted policy this is a *plug-in*, not p(g | y): the states the data never visit
        were filled in by the prior itself and count as evidence for its goal (measured in
        tutorial 14: several nats too confident). The Bayesian answer, per-goal evidence with
        the policy integrated out, is ``inference.goal_posterior(model, demos, goals, beta)``.
        """
        return torch.softmax(self._joint(torch.as_tensor(policy)[None])[0], -1)

    def _objective(self, Q: Tensor, policy: Tensor) -> float:
        return float(Q.gather(-1, policy[:, None]).sum()) + self.log_prob(policy, Q.shape[1])

    def _mm(self, Q: Tensor, policy: Tensor, max_iter: int = 100) -> Tensor:
        for _ in range(max_iter):
            resp = self.hypothesis_posterior(policy)  # (G,)
            new = argmax_keep(Q + torch.einsum("g,gsa->sa", resp, self.log_tables), policy)
            if torch.equal(new, policy):
                break
            policy = new
        return policy

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        self._check(*Q.shape)
        starts = [argmax_keep(Q + table, None) for table in self.log_tables]
        if len(starts) == 1:
            return argmax_keep(Q + self.log_tables[0], current)
        if current is not None:
            starts.insert(0, current)
        results = [self._mm(Q, p) for p in starts]
        scores = [self._objective(Q, p) for p in results]
        return results[max(range(len(results)), key=scores.__getitem__)]


@register("prior", "goal")
class GoalDirected(Boltzmann):
    """The agent heads for a goal: ``p(pi_s = a | g) ∝ exp(beta * Q*_g(s, a))``.

    ``Q*_g`` comes from value iteration with cost 1 per step until the goal state is reached
    (discount ``gamma``). Several candidate goals are marginalised with ``goal_probs``;
    :meth:`hypothesis_posterior` then says which goal a given policy serves (a plug-in at a
    fitted policy; ``inference.goal_posterior`` gives p(g | y) from per-goal evidence).

    Args:
        env: the environment.
        goals: a goal state or a sequence of candidate goal states (integers: Python, numpy
            or tensor ints; not floats).
        beta: inverse temperature (how rational the agent is).
        goal_probs: (G,) prior over the candidate goals; default uniform.
        gamma: discount of the planning problem.
    """

    def __init__(self, env, goals, beta: float = 1.0, goal_probs=None, gamma: float = 0.95):
        scalar = hasattr(goals, "__index__") and getattr(goals, "ndim", 0) == 0
        if not scalar and (isinstance(goals, str | bytes) or not isinstance(goals, Iterable)):
            raise ModelError(f"goals must be a state index or a sequence of state indices, got "
                             f"{goals!r:.80}")
        goals = [integer(g, "goals" if scalar else f"goals[{k}]", 0, env.n_states - 1,
                         hint="Goals are state indices.")
                 for k, g in enumerate([goals] if scalar else goals)]
        if not goals:
            raise ModelError("GoalDirected needs at least one candidate goal state")
        q_values = []
        for goal in goals:
            reward, terminal = goal_reward(env, goal)
            q_values.append(value_iteration(env, reward, terminal=terminal, gamma=gamma))
        super().__init__(torch.stack(q_values), beta, goal_probs)
        self.goals, self.gamma = goals, gamma

    def describe(self) -> dict:
        return {"kind": "goal", "goals": list(self.goals), "beta": self.beta,
                "goal_probs": self.log_weights.exp().tolist(), "gamma": self.gamma}

    @classmethod
    def from_description(cls, description: dict, env=None) -> GoalDirected:
        if env is None:
            raise ModelError("a goal prior is rebuilt from its description and the model's "
                             "environment (value iteration plans in it); pass env=")
        return cls(env, _field(description, "goals"), _field(description, "beta"),
                   description.get("goal_probs"), description.get("gamma", 0.95))

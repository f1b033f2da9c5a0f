"""Priors over deterministic policies ``pi`` (S,) and the M-steps they imply.

A prior is a small class with two methods:

* ``log_prob(policy, n_actions) -> float``: ``log p(pi)``;
* ``m_step(Q, current) -> (S,) policy``: ``argmax_pi sum_s Q[s, pi[s]] + log p(pi)`` (or any
  policy that does not lower that objective below ``current``'s), given the expected
  complete-data log-likelihood table ``Q`` (S, A) from the E-step.

With a prior, EM is generalised EM: the log posterior ``log p(y | pi) + log p(pi)`` never
decreases. A factorised prior decouples the M-step per state.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import torch
from torch import Tensor

import pgm.mrf as mrf
from pgm.checks import as_float64, probability_table
from pgm.errors import ModelError

from .planning import goal_reward, value_iteration

__all__ = ["Prior", "Factorised", "Uniform", "Categorical", "Boltzmann", "GoalDirected", "Potts",
           "argmax_keep"]


def argmax_keep(scores: Tensor, current: Tensor | None, rtol: float = 1e-9) -> Tensor:
    """Per-row argmax of (S, A) ``scores`` with deterministic tie-breaking.

    Scores within ``rtol * (1 + |max|)`` of a row's maximum count as ties (so round-off cannot
    pick the winner); among ties ``current[s]`` is kept, else the lowest action wins. Keeping
    the incumbent makes EM stop instead of cycling between equal policies.
    """
    top = scores.max(-1, keepdim=True).values
    slack = rtol * (1 + top.abs())
    tied = (scores >= top - torch.where(torch.isfinite(slack), slack, 0.0)) | (scores == top)
    best = tied.double().argmax(-1)  # first tied action
    if current is None:
        return best
    keep = tied.gather(-1, current[:, None]).squeeze(-1)
    return torch.where(keep, current, best)


class Prior(ABC):
    """Base class of priors over deterministic policies."""

    @abstractmethod
    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        """log p(pi) of an (S,) int policy."""

    @abstractmethod
    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        """argmax_pi sum_s Q[s, pi[s]] + log p(pi) (S,), not worse than ``current``."""

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        """(N,) log p(pi) of (N, S) policies (override for speed)."""
        return torch.tensor([self.log_prob(p, n_actions) for p in policies], dtype=torch.float64)

    # Priors with latent variables z (regions, shared controllers) override the three methods
    # below; EM then maximises log p(y | pi) + log p(pi, z) jointly over (pi, z) and carries z
    # between iterations. Stateless priors keep these defaults (z = None).

    def start(self, policy: Tensor, n_actions: int):
        """The latent state that best explains ``policy`` (None for stateless priors)."""
        return None

    def log_joint(self, policy: Tensor, state, n_actions: int) -> float:
        """log p(pi, z); equals :meth:`log_prob` for stateless priors."""
        return self.log_prob(policy, n_actions)

    def m_step_joint(self, Q: Tensor, current: Tensor | None = None, state=None):
        """(pi, z) maximising ``sum_s Q[s, pi_s] + log p(pi, z)``, not worse than the current."""
        return self.m_step(Q, current), None


class Factorised(Prior):
    """``p(pi) = prod_s p_s(pi[s])``: the M-step is a per-state argmax of ``Q + log p_s``."""

    @abstractmethod
    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        """(S, A) table of ``log p_s(a)``."""

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        table = self.log_table(policies.shape[-1], n_actions)  # (S, A)
        return table.gather(-1, policies.T).sum(0)

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        return argmax_keep(Q + self.log_table(*Q.shape), current)


class Uniform(Factorised):
    """Every policy equally likely, ``p(pi) = A^-S``: MAP = maximum likelihood."""

    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        return torch.full((n_states, n_actions), -math.log(n_actions), dtype=torch.float64)


class Categorical(Factorised):
    """Independent per-state action preferences ``p(pi[s] = a) = probs[s, a]``.

    Args:
        probs: (A,) shared by all states, or (S, A) per state; rows must sum to one.
    """

    def __init__(self, probs):
        probs = as_float64(probs, "Categorical prior probs")
        axes = ("action",) if probs.dim() == 1 else ("state", "action")
        probs = probability_table(probs, "Categorical prior probs", axes)
        self.probs = probs

    def log_table(self, n_states: int, n_actions: int) -> Tensor:
        if self.probs.shape[-1] != n_actions or (self.probs.dim() == 2
                                                 and self.probs.shape[0] != n_states):
            raise ModelError(f"Categorical prior has shape {tuple(self.probs.shape)}; the model "
                             f"has S = {n_states} states and A = {n_actions} actions")
        return self.probs.log().expand(n_states, n_actions)


class Boltzmann(Prior):
    """Boltzmann-rational actions, optionally a mixture over hypotheses ``g`` (e.g. goals):

        p(pi) = sum_g p(g) prod_s softmax_a(beta * q[g, s, :])[pi_s].

    With one hypothesis it is factorised. With several, the M-step is minorise-maximise
    (Jensen on the log-sum over g: goal responsibilities at the current policy, then a per-state
    argmax), run from the current policy and from each hypothesis' own best policy; the best
    result is kept, so the M-step never lowers ``sum_s Q[s, pi_s] + log p(pi)``.

    Args:
        q_values: (S, A) or (G, S, A) action values.
        beta: inverse temperature (0 = uniform, large = the greedy policy).
        weights: (G,) prior probabilities of the hypotheses; default uniform.
    """

    def __init__(self, q_values, beta: float = 1.0, weights=None):
        q = as_float64(q_values, "q_values")
        if q.dim() == 2:
            q = q[None]
        if q.dim() != 3 or not torch.isfinite(q).all():
            raise ModelError(f"q_values must be a finite (S, A) or (G, S, A) table, got shape "
                             f"{tuple(q.shape)}")
        if not (math.isfinite(beta) and beta >= 0):
            raise ModelError(f"beta must be a finite number >= 0, got {beta}")
        G = q.shape[0]
        if weights is None:
            weights = torch.full((G,), 1.0 / G, dtype=torch.float64)
        weights = probability_table(weights, "weights", ("hypothesis",))
        if weights.shape != (G,):
            raise ModelError(f"weights must have shape ({G},), got {tuple(weights.shape)}")
        self.beta = float(beta)
        self.q_values = q
        self.log_weights = weights.log()
        self.log_tables = torch.log_softmax(self.beta * q, dim=-1)  # (G, S, A)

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
        """(G,) p(g | pi): which goal (hypothesis) the policy serves."""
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


class GoalDirected(Boltzmann):
    """The agent heads for a goal: ``p(pi_s = a | g) ∝ exp(beta * Q*_g(s, a))``.

    ``Q*_g`` comes from value iteration with cost 1 per step until the goal state is reached
    (discount ``gamma``). Several candidate goals are marginalised with ``goal_probs``;
    :meth:`hypothesis_posterior` then says which goal a policy serves.

    Args:
        env: the environment.
        goals: a goal state or a sequence of candidate goal states.
        beta: inverse temperature (how rational the agent is).
        goal_probs: (G,) prior over the candidate goals; default uniform.
        gamma: discount of the planning problem.
    """

    def __init__(self, env, goals, beta: float = 1.0, goal_probs=None, gamma: float = 0.95):
        goals = [goals] if isinstance(goals, int) else [int(g) for g in goals]
        if not goals:
            raise ModelError("GoalDirected needs at least one candidate goal state")
        q_values = []
        for goal in goals:
            reward, terminal = goal_reward(env, goal)
            q_values.append(value_iteration(env, reward, terminal=terminal, gamma=gamma))
        super().__init__(torch.stack(q_values), beta, goal_probs)
        self.goals = goals


class Potts(Prior):
    """Smooth policies: ``p(pi) ∝ exp(beta * sum_{(i, j) in E} w_ij [pi_i == pi_j])``.

    Neighbouring states (an edge list, e.g. ``env.neighbors``, or a graph from coordinates via
    :meth:`from_coords`) tend to share their action. ``log_prob`` omits the normaliser
    ``log Z(beta)`` (a constant for MAP; :func:`inference.brute_force` normalises by
    enumeration). The M-step maximises the energy ``sum_s Q[s, pi_s] + log p(pi)`` with
    :func:`pgm.mrf.solve`: ``"expansion"`` (default: alpha-expansion, started from ICM, so never
    worse than it), ``"bp"`` (loopy max-product) or ``"icm"``.

    Args:
        neighbors: (E, 2) int edges between states.
        beta: coupling strength >= 0 (0 = Uniform).
        weights: (E,) non-negative edge weights; default 1.
        solver: "expansion", "bp" or "icm".
    """

    def __init__(self, neighbors, beta: float, weights=None, solver: str = "expansion"):
        edges = torch.as_tensor(neighbors)
        if edges.numel() == 0:
            edges = torch.zeros((0, 2), dtype=torch.long)
        if edges.dim() != 2 or edges.shape[1] != 2 or edges.is_floating_point():
            raise ModelError(f"neighbors must be an (E, 2) integer edge list, got shape "
                             f"{tuple(edges.shape)} and dtype {edges.dtype}")
        if weights is None:
            weights = torch.ones(len(edges), dtype=torch.float64)
        weights = as_float64(weights, "weights")
        if weights.shape != (len(edges),) or not torch.isfinite(weights).all() or \
                (weights < 0).any():
            raise ModelError(f"weights must be {len(edges)} finite non-negative numbers, one per "
                             f"edge")
        if not (math.isfinite(beta) and beta >= 0):
            raise ModelError(f"beta must be a finite number >= 0, got {beta}")
        if solver not in mrf.METHODS:
            raise ModelError(f"unknown Potts solver {solver!r}; choose one of {mrf.METHODS}")
        self.edges, self.weights, self.beta, self.solver = edges.long(), weights, float(beta), \
            solver

    @classmethod
    def from_coords(cls, coords, beta: float, *, length_scale: float = 1.0,
                    radius: float = 1.5, solver: str = "expansion") -> Potts:
        """Edges between states closer than ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
        coords = as_float64(coords, "coords")
        dist = torch.cdist(coords, coords)
        i, j = torch.triu_indices(len(coords), len(coords), offset=1)
        near = dist[i, j] <= radius
        edges = torch.stack([i[near], j[near]], -1)
        weights = torch.exp(-dist[i, j][near] ** 2 / (2 * length_scale**2))
        return cls(edges, beta, weights, solver)

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        if len(self.edges) and int(self.edges.max()) >= policies.shape[-1]:
            raise ModelError(f"the Potts graph refers to state {int(self.edges.max())} but the "
                             f"model has {policies.shape[-1]} states")
        same = policies[:, self.edges[:, 0]] == policies[:, self.edges[:, 1]]  # (N, E)
        return self.beta * (same.double() * self.weights).sum(-1)

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        return mrf.solve(Q, self.edges, self.weights, self.beta, init=current,
                         method=self.solver)

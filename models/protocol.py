"""The model protocol: everything :mod:`inference` needs from a model, and nothing more.

A *policy model* explains demonstrations by hidden states driven by a policy table. Its
parameter for inference is the **policy table** of shape :attr:`PolicyModel.policy_shape`
(``(S,)`` for one policy, ``(K, S)`` for K of them): integer actions (deterministic) or, with
a trailing action axis, probabilities ``(*policy_shape, A)`` (stochastic). Any other
parameters of the model (its initial distribution, mixture weights, a switching matrix,
dynamics) are the model's own, re-estimated by :meth:`PolicyModel.refit`.

Estimators use exactly these methods:

* :meth:`~PolicyModel.log_likelihood` ``(demos, policy) -> (B,)`` (raises ImpossibleData);
* :meth:`~PolicyModel.score` ``(demos, policies (N, *shape)) -> (N, B)``: batched exact
  log-likelihoods of candidate tables, ``-inf`` where a trajectory is impossible;
* :meth:`~PolicyModel.statistics` ``(demos, policy) -> Statistics``: the E-step;
* :meth:`~PolicyModel.refit` ``(stats) -> model``: the M-step of the model's own parameters;
* :meth:`~PolicyModel.simulate`, :meth:`~PolicyModel.describe`, :meth:`~PolicyModel.check`.

The M-step of the policy itself belongs to the prior (:mod:`models.priors`): it receives the
table ``Statistics.q`` (the expected complete-data log-likelihood of each action in each
state) for deterministic policies, or the expected action counts ``Statistics.action_counts``
for stochastic ones.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import torch
from torch import Tensor

from pgm.checks import integer
from pgm.errors import ModelError

from .demonstrations import Demonstrations
from .policies import action_probabilities, as_policy

__all__ = ["MAX_SIMULATED_STEPS", "PolicyModel", "Statistics", "simulation_size"]

#: The most time steps (trajectories x length) one ``simulate`` call draws: each step keeps a
#: state, an action and an observation (~24 bytes and more), so this caps it near 0.5-1 GB.
MAX_SIMULATED_STEPS = 2 * 10**7


def simulation_size(n_trajectories, length, seed) -> tuple[int, int, int]:
    """Validated ``(B, T, seed)`` of a ``simulate`` call: positive integers (numpy ones too,
    not bools), at most :data:`MAX_SIMULATED_STEPS` steps in all, and a seed in 0..2**63 - 1
    (None: a fresh random seed, returned)."""
    B = integer(n_trajectories, "n_trajectories", 1)
    T = integer(length, "length", 1)
    if B * T > MAX_SIMULATED_STEPS:
        raise ModelError(f"simulating {B} trajectories x {T} steps = {B * T:.3g} steps is more "
                         f"than {MAX_SIMULATED_STEPS:.0e} in one call (about 24 bytes a step); "
                         f"simulate in batches and concatenate, or use fewer steps")
    if seed is None:
        seed = int(torch.seed()) & (2**63 - 1)
    seed = integer(seed, "seed", 0, 2**63 - 1, hint="Pass None (a random seed) or a "
                   "non-negative int.")
    return B, T, seed


@dataclass(frozen=True)
class Statistics:
    """E-step statistics of a model under one policy table (what every M-step needs).

    Attributes:
        log_likelihood: ``sum_b log p(y_b | policy, model)`` (float).
        q: (*policy_shape, A) ``Q[..., s, a]``: the expected complete-data log-likelihood of
            the terms that depend on the action taken in state ``s``, were it ``a`` (for the
            Figure 3.1 model ``Q[s, a] = sum_j N[s, j] log T[a, s, j]``); the hard M-step
            maximises ``sum_s Q[s, pi_s] + log p(pi)``.
        action_counts: (*policy_shape, A) expected number of times action ``a`` was taken in
            ``s`` given the data and the current (stochastic or deterministic) table; the
            stochastic M-step is ``pi[s] ∝ action_counts[s] + alpha - 1``.
        counts: the model's own sufficient statistics by name (e.g. ``"transitions"`` (S, K)
            on the successor table, ``"initial"`` (S,)), read by :meth:`PolicyModel.refit`.
    """

    log_likelihood: float
    q: Tensor
    action_counts: Tensor
    counts: dict[str, Tensor] = field(default_factory=dict)

    @property
    def departures(self) -> Tensor:
        """(*policy_shape,) expected number of informative steps taken from each state."""
        return self.action_counts.sum(-1)

    @property
    def transition_counts(self) -> Tensor:
        """The expected transition counts (``counts["transitions"]``)."""
        return self.counts["transitions"]

    @property
    def initial_counts(self) -> Tensor:
        """The expected initial-state counts (``counts["initial"]``)."""
        return self.counts["initial"]


class PolicyModel(ABC):
    """Base class of models that :mod:`inference` can fit (module docstring).

    Subclasses set :attr:`n_states`, :attr:`n_actions` and (for several policies)
    :attr:`n_policies`, and implement the abstract methods.
    """

    n_states: int
    n_actions: int
    #: K, the number of policies the model's table holds (1: an (S,) table).
    n_policies: int = 1

    @property
    def policy_shape(self) -> tuple[int, ...]:
        """``(S,)`` for one policy, ``(K, S)`` for K policies."""
        S = self.n_states
        return (S,) if self.n_policies == 1 else (self.n_policies, S)

    # ------------------------------------------------------------------ policies
    def action_table(self, policy) -> Tensor:
        """The (*policy_shape, A) float64 table ``p(a | s)`` of a deterministic or stochastic
        policy table (validated: shape, action range, rows summing to one)."""
        if self.n_policies == 1:
            return action_probabilities(policy, self.n_states, self.n_actions)
        policy = as_policy(policy)
        K, S, A = self.n_policies, self.n_states, self.n_actions
        if policy.dim() not in (2, 3) or policy.shape[:2] != (K, S):
            raise ModelError(f"{type(self).__name__} needs a policy table of shape (K, S) = "
                             f"({K}, {S}) (deterministic) or (K, S, A) = ({K}, {S}, {A}) "
                             f"(stochastic), got {tuple(policy.shape)}")
        tables = []
        for k in range(K):
            try:
                tables.append(action_probabilities(policy[k], S, A))
            except ModelError as exc:
                raise ModelError(f"policy {k} of {K}: {exc}") from exc
        return torch.stack(tables)

    def action_tables(self, policies) -> Tensor:
        """(N, *policy_shape, A) tables of N candidates (deterministic ones checked at once)."""
        policies = as_policy(policies)
        shape, A = self.policy_shape, self.n_actions
        if policies.is_floating_point() or policies.dtype == torch.bool \
                or policies.shape[1:] != shape:
            return torch.stack([self.action_table(p) for p in policies]) if len(policies) \
                else torch.empty(0, *shape, A, dtype=torch.float64)
        bad = (policies < 0) | (policies >= A)
        if bad.any():
            n, *where = (int(i) for i in bad.nonzero()[0])
            raise ModelError(f"candidate {n}: entry {tuple(where)} = "
                             f"{int(policies[(n, *where)])} is not an action (0..{A - 1})")
        return torch.nn.functional.one_hot(policies.long(), A).to(torch.float64)

    def is_stochastic(self, policy) -> bool:
        """Whether ``policy`` is a probability table (a trailing action axis)."""
        return as_policy(policy).dim() == len(self.policy_shape) + 1

    # ------------------------------------------------------------------ the protocol
    @abstractmethod
    def check(self, demos: Demonstrations) -> None:
        """Raise ModelError if ``demos`` do not fit this model (kind, range, per trajectory)."""

    @abstractmethod
    def log_likelihood(self, demos: Demonstrations, policy) -> Tensor:
        """(B,) ``log p(y_b | policy)``; ImpossibleData names a zero-probability trajectory."""

    @abstractmethod
    def score(self, demos: Demonstrations, policies: Tensor) -> Tensor:
        """(N, B) ``log p(y_b | policies[n])`` of N candidate tables, -inf where impossible."""

    @abstractmethod
    def statistics(self, demos: Demonstrations, policy, *, engine: str = "chain") -> Statistics:
        """The E-step under ``policy``: :class:`Statistics`."""

    def refit(self, stats: Statistics, *, learn_initial: bool = False) -> PolicyModel:
        """The model with its own learned parameters re-estimated from ``stats`` (the M-step
        of everything but the policy); ``self`` when it learns nothing."""
        return self

    @abstractmethod
    def simulate(self, policy, n_trajectories: int, length: int,
                 seed: int | None = None) -> Demonstrations:
        """Draw demonstrations (with true states and actions) from the model."""

    @abstractmethod
    def describe(self) -> dict:
        """A JSON-able description that :func:`models.model_from_description` rebuilds."""

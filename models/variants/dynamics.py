"""Learned dynamics: environment parameters estimated jointly with the policy.

A :class:`Dynamics` is a differentiable family of transition tables ``T(theta)`` (A, S, S)
(:class:`SlipDynamics`: a grid world's slip). :class:`LearnedDynamics` is the Figure 3.1
network on ``T(theta)`` whose EM also re-estimates ``theta``. After each E-step at
``(pi, theta)`` it maximises the expected complete-data log-likelihood of the moves,

    theta' = argmax_theta sum_{a, s, s'} M[a, s, s'] log T(theta)[a, s, s'],
    M[a, s, s'] = pi[s, a] T[a, s, s'] N[s, s'] / P_pi[s, s']   (expected (s, a, s') counts),

by L-BFGS-B within the dynamics' bounds with autograd gradients (kept only if it gains), and
reports the policy's ``Q[s, a] = sum_j N[s, j] log T(theta')[a, s, j]`` at ``theta'``. So the
policy's M-step maximises over actions at the new dynamics: ``Q(pi', theta') >= Q(pi,
theta') >= Q(pi, theta)``, and EM's objective cannot decrease. EM keeps zeros: a transition
impossible under the starting ``theta`` gets no counts, so start inside the bounds.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod

import numpy as np
import torch
from scipy.optimize import minimize
from torch import Tensor

import pgm
from pgm.checks import as_float64
from pgm.errors import ModelError

from ..chains import ChainModel
from ..demonstrations import Demonstrations
from ..environments import Environment, GridWorld, environment_from_description
from ..observations import observation_from_description
from ..policies import policy_successor_probs
from ..protocol import Statistics
from ..recognition import PolicyRecognition
from ..registry import build, register
from .product import share_evidence

__all__ = ["Dynamics", "LearnedDynamics", "SlipDynamics"]


class Dynamics(ABC):
    """A differentiable family ``theta (P,) -> T(theta) (A, S, S)`` of transition tables.

    Subclasses set :attr:`bounds` (P (low, high) pairs) and implement :meth:`transitions`
    (torch operations, so that autograd differentiates it) and :meth:`describe`; register them
    with ``models.registry.register("dynamics", kind)`` (and ``from_description``) to save
    them in files.
    """

    bounds: tuple[tuple[float, float], ...]

    @property
    def n_params(self) -> int:
        return len(self.bounds)

    @abstractmethod
    def transitions(self, theta: Tensor) -> Tensor:
        """(A, S, S) ``T(theta)[a, s, s']``, rows summing to one, differentiable in theta."""

    @abstractmethod
    def describe(self) -> dict:
        """A JSON-able ``{"kind": ..., ...}`` (a registered ``"dynamics"`` kind)."""

    def environment(self, theta: Tensor) -> Environment:
        """The environment at ``theta`` (default: ``Environment(T(theta))``)."""
        return Environment(self.transitions(theta).detach())

    def start(self) -> Tensor:
        """The (P,) parameters EM starts from by default (the middle of the bounds)."""
        return torch.tensor([(lo + hi) / 2 for lo, hi in self.bounds], dtype=torch.float64)

    def check_theta(self, theta) -> Tensor:
        """``theta`` as a (P,) float64 tensor inside the bounds (ModelError otherwise)."""
        theta = as_float64(theta, f"the parameters of {type(self).__name__}").reshape(-1)
        if theta.shape != (self.n_params,):
            raise ModelError(f"{type(self).__name__} has {self.n_params} parameters, got "
                             f"{theta.numel()}")
        for i, (x, (lo, hi)) in enumerate(zip(theta.tolist(), self.bounds, strict=True)):
            if not lo <= x <= hi:
                raise ModelError(f"parameter {i} of {type(self).__name__} is {x}, outside its "
                                 f"bounds [{lo}, {hi}]")
        return theta


@register("dynamics", "slip")
class SlipDynamics(Dynamics):
    """A grid world's slip as the parameter: ``T(slip)[a] = (1 - slip) T0[a] + slip / (A - 1)
    sum_{b != a} T0[b]``, with ``T0`` the intended moves (the grid's own slip is ignored).

    Args:
        grid: the :class:`~models.GridWorld` (its size, walls and stay action).
    """

    bounds = ((0.0, 1.0 - 1e-9),)

    def __init__(self, grid: GridWorld):
        if not isinstance(grid, GridWorld):
            raise ModelError(f"SlipDynamics needs a GridWorld, got {type(grid).__name__}")
        self.grid = GridWorld(grid.height, grid.width, walls=grid.walls, stay=grid.stay)
        self._intended = self.grid.transitions

    def transitions(self, theta: Tensor) -> Tensor:
        slip, t0 = theta.reshape(-1)[0], self._intended
        return (1 - slip) * t0 + slip / (len(t0) - 1) * (t0.sum(0, keepdim=True) - t0)

    def environment(self, theta: Tensor) -> GridWorld:
        g = self.grid
        return GridWorld(g.height, g.width, walls=g.walls, slip=float(theta.reshape(-1)[0]),
                         stay=g.stay)

    def start(self) -> Tensor:
        """Slip 0.1."""
        return torch.tensor([0.1], dtype=torch.float64)

    def describe(self) -> dict:
        return {"kind": "slip", "environment": self.grid.describe()}

    @classmethod
    def from_description(cls, description: dict) -> SlipDynamics:
        if "environment" not in description:
            raise ModelError("the 'slip' dynamics description lacks the 'environment' key")
        return cls(environment_from_description(description["environment"]))


@register("model", "learned_dynamics")
class LearnedDynamics(ChainModel):
    """The Figure 3.1 network on ``T(theta)`` with ``theta`` learned by EM (module docstring).

    Args:
        dynamics: a :class:`Dynamics` (e.g. ``SlipDynamics(grid)``).
        observation: an observation model over the dynamics' states.
        theta: (P,) starting (or fixed) parameters; default ``dynamics.start()``.
        initial: (S,) first-state probabilities (default uniform).
        learn: re-estimate ``theta`` in EM (False: a fixed environment).
    """

    def __init__(self, dynamics: Dynamics, observation, theta=None, initial=None, *,
                 learn: bool = True):
        if not isinstance(dynamics, Dynamics):
            raise ModelError(f"dynamics must be a models.Dynamics (e.g. SlipDynamics), got "
                             f"{type(dynamics).__name__}")
        self.dynamics, self.learn = dynamics, bool(learn)
        self.theta = dynamics.check_theta(dynamics.start() if theta is None else theta)
        self.base = PolicyRecognition(dynamics.environment(self.theta), observation, initial)

    env = property(lambda self: self.base.env)
    observation = property(lambda self: self.base.observation)
    initial = property(lambda self: self.base.initial)
    n_states = property(lambda self: self.base.n_states)
    n_actions = property(lambda self: self.base.n_actions)
    n_hidden = property(lambda self: self.base.n_hidden)

    def check(self, demos: Demonstrations) -> None:
        self.base.check(demos)

    def chain_evidence(self, demos):
        return self.base.chain_evidence(demos)

    def sparse_chain_evidence(self, demos):
        return self.base.sparse_chain_evidence(demos)

    def chain_initial(self, table):
        return self.base.chain_initial(table)

    def chain_transitions(self, table):
        return self.base.chain_transitions(table)

    def chain_transitions_many(self, tables):
        return self.base.chain_transitions_many(tables)

    def project(self, counts: pgm.Counts, table: Tensor) -> Statistics:
        return self.base.project(counts, table)

    def pyro_model(self, demos, policy, **tilts) -> None:
        """The Figure 3.1 program at the current ``theta`` (``PolicyRecognition.pyro_model``)."""
        self.base.pyro_model(demos, policy, **tilts)

    # ------------------------------------------------------------------ EM
    def statistics(self, demos: Demonstrations, policy, *, engine: str = "chain") -> Statistics:
        """The E-step at ``(policy, theta)``; when learning, ``counts["theta"]`` holds
        ``theta'`` and ``q`` is evaluated at it (module docstring)."""
        stats = super().statistics(demos, policy, engine=engine)
        if not self.learn:
            return stats
        table = self.action_table(policy)
        index, succ = self.env.successor_table()
        n = stats.transition_counts
        ratio = torch.where(n > 0, n / policy_successor_probs(succ, table).clamp(min=1e-300), 0)
        moves = table.T[:, :, None] * succ * ratio[None]  # (A, S, K) expected (a, s, s') counts
        theta = self._maximise(moves, index)
        at = self.dynamics.transitions(theta).detach().gather(2, index.expand(len(succ), -1, -1))
        q = torch.xlogy(n.unsqueeze(0), at).sum(-1).T
        return dataclasses.replace(stats, q=q, counts={**stats.counts, "theta": theta})

    def _maximise(self, moves: Tensor, index: Tensor) -> Tensor:
        """``argmax_theta sum M log T(theta)`` on the successor table, from ``self.theta``."""
        A = len(moves)

        def value(theta: Tensor) -> Tensor:
            t = self.dynamics.transitions(theta).gather(2, index.expand(A, -1, -1))
            return torch.xlogy(moves, t).sum()

        def negative(x: np.ndarray):
            theta = torch.tensor(x, dtype=torch.float64, requires_grad=True)
            v = value(theta)
            if not torch.isfinite(v):
                return 1e300, np.zeros_like(x)
            (g,) = torch.autograd.grad(v, theta)
            return -float(v.detach()), -g.numpy()

        found = minimize(negative, self.theta.numpy(), jac=True, method="L-BFGS-B",
                         bounds=self.dynamics.bounds,
                         options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 200})
        new = torch.tensor(np.clip(found.x, *np.array(self.dynamics.bounds).T),
                           dtype=torch.float64)
        with torch.no_grad():
            return new if value(new) > value(self.theta) else self.theta

    def refit(self, stats: Statistics, *, learn_initial: bool = False) -> LearnedDynamics:
        """The model at ``theta'`` (if learned) and with the normalised expected initial
        counts (if ``learn_initial``); ``self`` when nothing changes."""
        theta = stats.counts.get("theta", self.theta) if self.learn else self.theta
        if not learn_initial and torch.equal(theta, self.theta):
            return self
        initial = stats.initial_counts / stats.initial_counts.sum() if learn_initial \
            else self.initial
        model = LearnedDynamics(self.dynamics, self.observation, theta, initial,
                                learn=self.learn)
        return share_evidence(model, self)

    # ------------------------------------------------------------------ simulation, files
    def simulate(self, policy, n_trajectories: int, length: int,
                 seed: int | None = None) -> Demonstrations:
        """Trajectories of the Figure 3.1 network at the current ``theta``."""
        demos = self.base.simulate(policy, n_trajectories, length, seed)
        demos.meta["model"] = self.describe()
        return demos

    def describe(self) -> dict:
        return {"kind": "learned_dynamics", "dynamics": self.dynamics.describe(),
                "observation": self.observation.describe(), "theta": self.theta.tolist(),
                "initial": self.initial.tolist(), "learn": self.learn}

    @classmethod
    def from_description(cls, description: dict) -> LearnedDynamics:
        for key in ("dynamics", "observation", "theta"):
            if key not in description:
                raise ModelError(f"incomplete 'learned_dynamics' model description: missing "
                                 f"the {key!r} key")
        dynamics = build("dynamics", description["dynamics"])
        theta = dynamics.check_theta(description["theta"])
        obs = observation_from_description(description["observation"],
                                           dynamics.environment(theta))
        return cls(dynamics, obs, theta, description.get("initial"),
                   learn=description.get("learn", True))

    def __repr__(self) -> str:
        return (f"LearnedDynamics({type(self.dynamics).__name__}, theta="
                f"{[round(x, 6) for x in self.theta.tolist()]}, learn={self.learn})")

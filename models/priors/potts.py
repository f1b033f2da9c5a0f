"""The Potts (MRF) smoothness prior: neighbouring states tend to share their action."""

from __future__ import annotations

import torch
from torch import Tensor

import pgm.mrf as mrf
from pgm.errors import ModelError

from ..registry import register
from .base import Prior
from .factorised import _field
from .graph import coord_graph, potts_graph
from .normalisers import LogNormaliser, potts_log_normaliser

__all__ = ["Potts"]


@register("prior", "potts")
class Potts(Prior):
    """Smooth policies: ``p(pi) ∝ exp(beta * sum_{(i, j) in E} w_ij [pi_i == pi_j])``.

    Neighbouring states (an edge list, e.g. ``env.neighbors``, or a graph from coordinates via
    :meth:`from_coords`) tend to share their action. ``log_prob`` is normalised (DESIGN
    convention 8): it subtracts ``log Z(beta)`` (:meth:`log_normaliser`), exact per connected
    component of the graph (enumeration or variable elimination within
    :data:`~models.priors.normalisers.EXACT_BUDGET` table entries), otherwise estimated by
    AIS on the prior alone (deterministic seed, cached per ``(S, A)``;
    :meth:`normaliser_estimated` says which); a constant for MAP. The M-step maximises the
    energy ``sum_s Q[s, pi_s] + log p(pi)`` with
    :func:`pgm.mrf.solve`: ``"expansion"`` (default: alpha-expansion, started from ICM, so never
    worse than it), ``"bp"`` (loopy max-product) or ``"icm"``.

    Args:
        neighbors: (E, 2) int edges between two different states (indices >= 0).
        beta: coupling strength >= 0 (0 = Uniform); ``beta * sum(weights)``, the largest
            ``log p(pi)``, may not exceed :data:`~models.priors.base.MAX_LOG_PROB`.
        weights: (E,) non-negative edge weights; default 1.
        solver: "expansion", "bp" or "icm".
    """

    def __init__(self, neighbors, beta: float, weights=None, solver: str = "expansion"):
        edges, weights, beta = potts_graph(neighbors, weights, beta)
        if solver not in mrf.METHODS:
            raise ModelError(f"unknown Potts solver {solver!r}; choose one of {mrf.METHODS}")
        self.edges, self.weights = torch.as_tensor(edges), torch.as_tensor(weights)
        self.beta, self.solver = beta, solver
        self._log_z: dict[tuple[int, int], LogNormaliser] = {}

    def describe(self) -> dict:
        return {"kind": "potts", "beta": self.beta, "edges": self.edges.tolist(),
                "weights": self.weights.tolist(), "solver": self.solver}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Potts:
        return cls(_field(description, "edges"), _field(description, "beta"),
                   description.get("weights"), description.get("solver", "expansion"))

    def __repr__(self) -> str:
        return f"Potts(beta={self.beta}, edges={len(self.edges)}, solver={self.solver!r})"

    @classmethod
    def from_coords(cls, coords, beta: float, *, length_scale: float = 1.0,
                    radius: float = 1.5, solver: str = "expansion") -> Potts:
        """Edges between states closer than ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
        edges, weights = coord_graph(coords, length_scale, radius)
        return cls(edges, beta, weights, solver)

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        if len(self.edges) and int(self.edges.max()) >= policies.shape[-1]:
            raise ModelError(f"the Potts graph refers to state {int(self.edges.max())} but the "
                             f"model has {policies.shape[-1]} states")
        same = policies[:, self.edges[:, 0]] == policies[:, self.edges[:, 1]]  # (N, E)
        log_z = self.normaliser(policies.shape[-1], n_actions).value
        return self.beta * (same.double() * self.weights).sum(-1) - log_z

    def normaliser(self, n_states: int, n_actions: int) -> LogNormaliser:
        """``log Z(beta)`` over the ``A^S`` policies, with its standard error and whether it
        was estimated (cached per ``(S, A)``)."""
        key = (int(n_states), int(n_actions))
        if key not in self._log_z:
            self._log_z[key] = potts_log_normaliser(self.edges.numpy(), self.weights.numpy(),
                                                    self.beta, *key)
        return self._log_z[key]

    def log_normaliser(self, n_states: int, n_actions: int) -> float:
        """``log Z(beta) = log sum_pi exp(beta * sum_e w_e [pi_i == pi_j])``."""
        return self.normaliser(n_states, n_actions).value

    def normaliser_estimated(self, n_states: int, n_actions: int) -> bool:
        """Whether ``log Z`` for ``(S, A)`` is an AIS estimate (else exact)."""
        return self.normaliser(n_states, n_actions).estimated

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        return float(self.log_prob_many(torch.as_tensor(policy)[None], n_actions)[0])

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        return mrf.solve(Q, self.edges, self.weights, self.beta, init=current,
                         method=self.solver)

"""Clustered controllers: states share stochastic local controllers (Šošić et al., TPAMI 2018).

Generative story (a prior over stochastic (S, A) tables with latent cluster assignments)::

    z ~ partition prior (FinitePartition(K), CRP(alpha) or DistanceCRP over the states)
    theta_k ~ Dirichlet(alpha_c),  one controller per cluster k
    pi[s, :] = theta[z_s, :]

so ``log p(pi, z) = log p(z) + sum_k log Dirichlet(theta_k | alpha_c)`` where ``theta`` is read
off ``pi`` at each cluster's states. The Bayesian, stochastic counterpart of the deterministic
MAP priors ``Regions`` / ``RegionsCRP``: ``inference.sample_posterior`` samples assignments,
controllers and states by Gibbs (``method="clustered"``); with a ddCRP the latent state is the
link vector ``c`` and ``log p(z)`` is ``log p(c)``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from pgm.checks import as_float64
from pgm.errors import ModelError

from ..registry import register
from .base import Prior
from .partitions import CRP, DistanceCRP, FinitePartition, partition_from_description

__all__ = ["ClusteredControllers"]


@register("prior", "clustered")
class ClusteredControllers(Prior):
    """Clustered stochastic controllers (module docstring).

    Args:
        partition: a :class:`FinitePartition`, :class:`CRP` or :class:`DistanceCRP`.
        alpha: the controllers' Dirichlet concentration: a number or an (A,) vector > 0.
    """

    stochastic = True
    clustered = True

    def __init__(self, partition, alpha=1.0):
        if not isinstance(partition, FinitePartition | CRP | DistanceCRP):
            raise ModelError(f"partition must be a FinitePartition, CRP or DistanceCRP, got "
                             f"{type(partition).__name__}")
        alpha = as_float64(alpha, "controller concentration alpha")
        if alpha.dim() > 1 or not bool((torch.isfinite(alpha) & (alpha > 0)).all()):
            raise ModelError("the controllers' alpha must be a number or an (A,) vector of "
                             "finite values > 0")
        self.partition, self.alpha = partition, alpha

    def __repr__(self) -> str:
        return f"ClusteredControllers({self.partition.describe()['kind']}, alpha={self.alpha})"

    def describe(self) -> dict:
        return {"kind": "clustered", "partition": self.partition.describe(),
                "alpha": self.alpha.tolist()}

    @classmethod
    def from_description(cls, description: dict, env=None) -> ClusteredControllers:
        return cls(partition_from_description(description.get("partition")),
                   description.get("alpha", 1.0))

    def concentration(self, n_actions: int) -> Tensor:
        """(A,) the controllers' concentrations."""
        if self.alpha.dim() == 1 and len(self.alpha) != n_actions:
            raise ModelError(f"the controllers' alpha has {len(self.alpha)} entries; the model "
                             f"has A = {n_actions} actions")
        return self.alpha.expand(n_actions)

    def log_partition(self, latent) -> float:
        """``log p(z)`` of labels (S,) (or ``log p(c)`` of ddCRP links (S,))."""
        if isinstance(self.partition, DistanceCRP):
            return self.partition.log_prob_links(latent)
        return self.partition.log_prob(latent)

    def log_joint(self, policy: Tensor, state, n_actions: int) -> float:
        """``log p(pi, z)`` with ``state`` = (labels (S,), latent) where latent is the labels
        or the ddCRP links; -inf if ``pi`` differs within a cluster."""
        labels, latent = state
        labels = torch.as_tensor(labels)
        table = torch.as_tensor(policy, dtype=torch.float64)
        alpha = self.concentration(n_actions)
        total = self.log_partition(np.asarray(latent))
        for k in labels.unique().tolist():
            rows = table[labels == k]
            if not torch.allclose(rows, rows[:1].expand_as(rows), atol=1e-12, rtol=0):
                return -math.inf
            theta = rows[0]
            total += float(torch.lgamma(alpha.sum()) - torch.lgamma(alpha).sum()
                           + torch.xlogy(alpha - 1, theta).sum())
        return total

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        raise ModelError("ClusteredControllers has latent cluster assignments: use "
                         "log_joint(policy, (labels, latent), n_actions), or sample the "
                         "posterior with inference.sample_posterior")

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        raise ModelError("inference.em cannot fit ClusteredControllers (its clusters are "
                         "sampled, not maximised): use inference.sample_posterior(model, demos, "
                         "prior), whose samples carry labels and a co-clustering matrix")

    def sample(self, n_states: int, n_actions: int, rng: np.random.Generator):
        """(pi (S, A), labels (S,)) drawn from the prior."""
        from .partitions import canonical, components

        p = self.partition
        if isinstance(p, DistanceCRP):
            labels = components(p.sample_links(rng))
        else:
            labels = np.zeros(n_states, dtype=np.int64)
            for s in range(1, n_states):
                sizes = np.bincount(labels[:s])
                log_w, new = p.predictive(sizes[sizes > 0])
                w = np.exp(np.append(log_w, new) - max(log_w.max(), new))
                labels[s] = rng.choice(len(w), p=w / w.sum())
            labels = canonical(labels)
        alpha = self.concentration(n_actions).numpy()
        theta = rng.dirichlet(alpha, size=int(labels.max()) + 1)
        return torch.from_numpy(theta[labels]), torch.from_numpy(labels)

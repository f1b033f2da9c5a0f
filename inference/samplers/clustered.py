"""Gibbs sampling of clustered controllers (:class:`models.priors.ClusteredControllers`).

One sweep, given the table ``pi = theta[z]``:

1. states and actions ``x ~ p(x | y, pi)`` by forward-filter backward-sample (the action counts
   ``n`` (S, A));
2. the partition given ``n`` with the controllers integrated out, one state at a time, scoring
   clusters by the Dirichlet-multinomial marginal ``M(N) = B(alpha + N) / B(alpha)`` of their
   pooled counts:
   * exchangeable priors (finite K, CRP): ``p(z_s = k | ...) ∝ w_k M(N_k + n_s) / M(N_k)``,
     a new cluster ``∝ w_new M(n_s)`` (:meth:`~models.priors.partitions.CRP.predictive`);
   * ddCRP: the link ``c_s`` (Blei & Frazier 2011): with ``c_s`` removed, ``s``'s component
     ``C``; linking to ``j`` in another component ``D`` scores ``f(d_sj) M(N_C + N_D) / (M(N_C)
     M(N_D))``, within ``C`` just ``f(d_sj)`` (``alpha`` for ``j = s``);
3. ``theta_k ~ Dirichlet(alpha + N_k)`` per cluster.

The recorded conditional of each state is its cluster's predictive ``(alpha + N_k) / sum``
(the Rao-Blackwellised ``E[pi_s | y]``). :func:`adjusted_rand_index` and
:func:`point_partition` (Dahl's least-squares partition) summarise partitions.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components
from scipy.special import gammaln

from models.priors.partitions import DistanceCRP, canonical, components
from pgm.errors import ModelError

from .chains import _dirichlet, _Paths, _require

__all__ = ["ClusteredChain", "adjusted_rand_index", "point_partition"]


def log_marginal(counts: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(..., ) ``log B(alpha + N) / B(alpha)`` of pooled action counts (..., A)."""
    return (gammaln(alpha.sum()) - gammaln(alpha.sum() + counts.sum(-1))
            + (gammaln(alpha + counts) - gammaln(alpha)).sum(-1))


def _choice(rng, log_w: np.ndarray) -> int:
    p = np.exp(log_w - log_w.max())
    return int(np.searchsorted(np.cumsum(p), rng.random() * p.sum(), side="right").clip(
        max=len(p) - 1))


class ClusteredChain:
    """The Gibbs chain of clustered controllers (module docstring)."""

    def __init__(self, model, demos, prior, generator, rng):
        _require(model, "clustered")
        self.model, self.prior, self.rng = model, prior, rng
        self.paths = _Paths(model, demos, rng)
        self.alpha = prior.concentration(model.n_actions).numpy()
        self.ddcrp = isinstance(prior.partition, DistanceCRP)
        if self.ddcrp and prior.partition.n_states != model.n_states:
            raise ModelError(f"the ddCRP is over {prior.partition.n_states} states; the model "
                             f"has {model.n_states}")
        for _ in range(20):  # a prior draw under which the data are possible
            table, labels = prior.sample(model.n_states, model.n_actions, rng)
            if torch.isfinite(model.score(demos, table[None])).all():
                break
        self.labels = labels.numpy().copy()
        self.links = prior.partition.sample_links(rng) if self.ddcrp else None
        if self.ddcrp:
            self.labels = components(self.links)
        self.theta = _dirichlet(rng, np.broadcast_to(self.alpha, (self.labels.max() + 1,
                                                                  len(self.alpha))).copy())

    # ------------------------------------------------------------------ partition moves
    def _exchangeable(self, n: np.ndarray) -> None:
        z, alpha, part = self.labels, self.alpha, self.prior.partition
        for s in range(len(z)):
            z[s] = -1
            keep = z >= 0
            z[keep] = canonical(z[keep])
            K = int(z[keep].max()) + 1 if keep.any() else 0
            pooled = np.zeros((K, len(alpha)))
            np.add.at(pooled, z[keep], n[keep])
            log_w, new = part.predictive(np.bincount(z[keep], minlength=K).astype(np.float64))
            scores = np.append(log_w + log_marginal(pooled + n[s], alpha)
                               - log_marginal(pooled, alpha),
                               new + log_marginal(n[s], alpha))
            z[s] = _choice(self.rng, scores)
        self.labels = canonical(z)

    def _links(self, n: np.ndarray) -> None:
        log_f = self.prior.partition.link_weights()
        c, alpha = self.links, self.alpha
        S = len(c)
        for s in range(S):
            c[s] = s
            graph = csr_array((np.ones(S), (np.arange(S), c)), shape=(S, S))
            _, comp = connected_components(graph, directed=False)
            pooled = np.zeros((comp.max() + 1, len(alpha)))
            np.add.at(pooled, comp, n)
            own = comp[s]
            m = log_marginal(pooled, alpha)
            merge = log_marginal(pooled + pooled[own], alpha) - m - m[own]
            merge[own] = 0.0
            c[s] = _choice(self.rng, log_f[s] + merge[comp])
        self.labels = components(c)

    # ------------------------------------------------------------------ the sweep
    def step(self):
        labels, table = self.labels.copy(), self.theta[self.labels]
        ll, n, _, _ = self.paths.draw(table)
        self.log_prior = self._log_prior(table, labels)
        (self._links if self.ddcrp else self._exchangeable)(n)
        z = self.labels
        pooled = np.zeros((z.max() + 1, len(self.alpha)))
        np.add.at(pooled, z, n)
        post = self.alpha + pooled
        self.theta = _dirichlet(self.rng, post)
        mean = (post / post.sum(-1, keepdims=True))[z]
        self._current = torch.from_numpy(labels)
        return torch.from_numpy(table.copy()), ll, torch.from_numpy(mean)

    @property
    def labels_drawn(self) -> torch.Tensor:
        """The labels of the last recorded draw (those of the table ``step`` returned)."""
        return self._current

    def _log_prior(self, table, labels) -> float:
        latent = self.links if self.ddcrp else labels
        return self.prior.log_joint(torch.from_numpy(table), (labels, latent.copy()),
                                    len(self.alpha))


def adjusted_rand_index(a, b) -> float:
    """The adjusted Rand index of two labelings (S,) (1: the same partition; ~0: chance)."""
    a, b = np.asarray(a).reshape(-1), np.asarray(b).reshape(-1)
    if a.shape != b.shape:
        raise ModelError(f"labelings differ in length: {a.shape} and {b.shape}")
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1))
    np.add.at(table, (ia, ib), 1)

    def pairs(x):
        return (x * (x - 1) / 2).sum()

    index, rows, cols = pairs(table), pairs(table.sum(1)), pairs(table.sum(0))
    expected = rows * cols / max(pairs(np.array([len(a)])), 1)
    top = (rows + cols) / 2
    return 1.0 if top == expected else float((index - expected) / (top - expected))


def point_partition(labels, co_clustering) -> torch.Tensor:
    """Dahl's least-squares partition: the sampled labeling (N, S) closest to the posterior
    co-clustering matrix (S, S) in squared error."""
    z = torch.as_tensor(labels).reshape(-1, torch.as_tensor(labels).shape[-1])
    loss = ((z[:, :, None] == z[:, None, :]).double() - co_clustering).pow(2).sum((1, 2))
    return torch.from_numpy(canonical(z[int(loss.argmin())].numpy()))


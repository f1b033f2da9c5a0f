"""Priors over partitions of the states, for clustered controllers (:mod:`.clustered`).

* :class:`FinitePartition` ``(K, gamma)``: labels ``z_s ~ Categorical(w)``, ``w ~ Dirichlet(gamma
  / K)``, with ``w`` integrated out: ``p(z) = Gamma(gamma) / Gamma(gamma + S) prod_k
  Gamma(gamma / K + n_k) / Gamma(gamma / K)``;
* :class:`CRP` ``(alpha)``: the Chinese restaurant process, ``p(partition) = alpha^K
  Gamma(alpha) / Gamma(alpha + S) prod_k Gamma(n_k)``;
* :class:`DistanceCRP` ``(distances, alpha, scale)``: the distance-dependent CRP (Blei &
  Frazier 2011): each state ``s`` links to a state ``c_s`` with ``p(c_s = j) ∝ f(d_sj)`` for
  ``j != s`` and ``∝ alpha`` for ``j = s``; clusters are the connected components of the links.
  Decay (our choice): ``f(d) = exp(-(d - 1) / scale)`` on the environment's **shortest-path
  (hop) distances** (so walls separate clusters, and a neighbour at distance 1 has weight 1),
  ``f = 0`` beyond ``max_distance`` or between unconnected states. Small ``scale``: links go
  to neighbours only, so clusters are spatially contiguous.

The first two are *exchangeable* (a conditional over existing clusters and a new one,
:meth:`predictive`); the ddCRP is sampled through its links (:meth:`DistanceCRP.link_weights`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components, shortest_path
from scipy.special import gammaln, logsumexp

from pgm.checks import real_number
from pgm.errors import ModelError

__all__ = ["CRP", "DistanceCRP", "FinitePartition", "components", "partition_from_description"]


def _sizes(labels) -> np.ndarray:
    return np.unique(np.asarray(labels), return_counts=True)[1]


class FinitePartition:
    """At most K clusters with symmetric Dirichlet(gamma / K) weights (module docstring)."""

    kind = "finite"

    def __init__(self, n_clusters: int, gamma: float = 1.0):
        if isinstance(n_clusters, bool) or not isinstance(n_clusters, int) or n_clusters < 1:
            raise ModelError(f"n_clusters must be a positive integer, got {n_clusters!r}")
        self.n_clusters = n_clusters
        self.gamma = real_number(gamma, "gamma", 0, open_low=True)

    def describe(self) -> dict:
        return {"kind": self.kind, "n_clusters": self.n_clusters, "gamma": self.gamma}

    def log_prob(self, labels) -> float:
        """``log p(partition)``: p(z) times the K! / (K - K_used)! labelings inducing it."""
        n = _sizes(labels)
        K, g = self.n_clusters, self.gamma
        if len(n) > K:
            return -math.inf
        lz = gammaln(g) - gammaln(g + n.sum()) + (gammaln(g / K + n) - gammaln(g / K)).sum()
        return float(lz + gammaln(K + 1) - gammaln(K - len(n) + 1))

    def predictive(self, sizes: np.ndarray) -> tuple[np.ndarray, float]:
        """(log weights of joining each existing cluster of ``sizes`` members, log weight of a
        new cluster (-inf when all K are used)), up to a common constant."""
        K, g = self.n_clusters, self.gamma
        new = math.log((K - len(sizes)) * g / K) if len(sizes) < K else -math.inf
        return np.log(sizes + g / K), new


class CRP:
    """The Chinese restaurant process with concentration ``alpha`` (module docstring)."""

    kind = "crp"

    def __init__(self, alpha: float = 1.0):
        self.alpha = real_number(alpha, "alpha", 0, open_low=True)

    def describe(self) -> dict:
        return {"kind": self.kind, "alpha": self.alpha}

    def log_prob(self, labels) -> float:
        n = _sizes(labels)
        a = self.alpha
        return float(len(n) * math.log(a) + gammaln(a) - gammaln(a + n.sum()) + gammaln(n).sum())

    def predictive(self, sizes: np.ndarray) -> tuple[np.ndarray, float]:
        return np.log(sizes.astype(np.float64)), math.log(self.alpha)


def components(links: np.ndarray) -> np.ndarray:
    """(S,) cluster labels (0.., in order of first appearance) of the link graph ``s -> c_s``."""
    S = len(links)
    graph = csr_array((np.ones(S), (np.arange(S), links)), shape=(S, S))
    _, labels = connected_components(graph, directed=False)
    return canonical(labels)


def canonical(labels) -> np.ndarray:
    """Labels renumbered 0, 1, ... in order of first appearance."""
    _, first, inverse = np.unique(np.asarray(labels), return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))
    return rank[inverse].astype(np.int64)


class DistanceCRP:
    """The distance-dependent CRP over states (module docstring).

    Args:
        distances: (S, S) non-negative distances (``inf``: never linked), e.g. from
            :meth:`from_env`.
        alpha: self-link weight > 0 (large: more clusters).
        scale: decay length > 0 of ``f(d) = exp(-(d - 1) / scale)``.
        max_distance: links only within this distance (default: any finite distance).
    """

    kind = "ddcrp"

    def __init__(self, distances, alpha: float = 1.0, scale: float = 1.0,
                 max_distance: float = math.inf):
        d = np.asarray(distances, dtype=np.float64)
        if d.ndim != 2 or d.shape[0] != d.shape[1] or np.isnan(d).any() or (d < 0).any():
            raise ModelError(f"distances must be a square (S, S) array of non-negative numbers "
                             f"(inf for never), got shape {d.shape}")
        self.distances = d
        self.alpha = real_number(alpha, "alpha", 0, open_low=True)
        self.scale = real_number(scale, "scale", 0, open_low=True)
        self.max_distance = float(max_distance)
        with np.errstate(over="ignore"):
            logf = -(d - 1.0) / self.scale
        logf = np.where(np.isfinite(d) & (d <= self.max_distance), logf, -np.inf)
        np.fill_diagonal(logf, math.log(self.alpha))
        self._log_w = logf

    @classmethod
    def from_env(cls, env, alpha: float = 1.0, scale: float = 1.0,
                 max_distance: float = math.inf) -> DistanceCRP:
        """Shortest-path (hop) distances on ``env.neighbors`` (walls respected)."""
        S = env.n_states
        e = np.asarray(env.neighbors, dtype=np.int64).reshape(-1, 2)
        graph = csr_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(S, S))
        return cls(shortest_path(graph, directed=False, unweighted=True), alpha, scale,
                   max_distance)

    def describe(self) -> dict:
        d = np.where(np.isfinite(self.distances), self.distances, -1.0)
        return {"kind": self.kind, "alpha": self.alpha, "scale": self.scale,
                "max_distance": None if math.isinf(self.max_distance) else self.max_distance,
                "distances": d.tolist()}

    @property
    def n_states(self) -> int:
        return len(self.distances)

    def link_weights(self) -> np.ndarray:
        """(S, S) ``log f(d_sj)`` (``log alpha`` on the diagonal; -inf: never)."""
        return self._log_w

    def log_prob_links(self, links) -> float:
        """``log p(c) = sum_s log w[s, c_s] - log sum_j w[s, j]``."""
        w = self._log_w
        c = np.asarray(links, dtype=np.int64)
        return float((w[np.arange(len(c)), c] - logsumexp(w, axis=1)).sum())

    def sample_links(self, rng: np.random.Generator) -> np.ndarray:
        p = np.exp(self._log_w - logsumexp(self._log_w, axis=1, keepdims=True))
        return np.array([rng.choice(len(p), p=row) for row in p], dtype=np.int64)


def partition_from_description(description: dict):
    """A partition prior from its ``describe()``."""
    kind = description.get("kind") if isinstance(description, dict) else None
    if kind == "finite":
        return FinitePartition(description["n_clusters"], description.get("gamma", 1.0))
    if kind == "crp":
        return CRP(description.get("alpha", 1.0))
    if kind == "ddcrp":
        d = np.asarray(description["distances"], dtype=np.float64)
        max_d = description.get("max_distance")
        return DistanceCRP(np.where(d < 0, np.inf, d), description.get("alpha", 1.0),
                           description.get("scale", 1.0), math.inf if max_d is None else max_d)
    raise ModelError(f"unknown partition prior {description!r:.80}; kinds: finite, crp, ddcrp")

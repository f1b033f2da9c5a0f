"""The RegionsCRP prior: regions with a Chinese-restaurant-process prior on the partition."""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components
from scipy.special import gammaln

from pgm.checks import real_number
from pgm.errors import ModelError

from ...registry import register
from ..factorised import _field
from ..graph import coord_graph
from .helpers import argmax_keep_np, beats, majority
from .model import Regions

__all__ = ["RegionsCRP"]


@register("prior", "regions_crp")
class RegionsCRP(Regions):
    """:class:`Regions` with an unknown number of regions: a CRP partition prior times Potts.

    ``log p(z) = beta * sum_e w_e [z_i == z_j] + log CRP_alpha(z)``, with the Chinese
    restaurant process probability of the partition of the states that ``z`` induces,
    ``log CRP(z) = K_used log alpha + sum_{k used} log Gamma(n_k) + log Gamma(alpha)
    - log Gamma(alpha + S)`` (``n_k`` states in region k; invariant to relabelling). Each
    opened region costs ``log alpha`` (small alpha: few regions) and large regions are favoured
    (rich get richer). Actions and exceptions as in :class:`Regions`; labels range over
    ``0..max_regions-1`` (default S, i.e. no cap), ``RegionState.actions`` has ``max_regions``
    entries (those of empty regions are arbitrary).

    The joint M-step is block-coordinate ascent of ``F`` (never decreasing: every proposal is
    scored exactly, CRP term included, and accepted only if it raises ``F``):

    * single-site moves of ``(z_s, pi_s)`` given ``c``: each state may move to any used region or
      open a fresh one (with its best action), by the exact change of ``F`` (Potts, CRP counts,
      emission), sequentially;
    * the best action per region jointly with pi (exact given ``z``, as in :class:`Regions`);
    * a :func:`pgm.mrf.solve` proposal over the used regions (Potts and emissions only, as in
      :class:`Regions`' step 1; kept if the full ``F`` rises);
    * merges of adjacent (or same-action) region pairs and splits of a region into its
      connected components or by its exception actions;
    * opening a region over a whole area: the mrf proposal with one empty region given each
      action that no used region has;
    * once stuck: ``(z, c) = start(pi)`` if better; on small problems, finally, the exact
      M-step by enumerating partitions (as in :class:`Regions`).

    Note that MAP over partitions under a CRP strongly favours few, unequal regions: with
    ``n`` states, one region scores ``log alpha + log Gamma(n)`` against
    ``K log alpha + sum_k log Gamma(n_k)`` for K regions (e.g. about 140 nats more than four
    regions of 25 at ``n = 100, alpha = 1``), so on large graphs regions open only where the
    data (or a large ``alpha``) pay for them.

    ``start`` and ``log_prob`` are the profile ``max_{z, c} log p(pi, z, c)`` exactly as in
    :class:`Regions` (exact by enumerating partitions into at most ``max_regions`` blocks on
    small problems, otherwise the ascent above with ``pi`` fixed from connected components of
    equal action and from one region per action).

    Args:
        neighbors: (E, 2) int edges between states.
        alpha: CRP concentration > 0.
        beta: Potts coupling >= 0, as in :class:`Regions`.
        epsilon: exception rate in ``[0, 1)``.
        max_regions: the most regions (None: S).
        weights: (E,) non-negative edge weights; default 1.
        solver: Potts solver of the mrf proposal.
    """

    def __init__(self, neighbors, alpha: float = 1.0, beta: float = 1.0, epsilon: float = 0.05,
                 max_regions: int | None = None, weights=None, solver: str = "expansion"):
        self._set_common(neighbors, beta, epsilon, weights, solver)
        alpha = real_number(alpha, "alpha", 0, open_low=True, hint="It is the CRP "
                            "concentration.")
        if max_regions is not None and (isinstance(max_regions, bool) or not isinstance(
                max_regions, int | np.integer) or max_regions < 1):
            raise ModelError(f"max_regions must be None (no cap) or a positive integer, got "
                             f"{max_regions!r}")
        self.alpha = alpha
        self.max_regions = None if max_regions is None else int(max_regions)

    def describe(self) -> dict:
        return {**self._common(), "alpha": self.alpha, "max_regions": self.max_regions}

    @classmethod
    def from_description(cls, description: dict, env=None) -> RegionsCRP:
        return cls(_field(description, "edges"), _field(description, "alpha"),
                   _field(description, "beta"), _field(description, "epsilon"),
                   description.get("max_regions"), description.get("weights"),
                   description.get("solver", "expansion"))

    @classmethod
    def from_coords(cls, coords, *, alpha: float = 1.0, beta: float = 1.0,
                    epsilon: float = 0.05, max_regions: int | None = None,
                    length_scale: float = 1.0, radius: float = 1.5,
                    solver: str = "expansion") -> RegionsCRP:
        """Edges between states closer than ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
        edges, weights = coord_graph(coords, length_scale, radius)
        return cls(edges, alpha, beta, epsilon, max_regions, weights, solver)

    def __repr__(self) -> str:
        return (f"RegionsCRP(alpha={self.alpha}, beta={self.beta}, epsilon={self.epsilon}, "
                f"max_regions={self.max_regions}, edges={len(self._edges)}, "
                f"solver={self.solver!r})")

    #: The CRP weighs partitions themselves (RegionMarginal).
    labelled_partitions = False

    def _n_labels(self, S: int) -> int:
        return S if self.max_regions is None else self.max_regions

    def _g(self, n):
        """Per-region CRP term: ``log alpha + log Gamma(n)`` for n >= 1, 0 for n = 0."""
        n = np.asarray(n)
        return np.where(n > 0, math.log(self.alpha) + gammaln(np.maximum(n, 1)), 0.0)

    def _log_pz_many(self, Z: np.ndarray, K: int) -> np.ndarray:
        S = Z.shape[1]
        counts = np.zeros((len(Z), K), dtype=np.int64)
        np.add.at(counts, (np.arange(len(Z))[:, None], Z), 1)  # (N, K) region sizes
        const = math.lgamma(self.alpha) - math.lgamma(self.alpha + S)
        return super()._log_pz_many(Z, K) + self._g(counts).sum(1) + const

    def _adjacency(self, S: int):
        if S not in self._csr:
            i, j = self._edges[:, 0], self._edges[:, 1]
            rows = np.concatenate([i, j])
            nbr = np.concatenate([j, i])
            strength = np.concatenate([self._strength, self._strength])
            order = np.argsort(rows, kind="stable")
            indptr = np.zeros(S + 1, dtype=np.int64)
            np.cumsum(np.bincount(rows, minlength=S), out=indptr[1:])
            self._csr[S] = (indptr, nbr[order], strength[order])
        return self._csr[S]

    def _moves(self):
        return (self._site_sweep, self._c_step, self._mrf_step, self._open_step,
                self._merge_step, self._split_step)

    def _site_sweep(self, Q, L, pi, z, c, F):
        """Sequential single-site moves of (z_s, pi_s), opening and closing regions."""
        S, A = Q.shape
        K = len(c)
        indptr, nbr, strength = self._adjacency(S)
        pi, z, c = pi.copy(), z.copy(), c.copy()
        counts = np.bincount(z, minlength=K)
        lh = L[0, 0]
        log_alpha = math.log(self.alpha)
        moved = False
        for s in range(S):
            a = z[s]
            lo, hi = indptr[s], indptr[s + 1]
            pair = np.bincount(z[nbr[lo:hi]], weights=strength[lo:hi], minlength=K)
            used = np.flatnonzero(counts)
            value = (Q[s][None] + L[c[used]]).max(1)
            leave = float(self._g(counts[a] - 1) - self._g(counts[a]))
            delta = self._g(counts[used] + 1) - self._g(counts[used]) + leave
            delta[used == a] = 0.0
            score = value + pair[used] + delta
            current = Q[s, pi[s]] + L[c[a], pi[s]] + pair[a]
            i = int(score.argmax())
            best, target, fresh = score[i], int(used[i]), None
            if counts[a] > 1 and len(used) < K:
                action = int(argmax_keep_np(Q[s][None], pi[s:s + 1])[0])
                alone = Q[s, action] + lh + log_alpha + leave
                if beats(alone, best):
                    best, target, fresh = alone, int(np.flatnonzero(counts == 0)[0]), action
            if not beats(best, current):
                continue
            if fresh is not None:
                c[target] = fresh
            counts[a] -= 1
            counts[target] += 1
            z[s] = target
            pi[s] = argmax_keep_np(Q[s][None] + L[c[target]][None], pi[s:s + 1])[0]
            moved = True
        if not moved:
            return None
        F1 = self._F(Q, L, pi, z, c)
        return (pi, z, c, F1) if self._accept(F1, F, True) else None

    def _mrf_step(self, Q, L, pi, z, c, F):
        """Step 1 over the used regions (Potts and emissions; kept if the full F rises)."""
        used = np.unique(z)
        return self._proposal(Q, L, pi, z, c, F, used) if len(used) > 1 else None

    def _best_of(self, Q, L, pi, proposals, F):
        """The best (z, c) proposal with pi re-optimised, if it raises F."""
        best = None
        for z1, c1 in proposals:
            pi1 = argmax_keep_np(Q + L[c1[z1]], pi)
            F1 = self._F(Q, L, pi1, z1, c1)
            if best is None or F1 > best[3]:
                best = (pi1, z1, c1, F1)
        if best is None or not self._accept(best[3], F, True):
            return None
        return best

    def _merge_step(self, Q, L, pi, z, c, F):
        """Merge the pair of adjacent (or same-action) regions that raises F most."""
        A = Q.shape[1]
        used = np.unique(z)
        if len(used) < 2:
            return None
        zi, zj = z[self._edges[:, 0]], z[self._edges[:, 1]]
        pairs = {(int(min(x, y)), int(max(x, y))) for x, y in zip(zi, zj, strict=True)
                 if x != y}
        for x in used:
            for y in used[used > x]:
                if c[x] == c[y]:
                    pairs.add((int(x), int(y)))
        proposals = []
        for x, y in sorted(pairs):
            z1 = np.where(z == y, x, z)
            proposals.append((z1, majority(pi, z1, c, A)))
        return self._best_of(Q, L, pi, proposals, F)

    def _split_step(self, Q, L, pi, z, c, F):
        """Split a region: a connected component of it, or its states with one exception
        action, into a fresh region."""
        S, A = Q.shape
        counts = np.bincount(z, minlength=len(c))
        empty = np.flatnonzero(counts == 0)
        if empty.size == 0:
            return None
        e = int(empty[0])
        proposals = []
        for k in np.flatnonzero(counts > 1):
            members = z == k
            for a in np.unique(pi[members]):
                if a != c[k]:
                    z1 = np.where(members & (pi == a), e, z)
                    c1 = c.copy()
                    c1[e] = a
                    proposals.append((z1, c1))
            inside = members[self._edges[:, 0]] & members[self._edges[:, 1]]
            sub = self._edges[inside]
            graph = csr_array((np.ones(len(sub)), (sub[:, 0], sub[:, 1])), shape=(S, S))
            n_comp, comp = connected_components(graph, directed=False)
            comp_k = np.unique(comp[members])
            if len(comp_k) > 1:
                sizes = np.bincount(comp[members], minlength=n_comp)
                for q in comp_k:
                    if q == comp_k[np.argmax(sizes[comp_k])]:
                        continue
                    part = members & (comp == q)
                    z1 = np.where(part, e, z)
                    c1 = c.copy()
                    c1[e] = int(np.bincount(pi[part], minlength=A).argmax())
                    proposals.append((z1, c1))
        return self._best_of(Q, L, pi, proposals, F)

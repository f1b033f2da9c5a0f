"""The profile prior of the regions priors: ``start(pi) = argmax_{z, c} log p(pi, z, c)``.

Exact by enumerating the partitions of the states into at most K blocks on small problems
(given ``z`` the best ``c`` is the per-region majority), else block-coordinate ascent with
``pi`` fixed from two starts (connected components of equal action, one region per action).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components

from .helpers import (
    _CHUNK,
    MAX_ENUMERATION,
    argmax_keep_np,
    count_partitions,
    majority,
    partitions,
)

__all__ = ["RegionProfile"]


class RegionProfile:
    """Mixin of :class:`~models.priors.Regions`: the profile over latent states."""

    #: :meth:`start` is exact (enumerates every partition of the states into at most K
    #: regions) when there are at most this many such partitions (0: never).
    max_enumeration: int = MAX_ENUMERATION

    def _enumeration(self, S: int):
        """(Z (N, S), log p(Z) (N,), one-hot Z (N, S, K)) of every partition into at most K
        blocks, or None when there are more than :attr:`max_enumeration`."""
        if S not in self._cache:
            K = self._n_labels(S)
            cap = self.max_enumeration
            if count_partitions(S, K, cap) > cap:
                self._cache[S] = None
            else:
                Z = partitions(S, K)
                onehot = torch.nn.functional.one_hot(torch.as_tensor(Z), K).double()
                self._cache[S] = (Z, self._log_pz_many(Z, K), onehot)
        return self._cache[S]

    def _profile_exact(self, P: np.ndarray, A: int, enum) -> tuple[np.ndarray, np.ndarray]:
        """(best value (N,), best partition index (N,)) of max_z log p(pi, z) for (N, S)."""
        Z, log_pz, onehot_z = enum
        S, K = P.shape[1], self._n_labels(P.shape[1])
        lh = math.log(1 - self.epsilon + self.epsilon / A)
        ll = math.log(self.epsilon / A) if self.epsilon > 0 else -math.inf
        step = max(1, _CHUNK // (len(Z) * K * A))
        values, index = [], []
        for i in range(0, len(P), step):
            onehot_p = torch.nn.functional.one_hot(torch.as_tensor(P[i:i + step]), A).double()
            counts = torch.einsum("zsk,nsa->nzka", onehot_z, onehot_p)
            match = counts.amax(-1).sum(-1).numpy()  # (n, Nz): states matching their region
            miss = S - match
            with np.errstate(invalid="ignore"):
                emit = lh * match + np.where(miss > 0, ll * miss, 0.0)
            score = log_pz[None] + emit
            values.append(score.max(1))
            index.append(score.argmax(1))
        return np.concatenate(values), np.concatenate(index)

    def _exact_joint(self, Q: np.ndarray, L: np.ndarray, enum):
        """The global ``argmax_{pi, z, c} F`` by enumerating partitions: given z, pi decouples
        per state and c per region, ``c_k = argmax_c sum_{s: z_s = k} V[s, c]`` with
        ``V[s, c] = max_a Q[s, a] + log p(a | c)``. Returns (pi, z, c, F)."""
        Z, log_pz, onehot_z = enum
        V = (Q[:, None, :] + L[None]).max(-1)  # (S, A) over the region action c
        finite = np.isfinite(V)
        M = torch.einsum("zsk,sc->zkc", onehot_z, torch.from_numpy(np.where(finite, V, 0.0)))
        dead = torch.einsum("zsk,sc->zkc", onehot_z, torch.from_numpy((~finite).astype(float)))
        M = torch.where(dead > 0, -math.inf, M).numpy()  # (Nz, K, A)
        score = log_pz + M.max(-1).sum(-1)
        i = int(score.argmax())
        z, c = Z[i].copy(), M[i].argmax(-1).astype(np.int64)
        pi = argmax_keep_np(Q + L[c[z]], None)
        return pi, z, c, self._F(Q, L, pi, z, c)

    def _start_np(self, pi: np.ndarray, A: int) -> tuple[np.ndarray, np.ndarray]:
        S = len(pi)
        K = self._n_labels(S)
        enum = self._enumeration(S)
        if enum is not None:
            _, idx = self._profile_exact(pi[None], A, enum)
            z = enum[0][int(idx[0])].copy()
            return z, majority(pi, z, np.zeros(K, dtype=np.int64), A)
        Qpi = np.full((S, A), -math.inf)
        Qpi[np.arange(S), pi] = 0.0
        L = self._table(A)
        best = None
        for z, c in (self._components_init(pi, K, A), self._action_init(pi, K, A)):
            _, z, c, _ = self._ascend(Qpi, L, pi, z, c, profile=False)
            value = self._log_joint_np(pi, z, c, L)
            if best is None or value > best[0]:
                best = (value, z, c)
        return best[1], best[2]

    def _components_init(self, pi, K, A):
        """Connected components of equal action; the K largest become regions, every other one
        joins the region with its action (or the most strongly connected labelled one)."""
        S = len(pi)
        e = self._edges[pi[self._edges[:, 0]] == pi[self._edges[:, 1]]]
        graph = csr_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(S, S))
        n_comp, comp = connected_components(graph, directed=False)
        sizes = np.bincount(comp, minlength=n_comp)
        order = np.argsort(-sizes, kind="stable")
        first = np.full(n_comp, S)
        np.minimum.at(first, comp, np.arange(S))
        label = np.full(n_comp, -1)
        c = np.zeros(K, dtype=np.int64)
        for rank, q in enumerate(order[:K]):
            label[q] = rank
            c[rank] = pi[first[q]]
        n_lab = min(K, n_comp)
        for q in order[K:]:
            same = np.flatnonzero(c[:n_lab] == pi[first[q]])
            if same.size:
                label[q] = same[0]
                continue
            i, j = self._edges[:, 0], self._edges[:, 1]
            touch = ((comp[i] == q) & (label[comp[j]] >= 0)) | \
                ((comp[j] == q) & (label[comp[i]] >= 0))
            if touch.any():
                other = np.where(comp[i[touch]] == q, comp[j[touch]], comp[i[touch]])
                vote = np.bincount(label[other], weights=self._w[touch] + 1e-12, minlength=K)
                label[q] = int(vote.argmax())
            else:
                label[q] = 0
        z = label[comp].astype(np.int64)
        return z, majority(pi, z, c, A)

    @staticmethod
    def _action_init(pi, K, A):
        """One region per action, the most frequent actions first; other states in region 0."""
        freq = np.bincount(pi, minlength=A)
        order = np.argsort(-freq, kind="stable")
        c = order[np.arange(K) % A].astype(np.int64)
        m = min(K, int((freq > 0).sum()))  # c[:m]: distinct actions present in pi
        lookup = np.zeros(A, dtype=np.int64)
        lookup[c[:m]] = np.arange(m)
        present = np.isin(pi, c[:m])
        z = np.where(present, lookup[pi], 0).astype(np.int64)
        return z, c

"""Regions (clustered) priors: states grouped into spatial regions that share one action.

A region is a "local controller": every state in it takes the region's action, up to
exceptions. The region labels ``z`` are latent variables fitted jointly with the policy by
MAP-EM (the prior's latent-state protocol of :class:`~models.priors.base.Prior`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components
from scipy.special import gammaln
from torch import Tensor

import pgm.mrf as mrf
from pgm.checks import as_float64, real_number
from pgm.errors import ModelError

from .base import Prior, check_log_prob_bound

__all__ = ["RegionState", "Regions", "RegionsCRP"]

#: :meth:`Regions.start` is exact (enumerates every partition of the states into at most K
#: regions) when there are at most this many such partitions.
MAX_ENUMERATION = 20_000

#: Scores within this relative tolerance of a row's best count as ties (the incumbent is kept).
_TIE_RTOL = 1e-9
#: Block-coordinate rounds per M-step (each accepted round raises F, so this is a safety cap).
_MAX_ROUNDS = 200
#: Rounds allowed while F is still -inf (no improvement is measurable there).
_MAX_INFEASIBLE_ROUNDS = 5
#: Elements per chunk of the (policies, partitions, regions, actions) count tensor.
_CHUNK = 2**22


@dataclass(frozen=True, eq=False)
class RegionState:
    """The latent state of a regions prior: ``labels`` (S,) int64 region of each state and
    ``actions`` (K,) int64 action of each region (unused regions keep an arbitrary action).

    Unpacks like a tuple: ``z, c = state``.
    """

    labels: Tensor
    actions: Tensor

    def __iter__(self):
        return iter((self.labels, self.actions))

    @property
    def n_used(self) -> int:
        """How many regions hold at least one state."""
        return int(torch.unique(self.labels).numel())


# --------------------------------------------------------------------------------------------
# Small numpy helpers
# --------------------------------------------------------------------------------------------


def _edge_list(neighbors, weights) -> tuple[np.ndarray, np.ndarray]:
    """Validated (E, 2) int64 edges and (E,) float64 weights as numpy arrays."""
    if neighbors is None:
        raise ModelError("neighbors is None; pass an (E, 2) integer edge list between states, "
                         "e.g. env.neighbors of a GridWorld, or use from_coords")
    if isinstance(neighbors, Tensor):
        if neighbors.is_floating_point() or neighbors.is_complex() or \
                neighbors.dtype == torch.bool:
            raise ModelError(f"neighbors must be an (E, 2) integer edge list, got dtype "
                             f"{neighbors.dtype}")
        edges = neighbors.detach().cpu().numpy()
    else:
        try:
            edges = np.asarray(neighbors)
        except (TypeError, ValueError) as exc:  # ragged nested lists
            raise ModelError(f"neighbors must be an (E, 2) integer edge list ({exc})") from exc
    if edges.size == 0:
        edges = np.zeros((0, 2), dtype=np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2 or not np.issubdtype(edges.dtype, np.integer):
        raise ModelError(f"neighbors must be an (E, 2) integer edge list, got shape "
                         f"{edges.shape} and dtype {edges.dtype}")
    edges = edges.astype(np.int64)
    if (edges < 0).any():
        k = int(np.flatnonzero((edges < 0).any(1))[0])
        raise ModelError(f"neighbors[{k}] = {tuple(edges[k].tolist())} holds a negative state "
                         f"index; states are numbered 0..S-1")
    loop = edges[:, 0] == edges[:, 1]
    if loop.any():
        k = int(np.flatnonzero(loop)[0])
        raise ModelError(f"neighbors[{k}] = {tuple(edges[k].tolist())} is a self-loop; an edge "
                         f"must join two different states")
    if weights is None:
        w = np.ones(len(edges))
    else:
        w = as_float64(weights, "weights").numpy()
    if w.shape != (len(edges),) or not np.isfinite(w).all() or (w < 0).any():
        raise ModelError(f"weights must be {len(edges)} finite non-negative numbers, one per "
                         f"edge, got shape {w.shape}")
    return edges, w


def _potts_graph(neighbors, weights, beta) -> tuple[np.ndarray, np.ndarray, float]:
    """Validated edges and weights (as :func:`_edge_list`) and the Potts coupling ``beta >= 0``
    as a float, with ``beta * sum(weights)``, the largest Potts ``log p``, within
    :data:`~models.priors.base.MAX_LOG_PROB`."""
    edges, w = _edge_list(neighbors, weights)
    beta = real_number(beta, "beta", 0, hint="It is the Potts coupling strength (0: none).")
    total = float(torch.as_tensor(w).sum())  # torch sums overflow to inf without a warning
    check_log_prob_bound(beta * total, f"beta * sum(weights) = {beta:g} * {total:g}",
                         "use a smaller beta or smaller weights")
    return edges, w, beta


def _coord_graph(coords, length_scale: float, radius: float):
    """Edges between states within ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
    coords = as_float64(coords, "coords")
    if coords.dim() != 2 or len(coords) == 0:
        raise ModelError(f"coords must be an (S, d) array of state coordinates, got shape "
                         f"{tuple(coords.shape)}")
    if not (math.isfinite(length_scale) and length_scale > 0):
        raise ModelError(f"length_scale must be a finite number > 0, got {length_scale}")
    if not (math.isfinite(radius) and radius > 0):
        raise ModelError(f"radius must be a finite number > 0, got {radius}")
    dist = torch.cdist(coords, coords)
    i, j = torch.triu_indices(len(coords), len(coords), offset=1)
    near = dist[i, j] <= radius
    edges = torch.stack([i[near], j[near]], -1)
    weights = torch.exp(-dist[i, j][near] ** 2 / (2 * length_scale**2))
    return edges, weights


def _argmax_keep(scores: np.ndarray, current: np.ndarray | None) -> np.ndarray:
    """Row argmax with :func:`models.priors.base.argmax_keep`'s tie rule (numpy)."""
    top = scores.max(1, keepdims=True)
    slack = _TIE_RTOL * (1 + np.abs(top))
    slack = np.where(np.isfinite(slack), slack, 0.0)
    with np.errstate(invalid="ignore"):
        tied = (scores >= top - slack) | (scores == top)
    best = tied.argmax(1)
    if current is None:
        return best
    keep = tied[np.arange(len(scores)), current]
    return np.where(keep, current, best)


def _beats(new: float, old: float) -> bool:
    """``new > old`` beyond the tie tolerance (any finite ``new`` beats ``old = -inf``)."""
    if old == -math.inf:
        return new > old
    return new > old + _TIE_RTOL * (1 + abs(old))


def _majority(pi: np.ndarray, z: np.ndarray, c: np.ndarray, A: int) -> np.ndarray:
    """Each region's most frequent action (keeps ``c[k]`` on ties and for empty regions)."""
    K = len(c)
    counts = np.bincount(z * A + pi, minlength=K * A).reshape(K, A)
    best = counts.max(1)
    keep = counts[np.arange(K), c] == best
    return np.where(keep, c, counts.argmax(1))


def _count_partitions(S: int, K: int, cap: int) -> int:
    """Number of set partitions of S items into at most K blocks (stops counting above cap)."""
    # row[j] = Stirling2(n, j) for n = 0, 1, ...
    row = [1] + [0] * K
    for _ in range(S):
        row = [0] + [j * row[j] + row[j - 1] for j in range(1, K + 1)]
        if sum(row) > cap:
            return cap + 1
    return sum(row)


def _partitions(S: int, K: int) -> np.ndarray:
    """(N, S) every partition into at most K blocks as a restricted growth string."""
    rows = np.zeros((1, 1), dtype=np.int64)
    top = np.zeros(1, dtype=np.int64)  # largest label so far
    for _ in range(1, S):
        new_rows, new_top = [], []
        for v in range(min(K, S)):
            ok = v <= top + 1
            if not ok.any():
                continue
            new_rows.append(np.concatenate([rows[ok], np.full((int(ok.sum()), 1), v)], 1))
            new_top.append(np.maximum(top[ok], v))
        rows, top = np.concatenate(new_rows), np.concatenate(new_top)
    order = np.lexsort(rows.T[::-1])
    return rows[order]


# --------------------------------------------------------------------------------------------
# Regions
# --------------------------------------------------------------------------------------------


class Regions(Prior):
    """Clustered policies: K regions, each with one action, spatially coupled by a Potts term.

    Generative story::

        z ~ Potts:  log p(z) = beta * sum_{(i, j) in E} w_ij [z_i == z_j]   (unnormalised)
        c_k ~ Uniform{0..A-1}, k = 0..K-1            (the region's action; a constant, dropped)
        pi_s | z, c ~ (1 - eps) [pi_s == c_{z_s}] + eps / A      (eps: rate of exceptions)

    so ``log p(pi, z, c) = log p(z) + sum_s log p(pi_s | c_{z_s})``. With ``eps = 0`` the policy
    is piecewise constant over the regions (at most K distinct actions); ``eps > 0`` lets single
    states deviate at a cost ``log(1 - eps + eps/A) - log(eps/A)`` each. The latent state is a
    :class:`RegionState` ``(labels z (S,), actions c (K,))``.

    **Joint M-step** (:meth:`m_step_joint`): block-coordinate ascent of
    ``F(pi, z, c) = sum_s Q[s, pi_s] + log p(pi, z, c)``, each block exact or non-decreasing,
    every proposal accepted only if it raises ``F`` (so ``F`` never decreases), until no block
    changes anything:

    1. given ``c``, jointly over ``(pi, z)``: ``pi`` decouples given ``z``, leaving a Potts
       problem in ``z`` with unary ``U[s, k] = max_a Q[s, a] + log p(a | c_k)``, solved by
       :func:`pgm.mrf.solve` started from the current ``z`` (never worse than that start);
       then ``pi_s = argmax_a Q[s, a] + log p(a | c_{z_s})`` (the current action kept on ties);
    2. given ``z``, jointly over ``(pi, c)`` (exact: it decouples per region):
       ``c_k = argmax_c sum_{s: z_s = k} max_a Q[s, a] + log p(a | c)`` (the current action
       kept on ties and in empty regions; with ``pi`` fixed, as in :meth:`start`, this is the
       region's majority action), then ``pi`` as in step 1;
    3. opening a region: step 1 over the used regions plus one empty region given an action
       that no used region has (the best such proposal);
    4. once 1-3 are stuck: given ``pi``, ``(z, c) = start(pi)`` if that is better.

    Without a current policy (EM's first M-step) it ascends from ``pi0 = argmax Q`` and from
    the Potts-smoothed ``pi0 = mrf.solve(Q, edges, weights, beta)`` (each with
    ``start(pi0)``), and from the given ``state`` if any, and keeps the best. On small problems
    (see below), with or without a current policy, the **exact** M-step replaces the ascent's
    result if strictly better: given z, pi decouples per state and c per region,
    ``c_k = argmax_c sum_{s: z_s = k} max_a Q[s, a] + log p(a | c)``, so enumerating the
    partitions gives the global ``argmax_{pi, z, c} F``.

    **Profile prior** (:meth:`start`, :meth:`log_prob`): ``start(pi)`` is the latent state that
    best explains ``pi``, ``argmax_{z, c} log p(pi, z, c)``. Given ``z`` the best ``c`` is the
    per-region majority in closed form, so on small problems (at most ``MAX_ENUMERATION``
    partitions of the states into at most K blocks, e.g. ``K^S <= 20000``; labels are
    exchangeable, so partitions suffice) ``start`` is exact by enumeration; otherwise it is
    block-coordinate ascent (steps 1-2 with ``pi`` fixed) from two starts: connected
    components of equal action merged down to K regions, and one region per frequent action.
    ``log_prob(pi) = log p(pi, start(pi)) = max_{z, c} log p(pi, z, c)`` (exact on small
    problems, a lower bound otherwise), unnormalised. :func:`inference.brute_force` scores
    policies with it, so on small problems MAP-EM (which maximises over ``(pi, z, c)``
    jointly) and brute force optimise the same objective ``max_pi log p(y | pi) + log_prob(pi)``.

    Args:
        neighbors: (E, 2) int edges between states (e.g. ``env.neighbors``).
        n_regions: K >= 1, the number of regions (some may stay empty).
        beta: Potts coupling >= 0 of the region labels (large: contiguous regions), with
            ``beta * sum(weights)`` at most :data:`~models.priors.base.MAX_LOG_PROB`.
        epsilon: exception rate in ``[0, 1)``.
        weights: (E,) non-negative edge weights; default 1.
        solver: the Potts solver of step 1: ``"expansion"``, ``"bp"`` or ``"icm"``.
    """

    def __init__(self, neighbors, n_regions: int, beta: float = 1.0, epsilon: float = 0.05,
                 weights=None, solver: str = "expansion"):
        self._set_common(neighbors, beta, epsilon, weights, solver)
        if isinstance(n_regions, bool) or not isinstance(n_regions, int | np.integer) or \
                n_regions < 1:
            raise ModelError(f"n_regions must be a positive integer (the number of regions K), "
                             f"got {n_regions!r}")
        self.n_regions = int(n_regions)

    def _set_common(self, neighbors, beta, epsilon, weights, solver) -> None:
        self._edges, self._w, beta = _potts_graph(neighbors, weights, beta)
        epsilon = real_number(epsilon, "epsilon", 0, 1, open_high=True, hint="It is the "
                              "exception rate; 0 makes the policy piecewise constant over "
                              "regions.")
        if solver not in mrf.METHODS:
            raise ModelError(f"unknown solver {solver!r}; choose one of {mrf.METHODS}")
        self.beta, self.epsilon, self.solver = beta, epsilon, solver
        self.edges = torch.as_tensor(self._edges)
        self.weights = torch.as_tensor(self._w)
        self._strength = self.beta * self._w
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, Tensor] | None] = {}
        self._csr: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @classmethod
    def from_coords(cls, coords, n_regions: int, *, beta: float = 1.0, epsilon: float = 0.05,
                    length_scale: float = 1.0, radius: float = 1.5,
                    solver: str = "expansion") -> Regions:
        """Edges between states closer than ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
        edges, weights = _coord_graph(coords, length_scale, radius)
        return cls(edges, n_regions, beta, epsilon, weights, solver)

    def __repr__(self) -> str:
        return (f"Regions(n_regions={self.n_regions}, beta={self.beta}, "
                f"epsilon={self.epsilon}, edges={len(self._edges)}, solver={self.solver!r})")

    # -- the model ---------------------------------------------------------------------------

    def _n_labels(self, S: int) -> int:
        """K, the length of the region-action vector for S states."""
        return self.n_regions

    def _log_pz_many(self, Z: np.ndarray, K: int) -> np.ndarray:
        """(N,) log p(z) of (N, S) labelings."""
        if len(self._edges) == 0:
            return np.zeros(len(Z))
        same = Z[:, self._edges[:, 0]] == Z[:, self._edges[:, 1]]
        return same.astype(np.float64) @ self._strength

    def _table(self, A: int) -> np.ndarray:
        """(A, A) ``L[c, a] = log p(pi_s = a | region action c)``."""
        with np.errstate(divide="ignore"):
            off = math.log(self.epsilon / A) if self.epsilon > 0 else -math.inf
        L = np.full((A, A), off)
        np.fill_diagonal(L, math.log(1 - self.epsilon + self.epsilon / A))
        return L

    def _log_joint_np(self, pi, z, c, L) -> float:
        return float(self._log_pz_many(z[None], len(c))[0] + L[c[z], pi].sum())

    def _F(self, Q, L, pi, z, c) -> float:
        return float(Q[np.arange(len(pi)), pi].sum()) + self._log_joint_np(pi, z, c, L)

    # -- validation --------------------------------------------------------------------------

    def _check_graph(self, S: int) -> None:
        if len(self._edges) and int(self._edges.max()) >= S:
            raise ModelError(f"the {type(self).__name__} graph refers to state "
                             f"{int(self._edges.max())} but the model has {S} states; build the "
                             f"prior from this environment's neighbors")

    def _check_policy(self, policy, n_actions: int, what: str = "policy") -> np.ndarray:
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer) or \
                n_actions < 1:
            raise ModelError(f"n_actions must be a positive integer, got {n_actions!r}")
        p = torch.as_tensor(policy)
        if p.dim() != 1 or p.numel() == 0 or p.is_floating_point() or p.dtype == torch.bool:
            raise ModelError(f"{what} must be a non-empty (S,) integer tensor, got shape "
                             f"{tuple(p.shape)} and dtype {p.dtype}")
        p = p.numpy().astype(np.int64)
        bad = (p < 0) | (p >= n_actions)
        if bad.any():
            s = int(np.flatnonzero(bad)[0])
            raise ModelError(f"{what}[{s}] = {int(p[s])} (state {s}) is not an action in "
                             f"0..{n_actions - 1}")
        self._check_graph(len(p))
        return p

    def _check_state(self, state, S: int, A: int) -> tuple[np.ndarray, np.ndarray]:
        K = self._n_labels(S)
        try:
            z, c = state
        except (TypeError, ValueError) as exc:
            raise ModelError(f"state must be a RegionState (labels (S,), actions (K,)) or a "
                             f"(labels, actions) pair, got {type(state).__name__}") from exc
        out = []
        for x, what, shape, top in ((z, "state.labels", (S,), K), (c, "state.actions", (K,), A)):
            t = torch.as_tensor(x)
            if tuple(t.shape) != shape or t.is_floating_point() or t.dtype == torch.bool:
                raise ModelError(f"{what} must be an integer tensor of shape {shape}, got shape "
                                 f"{tuple(t.shape)} and dtype {t.dtype} (S = {S} states, "
                                 f"K = {K} regions)")
            t = t.numpy().astype(np.int64)
            bad = (t < 0) | (t >= top)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ModelError(f"{what}[{i}] = {int(t[i])} is outside 0..{top - 1}")
            out.append(t)
        return out[0], out[1]

    def _check_q(self, Q) -> np.ndarray:
        q = as_float64(Q, "Q")
        if q.dim() != 2 or q.numel() == 0:
            raise ModelError(f"Q must be a non-empty (S, A) table, got shape {tuple(q.shape)}")
        q = q.numpy()
        for bad, what in ((np.isnan(q), "NaN"), (q == np.inf, "+inf")):
            if bad.any():
                s, a = (int(v) for v in np.argwhere(bad)[0])
                raise ModelError(f"Q[{s}, {a}] (state {s}, action {a}) is {what}; Q holds "
                                 f"expected log-likelihoods: finite or -inf")
        self._check_graph(q.shape[0])
        return q

    @staticmethod
    def _state(z: np.ndarray, c: np.ndarray) -> RegionState:
        return RegionState(torch.as_tensor(z, dtype=torch.int64).clone(),
                           torch.as_tensor(c, dtype=torch.int64).clone())

    # -- the profile prior -------------------------------------------------------------------

    def _enumeration(self, S: int):
        """(Z (N, S), log p(Z) (N,), one-hot Z (N, S, K)) of every partition into at most K
        blocks, or None when there are more than ``MAX_ENUMERATION``."""
        if S not in self._cache:
            K = self._n_labels(S)
            if _count_partitions(S, K, MAX_ENUMERATION) > MAX_ENUMERATION:
                self._cache[S] = None
            else:
                Z = _partitions(S, K)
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
        pi = _argmax_keep(Q + L[c[z]], None)
        return pi, z, c, self._F(Q, L, pi, z, c)

    def _start_np(self, pi: np.ndarray, A: int) -> tuple[np.ndarray, np.ndarray]:
        S = len(pi)
        K = self._n_labels(S)
        enum = self._enumeration(S)
        if enum is not None:
            _, idx = self._profile_exact(pi[None], A, enum)
            z = enum[0][int(idx[0])].copy()
            return z, _majority(pi, z, np.zeros(K, dtype=np.int64), A)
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
        return z, _majority(pi, z, c, A)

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

    def start(self, policy: Tensor, n_actions: int) -> RegionState:
        """``argmax_{z, c} log p(policy, z, c)``: exact on small problems (see the class)."""
        pi = self._check_policy(policy, n_actions)
        return self._state(*self._start_np(pi, n_actions))

    def log_joint(self, policy: Tensor, state, n_actions: int) -> float:
        """``log p(pi, z, c)`` (unnormalised); ``state`` None means :meth:`start` (profile)."""
        pi = self._check_policy(policy, n_actions)
        if state is None:
            z, c = self._start_np(pi, n_actions)
        else:
            z, c = self._check_state(state, len(pi), n_actions)
        return self._log_joint_np(pi, z, c, self._table(n_actions))

    def log_prob_many(self, policies: Tensor, n_actions: int) -> Tensor:
        """(N,) profile ``max_{z, c} log p(pi, z, c)`` of (N, S) policies (vectorised when
        :meth:`start` is exact)."""
        P = torch.as_tensor(policies)
        if P.dim() != 2 or P.shape[0] == 0:
            raise ModelError(f"policies must be a non-empty (N, S) integer tensor, got shape "
                             f"{tuple(P.shape)}")
        self._check_policy(P.reshape(-1), n_actions, "policies")  # values and dtype
        P = P.numpy().astype(np.int64)
        self._check_graph(P.shape[1])
        enum = self._enumeration(P.shape[1])
        if enum is not None:
            return torch.as_tensor(self._profile_exact(P, n_actions, enum)[0])
        L = self._table(n_actions)
        return torch.tensor([self._log_joint_np(p, *self._start_np(p, n_actions), L)
                             for p in P], dtype=torch.float64)

    def log_prob(self, policy: Tensor, n_actions: int) -> float:
        """The profile ``max_{z, c} log p(pi, z, c)`` (see the class docstring)."""
        pi = self._check_policy(policy, n_actions)
        return float(self.log_prob_many(torch.as_tensor(pi)[None], n_actions)[0])

    # -- the M-step --------------------------------------------------------------------------

    def m_step(self, Q: Tensor, current: Tensor | None = None) -> Tensor:
        return self.m_step_joint(Q, current)[0]

    def m_step_joint(self, Q: Tensor, current: Tensor | None = None, state=None):
        """``(pi, RegionState)`` by block-coordinate ascent of ``F`` from ``(current, state)``
        (``state`` None: :meth:`start` of ``current``); never lowers ``F`` below its value
        there. Without ``current``: the best ascent from ``argmax Q`` (see the class)."""
        q = self._check_q(Q)
        S, A = q.shape
        L = self._table(A)
        if current is None:
            starts = []
            smooth = np.where(np.isneginf(q).all(1, keepdims=True), 0.0, q)
            smooth = mrf.solve(torch.from_numpy(smooth), self.edges, self.weights, self.beta,
                               method=self.solver).numpy()  # Potts-smoothed argmax Q
            for pi0 in (_argmax_keep(q, None), smooth):
                starts.append((pi0, *self._start_np(pi0, A)))
            if state is not None:
                z, c = self._check_state(state, S, A)
                starts.append((_argmax_keep(q + L[c[z]], None), z, c))
            best = None
            for pi, z, c in starts:
                result = self._ascend(q, L, pi, z, c, profile=True)
                if best is None or result[3] > best[3]:
                    best = result
        else:
            pi = self._check_policy(current, A, "current")
            if len(pi) != S:
                raise ModelError(f"current has {len(pi)} states but Q has {S} rows")
            if state is None:
                z, c = self._start_np(pi, A)
            else:
                z, c = self._check_state(state, S, A)
            best = self._ascend(q, L, pi, z, c, profile=True)
        enum = self._enumeration(S)
        if enum is not None:  # small problem: the exact M-step, kept unless no better
            exact = self._exact_joint(q, L, enum)
            if exact[3] > best[3]:
                best = exact
        pi, z, c, _ = best
        return torch.as_tensor(pi, dtype=torch.int64), self._state(z, c)

    @staticmethod
    def _accept(new: float, old: float, changed: bool) -> bool:
        """Accept a proposal that raises F (or any change while F is still -inf)."""
        return changed and (new > old or old == -math.inf)

    def _solve(self, Q, L, pi, z, c, labels):
        """Step 1 restricted to the regions ``labels``: the Potts problem in z with unary
        ``U[s, k] = max_a Q[s, a] + log p(a | c_k)``, started from ``z`` (whose labels must lie
        in ``labels``), then the best pi given z. Returns (pi, z, F)."""
        U = (Q[:, None, :] + L[c[labels]][None]).max(-1)
        U[np.isneginf(U).all(1)] = 0.0  # F is -inf whatever z: let the coupling decide
        init = np.searchsorted(labels, z)
        zc = mrf.solve(torch.from_numpy(U), self.edges, self.weights, self.beta,
                       init=torch.from_numpy(init), method=self.solver).numpy()
        z1 = labels[zc]
        pi1 = _argmax_keep(Q + L[c[z1]], pi)
        return pi1, z1, self._F(Q, L, pi1, z1, c)

    def _proposal(self, Q, L, pi, z, c, F, labels):
        pi1, z1, F1 = self._solve(Q, L, pi, z, c, labels)
        changed = bool((z1 != z).any() or (pi1 != pi).any())
        return (pi1, z1, c, F1) if self._accept(F1, F, changed) else None

    def _pi_z_step(self, Q, L, pi, z, c, F):
        """Step 1: jointly over (pi, z) given c, all K regions."""
        return self._proposal(Q, L, pi, z, c, F, np.arange(len(c)))

    def _open_step(self, Q, L, pi, z, c, F):
        """Step 1 with one empty region given each action that no used region has (every
        action if all are used): the best such proposal, if it raises F."""
        counts = np.bincount(z, minlength=len(c))
        empty = np.flatnonzero(counts == 0)
        if empty.size == 0:
            return None
        e = int(empty[0])
        used = np.flatnonzero(counts)
        labels = np.sort(np.append(used, e))
        actions = np.setdiff1d(np.arange(Q.shape[1]), c[used])
        best = None
        for a in actions if actions.size else np.arange(Q.shape[1]):
            c1 = c.copy()
            c1[e] = a
            pi1, z1, F1 = self._solve(Q, L, pi, z, c1, labels)
            if (z1 == e).any() and (best is None or F1 > best[3]):
                best = (pi1, z1, c1, F1)
        return best if best is not None and self._accept(best[3], F, True) else None

    def _c_step(self, Q, L, pi, z, c, F):
        """Step 2: given z, jointly over (pi, c): per region the best action
        ``argmax_c sum_{s: z_s = k} max_a Q[s, a] + log p(a | c)`` (the majority action when pi
        is fixed, as in :meth:`start`), keeping the current one on ties; then the best pi."""
        V = (Q[:, None, :] + L[None]).max(-1)  # (S, A) over the region action
        M = np.zeros((len(c), Q.shape[1]))
        np.add.at(M, z, V)
        top = M.max(1)
        rows = np.arange(len(c))
        slack = np.where(np.isfinite(top), _TIE_RTOL * (1 + np.abs(top)), 0.0)
        keep = (M[rows, c] >= top - slack) | (M[rows, c] == top)
        c1 = np.where(keep, c, M.argmax(1))
        pi1 = _argmax_keep(Q + L[c1[z]], pi)
        if not ((c1 != c).any() or (pi1 != pi).any()):
            return None
        F1 = self._F(Q, L, pi1, z, c1)
        return (pi1, z, c1, F1) if self._accept(F1, F, True) else None

    def _profile_step(self, Q, L, pi, z, c, F):
        """Step 3: the best latent state for the current policy."""
        z1, c1 = self._start_np(pi, Q.shape[1])
        F1 = self._F(Q, L, pi, z1, c1)
        changed = bool((z1 != z).any() or (c1 != c).any())
        return (pi, z1, c1, F1) if changed and F1 > F else None

    def _moves(self):
        return (self._pi_z_step, self._c_step, self._open_step)

    def _ascend(self, Q, L, pi, z, c, profile: bool):
        """Block-coordinate ascent until no block raises F; returns (pi, z, c, F)."""
        F = self._F(Q, L, pi, z, c)
        infeasible = 0
        for _ in range(_MAX_ROUNDS):
            moved = False
            for move in self._moves():
                out = move(Q, L, pi, z, c, F)
                if out is not None:
                    pi, z, c, F = out
                    moved = True
            if F == -math.inf:
                infeasible += 1
                if infeasible > _MAX_INFEASIBLE_ROUNDS:
                    break
            if moved:
                continue
            if profile:
                out = self._profile_step(Q, L, pi, z, c, F)
                if out is not None:
                    pi, z, c, F = out
                    continue
            break
        return pi, z, c, F


# --------------------------------------------------------------------------------------------
# Regions with a Chinese-restaurant-process prior on the partition
# --------------------------------------------------------------------------------------------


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

    @classmethod
    def from_coords(cls, coords, *, alpha: float = 1.0, beta: float = 1.0,
                    epsilon: float = 0.05, max_regions: int | None = None,
                    length_scale: float = 1.0, radius: float = 1.5,
                    solver: str = "expansion") -> RegionsCRP:
        """Edges between states closer than ``radius``, weighted ``exp(-d^2 / (2 l^2))``."""
        edges, weights = _coord_graph(coords, length_scale, radius)
        return cls(edges, alpha, beta, epsilon, max_regions, weights, solver)

    def __repr__(self) -> str:
        return (f"RegionsCRP(alpha={self.alpha}, beta={self.beta}, epsilon={self.epsilon}, "
                f"max_regions={self.max_regions}, edges={len(self._edges)}, "
                f"solver={self.solver!r})")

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
                action = int(_argmax_keep(Q[s][None], pi[s:s + 1])[0])
                alone = Q[s, action] + lh + log_alpha + leave
                if _beats(alone, best):
                    best, target, fresh = alone, int(np.flatnonzero(counts == 0)[0]), action
            if not _beats(best, current):
                continue
            if fresh is not None:
                c[target] = fresh
            counts[a] -= 1
            counts[target] += 1
            z[s] = target
            pi[s] = _argmax_keep(Q[s][None] + L[c[target]][None], pi[s:s + 1])[0]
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
            pi1 = _argmax_keep(Q + L[c1[z1]], pi)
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
            proposals.append((z1, _majority(pi, z1, c, A)))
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

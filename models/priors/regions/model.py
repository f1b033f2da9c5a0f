"""The Regions prior: K spatial regions, each with one action (local controllers)."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

import pgm.mrf as mrf
from pgm.checks import as_float64, real_number
from pgm.errors import ModelError

from ...registry import register
from ..base import Prior
from ..factorised import _field
from ..graph import coord_graph, potts_graph
from .ascent import RegionAscent
from .helpers import RegionState, argmax_keep_np
from .marginal import RegionMarginal
from .profile import RegionProfile

__all__ = ["Regions"]


@register("prior", "regions")
class Regions(RegionMarginal, RegionProfile, RegionAscent, Prior):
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
    problems, a lower bound otherwise), unnormalised; the normalised generative density
    ``log sum_{z, c} p(pi, z, c)`` is :meth:`log_marginal_many` (:mod:`.marginal`), which
    :func:`inference.log_evidence` integrates against. :func:`inference.brute_force` scores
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

    def _common(self) -> dict:
        """The description entries Regions and RegionsCRP share."""
        return {"kind": self.kind, "beta": self.beta, "epsilon": self.epsilon,
                "edges": self.edges.tolist(), "weights": self.weights.tolist(),
                "solver": self.solver}

    def describe(self) -> dict:
        return {**self._common(), "n_regions": self.n_regions}

    @classmethod
    def from_description(cls, description: dict, env=None) -> Regions:
        return cls(_field(description, "edges"), _field(description, "n_regions"),
                   _field(description, "beta"), _field(description, "epsilon"),
                   description.get("weights"), description.get("solver", "expansion"))

    def state_to_json(self, state):
        if state is None:
            return None
        z, c = state
        return {"labels": torch.as_tensor(z).tolist(), "actions": torch.as_tensor(c).tolist()}

    def state_from_json(self, data, n_states: int, n_actions: int) -> RegionState | None:
        if data is None:
            return None
        if not isinstance(data, dict) or set(data) != {"labels", "actions"}:
            raise ModelError(f"a {type(self).__name__} latent state is {{'labels': [...], "
                             f"'actions': [...]}}, got {data!r:.80}")
        z, c = self._check_state((data["labels"], data["actions"]), n_states, n_actions)
        return self._state(z, c)

    def _set_common(self, neighbors, beta, epsilon, weights, solver) -> None:
        self._edges, self._w, beta = potts_graph(neighbors, weights, beta)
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
        edges, weights = coord_graph(coords, length_scale, radius)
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

    def vectorised(self, n_states: int) -> bool:
        """True when the profile is exact by enumeration (else it is an ascent per policy)."""
        return self._enumeration(n_states) is not None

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
            for pi0 in (argmax_keep_np(q, None), smooth):
                starts.append((pi0, *self._start_np(pi0, A)))
            if state is not None:
                z, c = self._check_state(state, S, A)
                starts.append((argmax_keep_np(q + L[c[z]], None), z, c))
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


"""The log normaliser ``log Z(beta)`` of a Potts model on a graph, exact or by AIS.

``Z = sum_{x in {0..A-1}^S} exp(beta * sum_{(i, j) in E} w_ij [x_i == x_j])`` factorises over
the connected components of the graph (a state without edges contributes ``log A``). A
component is summed exactly by variable elimination (min-degree order, log-space tables) when
no intermediate table exceeds ``EXACT_BUDGET`` entries (``A^(treewidth + 1)``: a 10-wide grid
with A = 4 fits only just), or by plain enumeration when ``A^n`` does; a larger one is
estimated by annealed importance sampling on the prior alone (uniform start, ``Z_0 = A^n``;
linear path ``exp(t * beta * E(x))``, one checkerboard Gibbs sweep per temperature
over a greedy colouring of the component), with a fixed seed so that the estimate (and every
``log_prob`` built on it) is deterministic, and its standard error from the particle weights
(delta method on the log of their mean).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components
from scipy.special import logsumexp

__all__ = ["EXACT_BUDGET", "LogNormaliser", "potts_log_normaliser"]

#: Exact sums may hold tables of at most this many entries (``A^n`` configurations for
#: enumeration, ``A^(clique size)`` for variable elimination).
EXACT_BUDGET = 2**22
#: Configurations scored per chunk of the exact sum.
_CHUNK = 2**16
#: AIS settings for components beyond the budget (particles x temperatures), and its seed.
AIS_PARTICLES, AIS_TEMPERATURES, AIS_SEED = 128, 400, 20_261_222


@dataclass(frozen=True)
class LogNormaliser:
    """``log Z`` with its standard error (0 when exact) and whether it was estimated."""

    value: float
    stderr: float = 0.0
    estimated: bool = False


def _exact(edges: np.ndarray, strength: np.ndarray, n: int, A: int) -> float:
    """log Z of one component of ``n`` states (edges relabelled 0..n-1) by enumeration."""
    total = []
    powers = A ** np.arange(n - 1, -1, -1, dtype=np.int64)
    for start in range(0, A**n, _CHUNK):
        codes = np.arange(start, min(start + _CHUNK, A**n), dtype=np.int64)
        x = (codes[:, None] // powers) % A  # (N, n) lexicographic configurations
        energy = (x[:, edges[:, 0]] == x[:, edges[:, 1]]).astype(np.float64) @ strength
        total.append(logsumexp(energy))
    return float(logsumexp(total))


def _eliminate(edges: np.ndarray, strength: np.ndarray, n: int, A: int) -> float | None:
    """log Z of one component by variable elimination, or None when a table would exceed
    :data:`EXACT_BUDGET` entries."""
    eye = np.eye(A)
    factors = [((int(i), int(j)), w * eye) for (i, j), w in zip(edges, strength, strict=True)]
    remaining, total = set(range(n)), 0.0
    while remaining:
        scopes = {u: set() for u in remaining}
        for vs, _ in factors:
            for u in vs:
                scopes[u].update(vs)
        v = min(remaining, key=lambda u: (len(scopes[u]), u))
        vars_ = sorted(scopes[v] | {v})
        if A ** len(vars_) > EXACT_BUDGET:
            return None
        table = np.zeros((A,) * len(vars_))
        keep = []
        for vs, f in factors:
            if v not in vs:
                keep.append((vs, f))
                continue
            order = np.argsort(vs)
            shape = [A if u in vs else 1 for u in vars_]
            table = table + np.transpose(f, order).reshape(shape)
        reduced = logsumexp(table, axis=vars_.index(v))
        remaining.discard(v)
        rest = tuple(u for u in vars_ if u != v)
        factors = keep + ([(rest, reduced)] if rest else [])
        if not rest:
            total += float(reduced)
    return total


def _colouring(edges: np.ndarray, n: int) -> list[np.ndarray]:
    """Greedy colour classes (independent sets) of an n-state graph."""
    neighbours = [[] for _ in range(n)]
    for i, j in edges.tolist():
        neighbours[i].append(j)
        neighbours[j].append(i)
    colour = np.full(n, -1)
    for s in range(n):
        used = {colour[t] for t in neighbours[s]}
        colour[s] = next(c for c in range(n + 1) if c not in used)
    return [np.flatnonzero(colour == c) for c in range(colour.max() + 1)]


def _ais(edges: np.ndarray, strength: np.ndarray, n: int, A: int) -> tuple[float, float]:
    """(log Z estimate, its standard error) of one component by AIS on the prior alone."""
    rng = np.random.default_rng(AIS_SEED)
    P = AIS_PARTICLES
    W = csr_array((np.concatenate([strength, strength]),
                   (np.concatenate([edges[:, 0], edges[:, 1]]),
                    np.concatenate([edges[:, 1], edges[:, 0]]))), shape=(n, n))
    rows = [W[block] for block in _colouring(edges, n)]  # sparse couplings of each class
    x = rng.integers(0, A, size=(P, n))
    log_w = np.zeros(P)
    classes = _colouring(edges, n)
    eye = np.eye(A)
    temps = np.linspace(0.0, 1.0, AIS_TEMPERATURES + 1)

    def energy(x):
        return (x[:, edges[:, 0]] == x[:, edges[:, 1]]).astype(np.float64) @ strength

    for t0, t1 in zip(temps[:-1], temps[1:], strict=True):
        log_w += (t1 - t0) * energy(x)
        onehot = eye[x].transpose(1, 0, 2).reshape(n, P * A)  # (n, P A)
        for block, w_rows in zip(classes, rows, strict=True):
            field = t1 * (w_rows @ onehot).reshape(len(block), P, A).transpose(1, 0, 2)
            field -= field.max(-1, keepdims=True)
            p = np.exp(field)
            cdf = p.cumsum(-1)
            u = rng.random((P, len(block), 1)) * cdf[..., -1:]
            x[:, block] = np.minimum((cdf < u).sum(-1), A - 1)
            onehot[block] = eye[x[:, block]].transpose(1, 0, 2).reshape(len(block), P * A)
    top = log_w.max()
    w = np.exp(log_w - top)
    estimate = n * math.log(A) + top + math.log(w.mean())
    stderr = float(w.std(ddof=1) / (math.sqrt(P) * w.mean()))
    return float(estimate), stderr


def potts_log_normaliser(edges: np.ndarray, weights: np.ndarray, beta: float, S: int,
                         A: int) -> LogNormaliser:
    """``log Z`` of the Potts model ``exp(beta * sum_e w_e [x_i == x_j])`` on S states with A
    values, by components: exact within :data:`EXACT_BUDGET`, else AIS (module docstring)."""
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    strength = beta * np.asarray(weights, dtype=np.float64)
    keep = strength != 0
    edges, strength = edges[keep], strength[keep]
    graph = csr_array((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(S, S))
    n_comp, comp = connected_components(graph, directed=False)
    value, var, estimated = 0.0, 0.0, False
    for c in range(n_comp):
        states = np.flatnonzero(comp == c)
        n = len(states)
        if n == 1:
            value += math.log(A)
            continue
        relabel = np.full(S, -1)
        relabel[states] = np.arange(n)
        inside = comp[edges[:, 0]] == c
        e, w = relabel[edges[inside]], strength[inside]
        if A**n <= min(2**16, EXACT_BUDGET):
            value += _exact(e, w, n, A)
            continue
        eliminated = _eliminate(e, w, n, A)
        if eliminated is not None:
            value += eliminated
            continue
        est, se = _ais(e, w, n, A)
        value, var, estimated = value + est, var + se**2, True
    return LogNormaliser(value, math.sqrt(var), estimated)

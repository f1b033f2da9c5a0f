"""The Potts MAP solvers: ICM, alpha-expansion, max-product BP (see :mod:`pgm.mrf`)."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import breadth_first_order, maximum_flow
from torch import Tensor

from ..checks import beats
from ..errors import ModelError
from .problem import (
    _CAP_TOTAL,
    _INF_CAP,
    METHODS,
    _improves,
    _out,
    _positive_int,
    _Problem,
)

__all__ = ["alpha_expansion", "icm", "max_product_bp", "potts_score", "solve"]




# --------------------------------------------------------------------------------------------
# ICM
# --------------------------------------------------------------------------------------------


def _icm(p: _Problem, labels: np.ndarray, max_sweeps: int) -> np.ndarray:
    labels = labels.copy()
    if p.E == 0 or p.beta == 0.0:  # independent states: one sweep is the exact optimum
        classes = [(np.arange(p.S), np.zeros(0, np.int64), np.zeros(0, np.int64),
                    np.zeros(0))]
    else:
        classes = p.colour_classes()
    for _ in range(max_sweeps):
        changed = False
        for states, base, nbr, strength in classes:
            n = states.size
            scores = p.unary[states]
            if nbr.size:
                scores = scores + np.bincount(base + labels[nbr], weights=strength,
                                              minlength=n * p.A).reshape(n, p.A)
            rows = np.arange(n)
            best = scores.argmax(axis=1)
            best_score = scores[rows, best]
            cur_score = scores[rows, labels[states]]
            change = beats(best_score, cur_score)
            if change.any():
                labels[states[change]] = best[change]
                changed = True
        if not changed:
            break
    return labels


def icm(unary: Tensor, edges: Tensor, weights: Tensor, beta: float, init: Tensor | None = None,
        max_sweeps: int = 100) -> Tensor:
    """Iterated conditional modes: local ascent of the Potts energy ``F``.

    Each update sets a state to ``argmax_a U[s, a] + beta * sum_{j ~ s} w_sj [pi_j == a]``
    given its neighbours' current labels, keeping the current label unless another one beats it
    by more than ``TIE_RTOL`` (relative), so ``F`` never decreases and the result is
    deterministic. A sweep visits the colour classes of a greedy graph colouring in turn and
    updates all states of one class at once (they are pairwise non-adjacent, so this equals a
    sequential sweep in that order; a grid gets the checkerboard). Stops after a sweep that
    changes nothing, or after ``max_sweeps`` sweeps.

    Args:
        unary: (S, A) float64, ``-inf`` for impossible labels.
        edges: (E, 2) int64 undirected state pairs. weights: (E,) ``>= 0``. beta: ``>= 0``.
        init: (S,) int64 start labeling; None: the per-state argmax of ``unary``.
        max_sweeps: the most sweeps to run.

    Returns:
        (S,) int64 labels with ``F(labels) >= F(init)``.
    """
    p = _Problem(unary, edges, weights, beta)
    return _out(_icm(p, p.start(init), _positive_int(max_sweeps, "max_sweeps")))


# --------------------------------------------------------------------------------------------
# Alpha-expansion
# --------------------------------------------------------------------------------------------


def _expansion_move(p: _Problem, labels: np.ndarray, alpha: int) -> np.ndarray:
    """The best alpha-expansion of ``labels`` (up to capacity rounding), by one s-t min cut.

    Binary variable ``x_s = 1``: state s switches to ``alpha``; ``x_s = 0``: it keeps
    ``labels[s]``. Minimise ``-F``: unary costs ``D_s(0) = -U[s, l_s]``, ``D_s(1) = -U[s, alpha]``;
    on edge ``(i, j)`` with ``c = beta w``, up to the constant ``-c``, the cost is
    ``V(x_i, x_j) = c [labels differ]``, i.e. ``V00 = c[l_i != l_j]``, ``V01 = c[l_i != alpha]``,
    ``V10 = c[l_j != alpha]``, ``V11 = 0``: submodular by the triangle inequality. It decomposes
    as ``V00 + (V10 - V00) x_i - V10 x_j + (V01 + V10 - V00) (1 - x_i) x_j``. Source side means
    ``x = 0``: ``source -> s`` carries ``D_s(1)``, ``s -> sink`` carries ``D_s(0)``, and
    ``i -> j`` carries ``V01 + V10 - V00 >= 0``.
    """
    S = p.S
    i, j = p.edges[:, 0], p.edges[:, 1]
    li, lj = labels[i], labels[j]
    v00 = p.c * (li != lj)
    v01 = p.c * (li != alpha)
    v10 = p.c * (lj != alpha)
    pair_cap = v01 + v10 - v00
    pair_unary = (np.bincount(i, weights=v10 - v00, minlength=S)
                  - np.bincount(j, weights=v10, minlength=S))  # cost added when x_s = 1

    rows = np.arange(S)
    d0 = -p.unary[rows, labels]
    d1 = -p.unary[rows, alpha]
    inf0, inf1 = np.isinf(d0), np.isinf(d1)
    both = inf0 & inf1  # score -inf either way: let only the edges decide
    cost0 = np.where(both | inf0, 0.0, d0)
    cost1 = np.where(both, 0.0, np.where(inf1, 0.0, d1)) + pair_unary
    m = np.minimum(cost0, cost1)
    src = cost1 - m  # paid when x_s = 1
    snk = cost0 - m  # paid when x_s = 0
    free = ~(inf0 ^ inf1)
    src = np.where(free, src, 0.0)
    snk = np.where(free, snk, 0.0)

    total = float(src.sum() + snk.sum() + pair_cap.sum())
    scale = _CAP_TOTAL / total if total > 0 else 1.0
    src_i = np.rint(src * scale).astype(np.int64)
    snk_i = np.rint(snk * scale).astype(np.int64)
    src_i[inf1 & ~inf0] = _INF_CAP  # alpha forbidden at s: x_s must stay 0
    snk_i[inf0 & ~inf1] = _INF_CAP  # current label forbidden, alpha allowed: x_s must be 1
    pair_i = np.rint(pair_cap * scale).astype(np.int64)

    source, sink = S, S + 1
    tail = np.concatenate([np.full(S, source), rows, i])
    head = np.concatenate([rows, np.full(S, sink), j])
    cap = np.concatenate([src_i, snk_i, pair_i])
    keep = cap > 0
    graph = csr_array((cap[keep].astype(np.int32), (tail[keep], head[keep])),
                      shape=(S + 2, S + 2))
    graph.sum_duplicates()
    flow = maximum_flow(graph, source, sink).flow
    residual = csr_array(graph.astype(np.int64) - flow.astype(np.int64))
    residual.data = (residual.data > 0).astype(np.int8)
    residual.eliminate_zeros()
    reached = breadth_first_order(residual, source, directed=True, return_predecessors=False)
    switch = np.ones(S + 2, dtype=bool)
    switch[reached] = False
    return np.where(switch[:S], alpha, labels)


def _alpha_expansion(p: _Problem, labels: np.ndarray, max_cycles: int) -> np.ndarray:
    labels = _icm(p, labels, 100)
    if p.E == 0 or p.beta == 0.0:
        return labels  # ICM is exact for independent states
    score = p.score(labels)
    for _ in range(max_cycles):
        improved = False
        for alpha in range(p.A):
            if not np.isfinite(p.unary[:, alpha]).any():
                continue
            proposal = _expansion_move(p, labels, alpha)
            new_score = p.score(proposal)
            if _improves(new_score, score):
                labels, score, improved = proposal, new_score, True
        if not improved:
            break
    return labels


def alpha_expansion(unary: Tensor, edges: Tensor, weights: Tensor, beta: float,
                    init: Tensor | None = None, max_cycles: int = 20) -> Tensor:
    """Alpha-expansion (Boykov, Veksler & Zabih 2001) for the Potts energy ``F``.

    First runs :func:`icm` from ``init`` (None: the per-state argmax of U), so the result is
    never worse than ICM from the same start. Then cycles over the labels ``alpha``: each move
    lets every state either keep its label or switch to ``alpha``; the best such move is a
    submodular binary problem (Potts is a metric) solved exactly by one s-t min cut
    (``scipy.sparse.csgraph.maximum_flow`` on integer capacities: the finite ones scaled to a
    total of ``2**29`` units and rounded, a forbidden (``-inf``) choice given a capacity above
    every finite cut; the min cut is read off the residual graph by BFS from the source). Since
    rounding can make a move slightly suboptimal, ``F`` is recomputed in float64 and a move is
    accepted only if it raises ``F`` (beyond ``TIE_RTOL``). Stops after a full cycle without an
    accepted move, or after ``max_cycles`` cycles. A local optimum of expansion moves obeys the
    Potts factor-2 bound (Boykov et al. 2001, Thm 6.1): with ``F_up = sum_s max_a U[s, a] +
    beta sum_e w_e``, ``F_up - F <= 2 (F_up - F_opt)`` (up to the capacity rounding).

    Args:
        unary: (S, A) float64. edges: (E, 2) int64. weights: (E,). beta: ``>= 0``.
        init: (S,) int64 or None. max_cycles: the most cycles over all labels.

    Returns:
        (S,) int64 labels, ``F >= F(icm(init))``.
    """
    p = _Problem(unary, edges, weights, beta)
    return _out(_alpha_expansion(p, p.start(init), _positive_int(max_cycles, "max_cycles")))


# --------------------------------------------------------------------------------------------
# Max-product belief propagation
# --------------------------------------------------------------------------------------------


def _max_product_bp(p: _Problem, max_iter: int, damping: float) -> np.ndarray:
    """Decoded max-marginals of damped loopy max-sum BP (not yet polished).

    Messages are stored label-major, (A, 2E), for fast reductions over the few labels. With
    ``h = belief_i - m_ji`` (finite maximum: every state has a finite label), the normalised
    message is ``max(h, max h + c) - (max h + c) = max(h - max h, -c)``.
    """
    if p.E == 0 or p.beta == 0.0:
        return p.unary.argmax(axis=1).astype(np.int64)
    E, A, S = p.E, p.A, p.S
    i, j = p.edges[:, 0], p.edges[:, 1]
    src = np.concatenate([i, j])  # directed edge k: src[k] -> dst[k]
    dst = np.concatenate([j, i])
    rev = np.concatenate([np.arange(E, 2 * E), np.arange(E)])
    neg_c = -np.concatenate([p.c, p.c])
    unary_t = np.ascontiguousarray(p.unary.T)  # (A, S)
    msg = np.zeros((A, 2 * E))
    tol = 1e-10 * max(1.0, float(p.c.max()))

    def beliefs(msg: np.ndarray) -> np.ndarray:
        return unary_t + np.stack([np.bincount(dst, weights=msg[a], minlength=S)
                                   for a in range(A)])

    for _ in range(max_iter):
        h = beliefs(msg)[:, src] - msg[:, rev]
        h_max = h[0].copy()
        for a in range(1, A):
            np.maximum(h_max, h[a], out=h_max)
        new = np.maximum(h - h_max, neg_c)
        new *= 1.0 - damping
        new += damping * msg
        delta = float(np.abs(new - msg).max())
        msg = new
        if delta < tol:
            break
    return beliefs(msg).argmax(axis=0).astype(np.int64)


def max_product_bp(unary: Tensor, edges: Tensor, weights: Tensor, beta: float,
                   max_iter: int = 100, damping: float = 0.5,
                   init: Tensor | None = None) -> Tensor:
    """Loopy max-product belief propagation (log space) for the Potts energy ``F``.

    Messages on directed edges ``i -> j`` (all edges updated in parallel, vectorised)::

        m_ij(b) = max_a [U_i(a) + sum_{k ~ i, k != j} m_ki(a) + beta w_ij [a == b]]

    normalised to max 0, damped ``m <- damping m_old + (1 - damping) m_new``, until the largest
    change is below ``1e-10`` (relative to ``max beta w``) or ``max_iter`` iterations. Decoded by
    max-marginals ``argmax_a U_s(a) + sum_k m_ks(a)`` (exact on trees when the optimum is
    unique), then polished by :func:`icm`. The result is compared with ``icm(init)`` (init None:
    ICM from the per-state argmax) and the higher-scoring labeling is returned (BP's on ties),
    so it is never worse than ICM from the same start.

    Args:
        unary: (S, A) float64. edges: (E, 2) int64. weights: (E,). beta: ``>= 0``.
        max_iter: the most message-passing iterations. damping: in ``[0, 1)``.
        init: (S,) int64 or None.

    Returns:
        (S,) int64 labels.
    """
    p = _Problem(unary, edges, weights, beta)
    max_iter = _positive_int(max_iter, "max_iter")
    try:
        damping = float(damping)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"damping must be a number in [0, 1), got {damping!r}") from exc
    if not 0.0 <= damping < 1.0:
        raise ModelError(f"damping must be in [0, 1) (0: no damping), got {damping}")
    start = p.start(init)
    bp = _icm(p, _max_product_bp(p, max_iter, damping), 100)
    local = _icm(p, start, 100)
    return _out(local if _improves(p.score(local), p.score(bp)) else bp)


# --------------------------------------------------------------------------------------------
# Scores and dispatch
# --------------------------------------------------------------------------------------------


def potts_score(unary: Tensor, edges: Tensor, weights: Tensor, beta: float,
                labels: Tensor) -> float:
    """``F(labels) = sum_s U[s, labels_s] + beta sum_e w_e [labels_i == labels_j]`` (float64).

    Args:
        unary: (S, A). edges: (E, 2). weights: (E,). beta: ``>= 0``. labels: (S,) int64.

    Returns:
        The score, ``-inf`` if some state has an impossible label.
    """
    p = _Problem(unary, edges, weights, beta)
    return p.score(p.labels(labels, "labels"))


def solve(unary: Tensor, edges: Tensor, weights: Tensor, beta: float, init: Tensor | None = None,
          method: str = "expansion") -> Tensor:
    """MAP labeling of the Potts energy ``F`` by ``method`` in ``("icm", "expansion", "bp")``.

    Args:
        unary: (S, A). edges: (E, 2). weights: (E,). beta: ``>= 0``. init: (S,) or None.
        method: ``"icm"`` (:func:`icm`), ``"expansion"`` (:func:`alpha_expansion`, default) or
            ``"bp"`` (:func:`max_product_bp`), each with its default settings.

    Returns:
        (S,) int64 labels.
    """
    if method == "icm":
        return icm(unary, edges, weights, beta, init=init)
    if method == "expansion":
        return alpha_expansion(unary, edges, weights, beta, init=init)
    if method == "bp":
        return max_product_bp(unary, edges, weights, beta, init=init)
    raise ModelError(f"unknown method {method!r}; choose one of "
                     f"{', '.join(repr(m) for m in METHODS)}")

"""Compiled (numba) loops of the samplers, on the *support form* of a chain (:mod:`.support`).

The support form keeps, for each step ``(b, t)``, only the states the observation allows:
``sup[b, t, w]`` (-1 past the last one) with scaled evidence ``ev[b, t, w] = p(y_bt | s) /
max_s p(y_bt | s)``; transitions come from the environment's successor table ``idx`` (S, K)
and ``succ[a, s, k] = p(idx[s, k] | s, a)``, restricted to the allowed states by the edge
lists of :func:`successor_edges` (``(w, k, w')``: the k-th successor of slot w at t is slot w'
at t + 1). A step of the forward recursion costs O(edges) <= O(W K), without branches.

Messages (float64): ``alpha[b, t]`` the normalised filter p(s_t | y_1..t), ``logc[b, t]`` its log
normaliser (so ``log p(y_b) = sum_t logc[b, t] + shift[b]``), ``beta[b, t]`` the backward
message p(y_t+1.. | s_t) normalised on its own (only ratios at one time step are used, so its
scale never enters a likelihood); ``cinv[b, t] = 1 / c_t`` for the candidate filters of the
collapsed scoring (:mod:`.messages`).

Randomness comes in as uniforms drawn by the caller (reproducible generators); every draw is
an inverse-CDF draw from exact (unnormalised) weights.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_FAST = {"contract", "reassoc", "nsz", "arcp"}  # no nnan/ninf: -inf is a value here
_jit = njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST)
_inline = njit(cache=True, nogil=True, error_model="numpy", fastmath=_FAST, inline="always")


@_inline
def _draw(weights, n, u):
    """Index drawn from the first ``n`` non-negative ``weights`` by the uniform ``u``."""
    total = 0.0
    for i in range(n):
        total += weights[i]
    target = u * total
    acc = 0.0
    for i in range(n):
        acc += weights[i]
        if target < acc:
            return i
    for i in range(n - 1, -1, -1):  # u * total rounded up to the total: the last positive one
        if weights[i] > 0:
            return i
    return n - 1


@_inline
def _prob(rows, idx, i, j):
    """P[i, j] from a row table ``rows`` (S, K) on the successor table (slots summed)."""
    p = 0.0
    for k in range(idx.shape[1]):
        if idx[i, k] == j:
            p += rows[i, k]
    return p


@_jit
def successor_edges(sup, lengths, idx):
    """The transitions between allowed states as edge lists per step: ``(ptr, edges)`` with
    ``edges[e] = (w, k, w')`` for ``ptr[b * T + t] <= e < ptr[b * T + t + 1]`` whenever
    ``sup[b, t + 1, w'] == idx[sup[b, t, w], k]`` (the k-th successor of slot w is allowed at
    t + 1), ordered by w; ``ptr`` (B T + 1,) int64, ``edges`` (E, 3) uint32."""
    B, T, W = sup.shape
    S, K = idx.shape
    where = np.full(S, -1, dtype=np.int64)
    ptr = np.zeros(B * T + 1, dtype=np.int64)
    edges = np.empty((0, 3), dtype=np.uint32)
    for fill in range(2):  # count, then fill
        n = 0
        for b in range(B):
            for t in range(T):
                ptr[b * T + t] = n
                if t >= lengths[b] - 1:
                    continue
                for w in range(W):
                    if sup[b, t + 1, w] < 0:
                        break
                    where[sup[b, t + 1, w]] = w
                for w in range(W):
                    if sup[b, t, w] < 0:
                        break
                    for k in range(K):
                        j = where[idx[sup[b, t, w], k]]
                        if j >= 0:
                            if fill:
                                edges[n, 0], edges[n, 1], edges[n, 2] = w, k, j
                            n += 1
                for w in range(W):
                    if sup[b, t + 1, w] < 0:
                        break
                    where[sup[b, t + 1, w]] = -1
        ptr[B * T] = n
        if not fill:
            edges = np.empty((n, 3), dtype=np.uint32)
    return ptr, edges


@_inline
def _step(msg, r, b, u, sup, ev, eptr, edges, rows):
    """msg[r, u + 1] = normalised (msg[r, u] P) * e at step u + 1 of trajectory b, ``P`` given
    by its successor rows ``rows`` (S, K); returns the normaliser (0: impossible).
    (Indices, not row views: a view per step would cost reference counting.)"""
    W, T = sup.shape[2], sup.shape[1]
    for w in range(W):
        msg[r, u + 1, w] = 0.0
    for e in range(eptr[b * T + u], eptr[b * T + u + 1]):
        w = edges[e, 0]
        msg[r, u + 1, edges[e, 2]] += msg[r, u, w] * rows[sup[b, u, w], edges[e, 1]]
    total = 0.0
    for w in range(W):
        msg[r, u + 1, w] *= ev[b, u + 1, w]
        total += msg[r, u + 1, w]
    if total <= 0.0:
        return 0.0
    inv = 1.0 / total
    for w in range(W):
        msg[r, u + 1, w] *= inv
    return total


@_jit
def forward(b, start, upto, sup, ev, eptr, edges, rows, init, alpha, logc, cinv):
    """Refill alpha[b, t], logc[b, t] for start < t <= upto (t >= 0 when start < 0) under the
    chain of successor rows ``rows`` (S, K), and ``cinv = exp(-logc)`` there. False if the
    trajectory is impossible."""
    W = sup.shape[2]
    if start < 0:
        total = 0.0
        for w in range(W):
            i = sup[b, 0, w]
            alpha[b, 0, w] = 0.0 if i < 0 else init[i] * ev[b, 0, w]
            total += alpha[b, 0, w]
        if total <= 0.0:
            return False
        for w in range(W):
            alpha[b, 0, w] /= total
        logc[b, 0], cinv[b, 0] = math.log(total), 1.0 / total
        start = 0
    for u in range(start, upto):
        c = _step(alpha, b, b, u, sup, ev, eptr, edges, rows)
        if c <= 0.0:
            return False
        logc[b, u + 1], cinv[b, u + 1] = math.log(c), 1.0 / c  # inf if c < 1e-308: unread
    return True


@_jit
def backward(b, stop, down, sup, ev, lengths, eptr, edges, rows, beta):
    """Refill beta[b, t] for down <= t <= stop (from beta[b, stop + 1]; from the last step
    when stop >= L - 1)."""
    T, W = sup.shape[1], sup.shape[2]
    L = lengths[b]
    if stop >= L - 1:
        for w in range(W):
            beta[b, L - 1, w] = 1.0 if sup[b, L - 1, w] >= 0 else 0.0
        stop = L - 2
    for u in range(stop, down - 1, -1):
        for w in range(W):
            beta[b, u, w] = 0.0
        for e in range(eptr[b * T + u], eptr[b * T + u + 1]):
            w, j = edges[e, 0], edges[e, 2]
            beta[b, u, w] += rows[sup[b, u, w], edges[e, 1]] * ev[b, u + 1, j] * beta[b, u + 1, j]
        total = 0.0
        for w in range(W):
            total += beta[b, u, w]
        if total > 0.0:
            for w in range(W):
                beta[b, u, w] /= total


@_inline
def _dot(x, y):
    acc = 0.0
    for w in range(x.shape[0]):
        acc += x[w] * y[w]
    return acc


#: Candidate actions scored together: a fixed width, so the inner loops vectorise.
LANES = 4


@_inline
def _propagate(s, b, u, sup, eptr, edges, rows, q, v, tmp):
    """tmp[:, l] += v[:, l] P_l (before the evidence) at step u of trajectory b for every lane
    l, P_l being the current chain (successor rows ``rows``) with the row of s replaced by the
    lane's candidate (``q[k, l]`` its probability of the k-th successor)."""
    T = sup.shape[1]
    for e in range(eptr[b * T + u], eptr[b * T + u + 1]):
        w, k, j = edges[e, 0], edges[e, 1], edges[e, 2]
        i = sup[b, u, w]
        if i == s:
            for lane in range(LANES):
                tmp[j, lane] += v[w, lane] * q[k, lane]
        else:
            p = rows[i, k]
            for lane in range(LANES):
                tmp[j, lane] += v[w, lane] * p


@_jit  # not inlined: its loop keeps its registers
def _window(s, b, lo, hi, sup, ev, eptr, edges, rows, alpha, logc, cinv, q, v, tmp, lacc):
    """Run the lanes' filters over steps lo..hi of trajectory b from ``alpha[b, lo]``, scaled
    by the current policy's normalisers: ``v[:, l] exp(lacc[l])`` = alpha'_u prod_u' c'/c
    (exact rescaling against under- and overflow; a lane that makes the trajectory impossible
    stays 0)."""
    W = sup.shape[2]
    total = np.empty(LANES)
    for lane in range(LANES):
        lacc[lane] = 0.0
        for w in range(W):
            v[w, lane], tmp[w, lane] = alpha[b, lo, w], 0.0
    for u in range(lo, hi + 1):
        _propagate(s, b, u, sup, eptr, edges, rows, q, v, tmp)
        lc = logc[b, u + 1]
        tiny = lc <= -700.0  # 1 / c would overflow: normalise explicitly
        inv = 1.0 if tiny else cinv[b, u + 1]
        for lane in range(LANES):
            total[lane] = 0.0
        for w in range(W):
            scale = ev[b, u + 1, w] * inv
            for lane in range(LANES):
                x = tmp[w, lane] * scale
                v[w, lane], tmp[w, lane] = x, 0.0
                total[lane] += x
        for lane in range(LANES):
            t = total[lane]
            if t > 0.0 and (tiny or t < 1e-100 or t > 1e100):
                for w in range(W):
                    v[w, lane] /= t
                lacc[lane] += math.log(t) - (lc if tiny else 0.0)


@_inline
def _score_block(s, lanes, n, t_ptr, t_b, t_lo, t_hi, sup, ev, eptr, edges, succ, rows, alpha,
                 logc, cinv, beta, q, v, tmp, lacc, out):
    """Add to out[lanes[l]], l < n, the log likelihood ratios of the candidates in ``lanes``
    (LANES entries, padded by repeats) over the touch list of s (-inf: impossible)."""
    W, K = sup.shape[2], q.shape[0]
    for lane in range(LANES):
        for k in range(K):
            q[k, lane] = succ[lanes[lane], s, k]
    for t in range(t_ptr[s], t_ptr[s + 1]):
        live = False
        for lane in range(n):
            live |= out[lanes[lane]] != -math.inf
        if not live:
            return
        b, lo, hi = t_b[t], t_lo[t], t_hi[t]
        _window(s, b, lo, hi, sup, ev, eptr, edges, rows, alpha, logc, cinv, q, v, tmp, lacc)
        ref = math.log(_dot(alpha[b, hi + 1], beta[b, hi + 1]))
        for lane in range(n):
            d = 0.0
            for w in range(W):
                d += v[w, lane] * beta[b, hi + 1, w]
            a = lanes[lane]
            out[a] = out[a] + lacc[lane] + math.log(d) - ref if d > 0.0 else -math.inf


@_jit
def score_entry(s, A, t_ptr, t_b, t_lo, t_hi, sup, ev, eptr, edges, succ, pol, rows, alpha,
                logc, cinv, beta, v, tmp, out):
    """out[a] = log p(y | pol with pol[s] = a) - log p(y | pol) (-inf: impossible), summed
    over the trajectories whose posterior can visit s (the windows [t_lo, t_hi] of the touch
    list of s); the candidates run LANES at a time (``v``, ``tmp`` (W, LANES) scratch). The
    current action's entry is 0 and costs nothing."""
    cand = np.empty(A, dtype=np.int64)
    lanes = np.empty(LANES, dtype=np.int64)
    q = np.empty((succ.shape[2], LANES))
    lacc = np.empty(LANES)
    m = 0
    for a in range(A):
        out[a] = 0.0
        if a != pol[s]:
            cand[m] = a
            m += 1
    for start in range(0, m, LANES):
        n = min(LANES, m - start)
        for lane in range(LANES):
            lanes[lane] = cand[start + min(lane, n - 1)]
        _score_block(s, lanes, n, t_ptr, t_b, t_lo, t_hi, sup, ev, eptr, edges, succ, rows,
                     alpha, logc, cinv, beta, q, v, tmp, lacc, out)


@_jit
def refresh(s, t_ptr, t_b, t_lo, t_hi, sup, ev, lengths, eptr, edges, succ, pol, rows, init,
            alpha, logc, cinv, beta):
    """Set ``rows[s]`` to action ``pol[s]``'s and refresh the messages of the trajectories
    touching s; False if one became impossible (the caller made sure it did not)."""
    rows[s] = succ[pol[s], s]
    ok = True
    for n in range(t_ptr[s], t_ptr[s + 1]):
        b, lo, hi = t_b[n], t_lo[n], t_hi[n]
        ok &= forward(b, lo, lengths[b] - 1, sup, ev, eptr, edges, rows, init, alpha, logc, cinv)
        backward(b, hi, 0, sup, ev, lengths, eptr, edges, rows, beta)
    return ok


@_inline
def _valid(b, upto, down, sup, ev, lengths, eptr, edges, rows, init, alpha, logc, cinv, beta,
           fv, bv):
    """Bring the lazily refreshed messages of trajectory b up to date where needed: alpha and
    logc for t <= upto (valid for t <= fv[b]), beta for t >= down (valid for t >= bv[b])."""
    if fv[b] < upto:
        forward(b, fv[b], upto, sup, ev, eptr, edges, rows, init, alpha, logc, cinv)
        fv[b] = upto
    if bv[b] > down:
        backward(b, bv[b] - 1, down, sup, ev, lengths, eptr, edges, rows, beta)
        bv[b] = down


@_inline
def _prior_draw(s, lp, unary, nb_ptr, nb_idx, nb_w, pol, p, record, u):
    """Add the prior's conditional (unary + Potts couplings to the neighbours' actions) to the
    log weights ``lp`` (A,) of state s, write the normalised log conditional to ``record`` and
    return the inverse-CDF draw by ``u`` (``p`` scratch)."""
    A = lp.shape[0]
    top = -math.inf
    for a in range(A):
        lp[a] += unary[s, a]
        for m in range(nb_ptr[s], nb_ptr[s + 1]):
            if pol[nb_idx[m]] == a:
                lp[a] += nb_w[m]
        top = max(top, lp[a])
    total = 0.0
    for a in range(A):
        p[a] = math.exp(lp[a] - top) if lp[a] > -math.inf else 0.0
        total += p[a]
    for a in range(A):
        record[a] = lp[a] - top - math.log(total) if p[a] > 0 else -math.inf
    return _draw(p, A, u)


@_jit
def compiled_sweep(order, u, A, unary, nb_ptr, nb_idx, nb_w, t_ptr, t_b, t_lo, t_hi, sup, ev,
                   lengths, eptr, edges, succ, pol, rows, init, alpha, logc, cinv, beta, record):
    """A collapsed sweep under a prior with unary ``unary`` (S, A) and Potts couplings
    ``nb_w`` (already times beta) on a CSR neighbour list: ``record[n]`` gets the normalised
    log conditional of update n; ``pol`` is updated in place. An accepted change only marks
    the messages it invalidates (after step t_lo forward, up to t_hi backward, per touched
    trajectory); they are recomputed when a later update reads them, all by the end."""
    W = sup.shape[2]
    v, tmp = np.empty((W, LANES)), np.empty((W, LANES))
    lik = np.empty(A)
    p = np.empty(A)
    fv, bv = lengths - 1, np.zeros_like(lengths)
    for n in range(order.shape[0]):
        s = order[n]
        for t in range(t_ptr[s], t_ptr[s + 1]):
            _valid(t_b[t], t_hi[t] + 1, t_hi[t] + 1, sup, ev, lengths, eptr, edges, rows, init,
                   alpha, logc, cinv, beta, fv, bv)
        score_entry(s, A, t_ptr, t_b, t_lo, t_hi, sup, ev, eptr, edges, succ, pol, rows, alpha,
                    logc, cinv, beta, v, tmp, lik)
        new = _prior_draw(s, lik, unary, nb_ptr, nb_idx, nb_w, pol, p, record[n], u[n])
        if new != pol[s]:  # possible: its conditional is positive
            pol[s] = new
            rows[s] = succ[new, s]
            for t in range(t_ptr[s], t_ptr[s + 1]):
                fv[t_b[t]] = min(fv[t_b[t]], t_lo[t])
                bv[t_b[t]] = max(bv[t_b[t]], t_hi[t] + 1)
    for b in range(lengths.shape[0]):
        _valid(b, lengths[b] - 1, 0, sup, ev, lengths, eptr, edges, rows, init, alpha, logc,
               cinv, beta, fv, bv)


@_jit
def ffbs(bs, rows, table, sup, ev, lengths, idx, eptr, edges, succ, init, u, paths, counts,
         q):
    """Forward-filter backward-sample the states and actions of trajectories ``bs`` under the
    (S, A) action table ``table`` (``rows`` (S, K) its successor probabilities). Writes paths
    (B, T) (-1 past the length), adds action counts to ``counts`` (S, A) (not the last action,
    which carries no information) and ``log T[a, s_t, s_t+1]`` per state to ``q`` (S, A) (the
    data-augmentation table; -inf where impossible). Returns the summed log-likelihood (-inf
    where a trajectory is impossible). ``u`` (B, T, 2) uniforms."""
    B, T, W = sup.shape
    S, A = table.shape
    K = idx.shape[1]
    msg = np.empty((1, T, W))  # the filter, as one row for _step
    alpha = msg[0]
    wts = np.empty(max(W, A))
    total_ll = 0.0
    for b in bs:
        L = lengths[b]
        total = 0.0
        for w in range(W):
            i = sup[b, 0, w]
            alpha[0, w] = 0.0 if i < 0 else init[i] * ev[b, 0, w]
            total += alpha[0, w]
        if total <= 0.0:
            return -math.inf
        alpha[0] /= total
        total_ll += math.log(total)
        for t in range(L - 1):
            c = _step(msg, 0, b, t, sup, ev, eptr, edges, rows)
            if c <= 0.0:
                return -math.inf
            total_ll += math.log(c)
        paths[b, :] = -1
        slot = _draw(alpha[L - 1], W, u[b, L - 1, 0])
        nxt = sup[b, L - 1, slot]
        paths[b, L - 1] = nxt
        for t in range(L - 2, -1, -1):
            for w in range(W):
                i = sup[b, t, w]
                wts[w] = 0.0 if i < 0 else alpha[t, w] * _prob(rows, idx, i, nxt)
            s = sup[b, t, _draw(wts, W, u[b, t, 0])]
            for a in range(A):
                p = 0.0
                for k in range(K):
                    if idx[s, k] == nxt:
                        p += succ[a, s, k]
                wts[a] = table[s, a] * p
                q[s, a] += math.log(p) if p > 0 else -math.inf
            counts[s, _draw(wts, A, u[b, t, 1])] += 1.0
            paths[b, t] = s
            nxt = s
    return total_ll


@_jit
def mrf_sweep(order, u, q, unary, nb_ptr, nb_idx, nb_w, pol, record):
    """A Gibbs sweep of ``pol`` under ``q[s, a] + unary[s, a] + sum_nb w [a == pol_nb]`` (the
    policy given sampled paths); ``record[n]`` gets the normalised log conditional."""
    A = q.shape[1]
    lp = np.empty(A)
    p = np.empty(A)
    for n in range(order.shape[0]):
        s = order[n]
        lp[:] = q[s]
        pol[s] = _prior_draw(s, lp, unary, nb_ptr, nb_idx, nb_w, pol, p, record[n], u[n])

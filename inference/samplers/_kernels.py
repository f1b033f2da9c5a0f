"""Compiled (numba) loops of the samplers, on the *support form* of a chain (:mod:`.support`).

The support form keeps, for each step ``(b, t)``, only the states the observation allows:
``sup[b, t, w]`` (-1 past the last one) with scaled evidence ``ev[b, t, w] = p(y_bt | s) /
max_s p(y_bt | s)``; transitions come from the environment's successor table ``idx`` (S, K)
and ``succ[a, s, k] = p(idx[s, k] | s, a)``. A step of the forward recursion costs O(W K),
with a dense (S,) scratch vector that is zero between calls.

Messages (float64): ``alpha[b, t]`` the normalised filter p(s_t | y_1..t), ``logc[b, t]`` its log
normaliser (so ``log p(y_b) = sum_t logc[b, t] + shift[b]``), ``beta[b, t]`` the backward
message p(y_t+1.. | s_t) normalised on its own (only ratios at one time step are used, so its
scale never enters a likelihood).

Randomness comes in as uniforms drawn by the caller (reproducible generators); every draw is
an inverse-CDF draw from exact (unnormalised) weights.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_jit = njit(cache=True, nogil=True, error_model="numpy")
_inline = njit(cache=True, nogil=True, error_model="numpy", inline="always")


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


@_inline
def _step(v, out, b, u, sup, ev, idx, rows, scratch):
    """out = normalised (v P) * e at step u + 1 of trajectory b, ``P`` given by its successor
    rows ``rows`` (S, K); returns log of the normaliser (-inf if zero)."""
    W, K = sup.shape[2], idx.shape[1]
    for w in range(W):
        i = sup[b, u, w]
        if i < 0:
            break
        x = v[w]
        if x == 0.0:
            continue
        for k in range(K):
            scratch[idx[i, k]] += x * rows[i, k]
    total = 0.0
    for w in range(W):
        j = sup[b, u + 1, w]
        out[w] = 0.0 if j < 0 else scratch[j] * ev[b, u + 1, w]
        total += out[w]
    for w in range(W):
        i = sup[b, u, w]
        if i < 0:
            break
        for k in range(K):
            scratch[idx[i, k]] = 0.0
    if total <= 0.0:
        return -math.inf
    for w in range(W):
        out[w] /= total
    return math.log(total)


@_jit
def forward(b, start, sup, ev, lengths, idx, rows, init, alpha, logc, scratch):
    """Refill alpha[b, t], logc[b, t] for t > start (t >= 0 when start < 0) under the chain of
    successor rows ``rows`` (S, K). False if the trajectory is impossible."""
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
        logc[b, 0] = math.log(total)
        start = 0
    for u in range(start, lengths[b] - 1):
        lc = _step(alpha[b, u], alpha[b, u + 1], b, u, sup, ev, idx, rows, scratch)
        if lc == -math.inf:
            return False
        logc[b, u + 1] = lc
    return True


@_jit
def backward(b, stop, sup, ev, lengths, idx, rows, beta, scratch):
    """Refill beta[b, t] for t <= stop (from beta[b, stop + 1]; all t when stop >= L - 1)."""
    W, K = sup.shape[2], idx.shape[1]
    L = lengths[b]
    if stop >= L - 1:
        for w in range(W):
            beta[b, L - 1, w] = 1.0 if sup[b, L - 1, w] >= 0 else 0.0
        stop = L - 2
    for u in range(stop, -1, -1):
        for w in range(W):
            j = sup[b, u + 1, w]
            if j < 0:
                break
            scratch[j] = ev[b, u + 1, w] * beta[b, u + 1, w]
        total = 0.0
        for w in range(W):
            i = sup[b, u, w]
            if i < 0:
                beta[b, u, w] = 0.0
                continue
            acc = 0.0
            for k in range(K):
                acc += rows[i, k] * scratch[idx[i, k]]
            beta[b, u, w] = acc
            total += acc
        for w in range(W):
            j = sup[b, u + 1, w]
            if j < 0:
                break
            scratch[j] = 0.0
        if total > 0.0:
            for w in range(W):
                beta[b, u, w] /= total


@_inline
def _dot(x, y):
    acc = 0.0
    for w in range(x.shape[0]):
        acc += x[w] * y[w]
    return acc


@_inline
def _scatter_candidates(s, b, u, sup, idx, succ, pol, live, v, cs):
    """cs[a] += v[a] P_a at step u of trajectory b for every live candidate a, where P_a is
    the chain with pol[s] = a (rows of other states shared by all candidates)."""
    W, K, A = sup.shape[2], idx.shape[1], v.shape[0]
    for w in range(W):
        i = sup[b, u, w]
        if i < 0:
            break
        if i == s:
            for a in range(A):
                if live[a] and v[a, w] != 0.0:
                    for k in range(K):
                        cs[a, idx[i, k]] += v[a, w] * succ[a, i, k]
        else:
            pa = pol[i]
            for k in range(K):
                j, p = idx[i, k], succ[pa, i, k]
                for a in range(A):
                    if live[a]:
                        cs[a, j] += v[a, w] * p


@_jit
def score_entry(s, A, t_ptr, t_b, t_lo, t_hi, sup, ev, idx, succ, pol, alpha, logc, beta,
                cs, v, tmp, out):
    """out[a] = log p(y | pol with pol[s] = a) - log p(y | pol), summed over the trajectories
    whose posterior can visit s (the windows [t_lo, t_hi] of the touch list of s); all
    candidates are propagated together (``v``, ``tmp`` (A, W), ``cs`` (A, S) zero scratch)."""
    W, K = sup.shape[2], idx.shape[1]
    live = np.empty(A, dtype=np.bool_)
    acc = np.empty(A)
    cur = pol[s]
    for a in range(A):
        out[a] = 0.0
    for n in range(t_ptr[s], t_ptr[s + 1]):
        b, lo, hi = t_b[n], t_lo[n], t_hi[n]
        for a in range(A):
            live[a] = a != cur and out[a] != -math.inf
            acc[a] = 0.0
            if live[a]:
                v[a, :] = alpha[b, lo]
        for u in range(lo, hi + 1):
            _scatter_candidates(s, b, u, sup, idx, succ, pol, live, v, cs)
            for a in range(A):
                if not live[a]:
                    continue
                total = 0.0
                for w in range(W):
                    j = sup[b, u + 1, w]
                    tmp[a, w] = 0.0 if j < 0 else cs[a, j] * ev[b, u + 1, w]
                    total += tmp[a, w]
                if total <= 0.0:
                    live[a], acc[a] = False, -math.inf
                    continue
                for w in range(W):
                    v[a, w] = tmp[a, w] / total
                acc[a] += math.log(total) - logc[b, u + 1]
            for w in range(W):
                i = sup[b, u, w]
                if i < 0:
                    break
                for k in range(K):
                    for a in range(A):
                        cs[a, idx[i, k]] = 0.0
        ref = math.log(_dot(alpha[b, hi + 1], beta[b, hi + 1]))
        for a in range(A):
            if a == cur or out[a] == -math.inf:
                continue
            d = _dot(v[a], beta[b, hi + 1]) if acc[a] != -math.inf else 0.0
            out[a] = out[a] + acc[a] + math.log(d) - ref if d > 0 else -math.inf


@_jit
def refresh(s, t_ptr, t_b, t_lo, t_hi, sup, ev, lengths, idx, succ, pol, rows, init, alpha,
            logc, beta, scratch):
    """Set ``rows[s]`` to action ``pol[s]``'s and refresh the messages of the trajectories
    touching s; False if one became impossible (the caller made sure it did not)."""
    rows[s] = succ[pol[s], s]
    ok = True
    for n in range(t_ptr[s], t_ptr[s + 1]):
        b, lo, hi = t_b[n], t_lo[n], t_hi[n]
        ok &= forward(b, lo, sup, ev, lengths, idx, rows, init, alpha, logc, scratch)
        backward(b, hi, sup, ev, lengths, idx, rows, beta, scratch)
    return ok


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
                   lengths, idx, succ, pol, rows, init, alpha, logc, beta, scratch, record):
    """A collapsed sweep under a prior with unary ``unary`` (S, A) and Potts couplings
    ``nb_w`` (already times beta) on a CSR neighbour list: ``record[n]`` gets the normalised
    log conditional of update n; ``pol`` is updated in place."""
    W = sup.shape[2]
    v, tmp, cs = np.empty((A, W)), np.empty((A, W)), np.zeros((A, scratch.shape[0]))
    lik = np.empty(A)
    p = np.empty(A)
    for n in range(order.shape[0]):
        s = order[n]
        score_entry(s, A, t_ptr, t_b, t_lo, t_hi, sup, ev, idx, succ, pol, alpha, logc, beta,
                    cs, v, tmp, lik)
        new = _prior_draw(s, lik, unary, nb_ptr, nb_idx, nb_w, pol, p, record[n], u[n])
        if new != pol[s]:
            pol[s] = new
            refresh(s, t_ptr, t_b, t_lo, t_hi, sup, ev, lengths, idx, succ, pol, rows, init,
                    alpha, logc, beta, scratch)


@_jit
def ffbs(bs, rows, table, sup, ev, lengths, idx, succ, init, u, paths, counts, q):
    """Forward-filter backward-sample the states and actions of trajectories ``bs`` under the
    (S, A) action table ``table`` (``rows`` (S, K) its successor probabilities). Writes paths
    (B, T) (-1 past the length), adds action counts to ``counts`` (S, A) (not the last action,
    which carries no information) and ``log T[a, s_t, s_t+1]`` per state to ``q`` (S, A) (the
    data-augmentation table; -inf where impossible). Returns the summed log-likelihood (-inf
    where a trajectory is impossible). ``u`` (B, T, 2) uniforms."""
    B, T, W = sup.shape
    S, A = table.shape
    K = idx.shape[1]
    alpha = np.empty((T, W))
    scratch = np.zeros(S)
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
            lc = _step(alpha[t], alpha[t + 1], b, t, sup, ev, idx, rows, scratch)
            if lc == -math.inf:
                return -math.inf
            total_ll += lc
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

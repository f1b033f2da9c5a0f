"""Compiled (numba) inner loops of the scaled recursions, for CPU tensors: the forward pass,
the transition products both passes share, and the sparse-evidence pass.

The per-step work of :mod:`pgm.chain` is a (B, S) x (S, S) product, an elementwise product
with the evidence and a normalisation: a handful of operations whose Python and dispatch cost
dominates when done step by step in torch (~20 torch calls per step, ~100 us at S = 100).
Here each pass over T steps is one compiled call: a dense product goes to BLAS (``np.dot`` on
the (B, S) batch) when most states carry mass, and otherwise, as row-sparse products always
are, it is a loop over the states of non-zero mass (the evidence usually allows a few).
The backward pass is :mod:`pgm.kernels.dense`.

Transitions come in one of three kinds (``KIND_*``); arguments a kind does not use are empty
arrays, so that one compiled signature per dtype serves all:

* ``KIND_SHARED``:  ``mat`` (1, S, S), one matrix for every trajectory;
* ``KIND_BATCHED``: ``mat`` (B, S, S), one matrix per trajectory;
* ``KIND_SPARSE``:  ``index``, ``values`` (S, K): row ``i`` holds ``values[i, k]`` at column
  ``index[i, k]``.

The recursions are those documented in :mod:`pgm.chain` (same scaling, same padding rules);
the tests run both implementations on the same inputs.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch import Tensor

from ..sparse import RowSparse

__all__ = ["usable", "forward", "evidence_pass"]

KIND_SHARED, KIND_BATCHED, KIND_SPARSE = 0, 1, 2

#: numba's default error model raises on float division by zero; the recursions rely on IEEE
#: results (a zero normaliser marks the trajectory for the log-space fallback).
_jit = njit(cache=True, nogil=True, error_model="numpy")


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _add_row(a, s, out, kind, mat, m, index, values):
    """out += a * (row s of the transition matrix: of ``mat[m]``, or the row-sparse one)."""
    if kind == KIND_SPARSE:
        for k in range(index.shape[1]):
            out[index[s, k]] += a * values[s, k]
    else:
        for j in range(out.shape[0]):
            out[j] += a * mat[m, s, j]


@_jit
def _times(x, out, kind, mat, index, values, forward):
    """out = x @ M (``forward``) or out = (M @ x^T)^T (backward), per trajectory; (B, S)."""
    B, S = x.shape
    if kind == KIND_SHARED and 2 * np.count_nonzero(x) > B * S:
        np.dot(x, mat[0], out)  # mostly non-zero: one BLAS product for the batch
    elif forward or kind != KIND_SPARSE:  # rows of zero mass skipped (the mass of a step sits
        # where its evidence is non-zero); the backward pass gets dense matrices transposed,
        # so out = x @ M serves it too
        out[:] = 0.0
        for b in range(B):
            m = 0 if kind == KIND_SHARED else b
            for i in range(S):
                if x[b, i] != 0.0:
                    _add_row(x[b, i], i, out[b], kind, mat, m, index, values)
    else:
        K = index.shape[1]
        for b in range(B):
            for i in range(S):
                acc = 0.0
                for k in range(K):
                    acc += values[i, k] * x[b, index[i, k]]
                out[b, i] = acc


@_jit
def _forward(init, emis, lengths, kind, mat, index, values, alpha, scale):
    """Fill scale (B, T) and, if alpha has T > 0 columns, alpha (B, T, S) (module docstring)."""
    B, T, S = emis.shape
    store = alpha.shape[1] > 0
    a = np.empty((B, S), dtype=emis.dtype)
    new = np.empty((B, S), dtype=emis.dtype)
    for t in range(T):
        if t == 0:
            new[:] = init
        else:
            _times(a, new, kind, mat, index, values, True)
        for b in range(B):
            if t >= lengths[b]:
                scale[b, t] = 1.0
            else:
                c = 0.0
                for s in range(S):
                    v = new[b, s] * emis[b, t, s]
                    a[b, s] = v
                    c += v
                scale[b, t] = c
                if c > 0.0:
                    inv = 1.0 / c
                    for s in range(S):
                        a[b, s] *= inv
            if store:
                alpha[b, t] = a[b]


def empty(shape: tuple[int, ...], dtype: torch.dtype) -> Tensor:
    """An uninitialised CPU tensor allocated by numpy, which asks the kernel for transparent huge
    pages on large arrays (``madvise``): first touch then faults 512 times fewer pages (an
    80 MB array is written in ~7 ms instead of ~28 ms from torch's allocator)."""
    return torch.from_numpy(np.empty(shape, dtype=_NUMPY[dtype]))


def usable(*tensors: Tensor) -> bool:
    """Whether the compiled loops apply: CPU float32/float64 tensors that do not require grad
    (those go through torch's loops, which autograd can follow)."""
    return all(t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64)
               and not t.requires_grad for t in tensors)


def _operands(trans, dtype: torch.dtype, forward: bool):
    """(kind, mat, index, values) numpy operands of a transition operator (module docstring):
    :class:`~pgm.operators.Sparse`, or a dense (S, S) / batched (B, S, S) one."""
    empty_mat = np.empty((0, 0, 0), dtype=_NUMPY[dtype])
    empty_index = np.empty((0, 0), dtype=np.int64)
    empty_values = np.empty((0, 0), dtype=_NUMPY[dtype])
    values = trans.values
    if isinstance(values, RowSparse):
        return (KIND_SPARSE, empty_mat, values.index.contiguous().numpy(),
                values.values.contiguous().numpy())
    m = values if forward else values.transpose(-1, -2)
    kind = KIND_BATCHED if values.dim() == 3 else KIND_SHARED
    mat = m.reshape(-1, *m.shape[-2:]).contiguous().numpy()
    return kind, mat, empty_index, empty_values


_NUMPY = {torch.float32: np.float32, torch.float64: np.float64}


def forward(init: Tensor, trans, emis: Tensor, lengths: Tensor,
            store: bool = True) -> tuple[Tensor | None, Tensor]:
    """Scaled forward pass: alpha (B, T, S) (``None`` unless ``store``) and scales c (B, T).

    ``init`` (B, S), ``emis`` (B, T, S) and ``trans`` are the shifted, exponentiated potentials
    of :class:`pgm.potentials.Chain` (``trans`` an operator); alpha_t ∝ (alpha_{t-1} @ P) * e_t,
    c_t its normaliser, c = 1 and alpha frozen past the length.
    """
    B, T, S = emis.shape
    alpha = empty((B, T, S) if store else (0, 0, 0), emis.dtype)
    scale = torch.empty(B, T, dtype=emis.dtype)
    _forward(init.contiguous().numpy(), emis.contiguous().numpy(), lengths.contiguous().numpy(),
             *_operands(trans, emis.dtype, True), alpha.numpy(), scale.numpy())
    return (alpha if store else None), scale


@_jit
def _slots(symbol, ev_index, k):
    """The state of slot k of a step whose symbol is ``symbol`` (-1: every state, slot = state)."""
    return k if symbol < 0 else ev_index[symbol, k]


@_jit
def _evidence_pass(init, symbols, lengths, ev_index, ev_values, kind, mat, index, values,
                   tiny, limit, counts, init_counts, log_scale, unsafe):
    """Scaled forward(-backward) per trajectory on the states each observation allows.

    Step t of trajectory b has the slots of ``ev_index[symbols[b, t]]`` (K of them, with
    evidence ``ev_values``) or, for symbol -1, every state with evidence 1. alpha and beta are
    kept on those slots only, so a step costs O(K K_P) for sparse transitions (K_P successors
    per state) and O(K S) for dense ones. Writes log_scale[b] = sum_t log c_t; sets unsafe[b]
    (and stops that trajectory) when some c_t < tiny. If ``counts`` is not empty, adds the
    pairwise counts (on the slots of ``index`` when sparse, else (S, S)) and initial counts,
    after a first backward pass without them has found every pairwise weight w <= ``limit``
    (else unsafe[b] too: w ~ 1 / (c_t c_t+1) can overflow where P[i, j] is tiny).
    Trajectories marked in ``unsafe`` on entry are skipped (log_scale left 0).
    """
    B, T = symbols.shape
    S = init.shape[1]
    K_e = ev_index.shape[1]
    want = counts.shape[0] > 0
    tmp = np.zeros(S, dtype=init.dtype)
    beta_next = np.empty(S, dtype=init.dtype)
    beta_cur = np.empty(S, dtype=init.dtype)
    for b in range(B):
        if unsafe[b]:
            continue
        L = lengths[b]
        off = np.empty(L + 1, dtype=np.int64)
        off[0] = 0
        for t in range(L):
            off[t + 1] = off[t] + (S if symbols[b, t] < 0 else K_e)
        alpha = np.empty(off[L], dtype=init.dtype)
        scale = np.empty(L, dtype=init.dtype)
        m = b if kind == KIND_BATCHED else 0
        ok, log_scale[b] = _evidence_forward(init[b], symbols[b], L, off, alpha, scale, ev_index,
                                             ev_values, kind, mat, m, index, values, tiny, tmp)
        if not ok:
            unsafe[b] = True
        if unsafe[b] or not want:
            continue
        # the counts only once the whole backward pass is known to stay in range
        if _evidence_backward(symbols[b], L, off, alpha, scale, ev_index, ev_values, kind, mat,
                              m, index, values, limit, tmp, beta_next, beta_cur, counts[:0],
                              init_counts):
            _evidence_backward(symbols[b], L, off, alpha, scale, ev_index, ev_values, kind, mat,
                               m, index, values, limit, tmp, beta_next, beta_cur, counts,
                               init_counts)
        else:
            unsafe[b] = True


@_jit
def _evidence_forward(init, symbols, L, off, alpha, scale, ev_index, ev_values, kind, mat, m,
                      index, values, tiny, tmp):
    """One trajectory's scaled forward pass on its slots (see ``_evidence_pass``): fills alpha
    (normalised per step) and scale; returns (False, sum of log c so far) as soon as some
    c_t < tiny, else (True, sum_t log c_t), summed with Kahan's compensation (a plain sum
    drifts by ~1e-9 nats over 10^4 steps). ``tmp`` (S,) is zero on entry and on return."""
    total = 0.0
    lost = 0.0  # the compensation: what the rounding of ``total`` dropped
    for t in range(L):
        y = symbols[t]
        width = off[t + 1] - off[t]
        if t > 0:  # tmp = alpha_{t-1} @ P
            yp = symbols[t - 1]
            for k in range(off[t] - off[t - 1]):
                a = alpha[off[t - 1] + k]
                if a == 0.0:
                    continue
                _add_row(a, _slots(yp, ev_index, k), tmp, kind, mat, m, index, values)
        c = 0.0
        for k in range(width):
            s = _slots(y, ev_index, k)
            e = 1.0 if y < 0 else ev_values[y, k]
            v = (init[s] if t == 0 else tmp[s]) * e
            alpha[off[t] + k] = v
            c += v
        if t > 0:
            _clear(tmp, alpha, off, t, symbols[t - 1], ev_index, kind, index)
        scale[t] = c
        if not c >= tiny:
            return False, total
        term = np.log(c) - lost
        new = total + term
        lost = (new - total) - term
        total = new
        inv = 1.0 / c
        for k in range(width):
            alpha[off[t] + k] *= inv
    return True, total


@_jit
def _clear(tmp, alpha, off, t, yp, ev_index, kind, index):
    """Zero the entries of ``tmp`` that the product from step t - 1 wrote."""
    if kind == KIND_SPARSE:
        for k in range(off[t] - off[t - 1]):
            if alpha[off[t - 1] + k] != 0.0:
                s = _slots(yp, ev_index, k)
                for kk in range(index.shape[1]):
                    tmp[index[s, kk]] = 0.0
    else:
        tmp[:] = 0.0


@_jit
def _evidence_backward(symbols, L, off, alpha, scale, ev_index, ev_values, kind, mat, m, index,
                       values, limit, tmp, beta_next, beta_cur, counts, init_counts):
    """One trajectory's backward pass on its slots (see ``_evidence_pass``): beta_t on the
    slots of step t from w_t+1 = e beta_t+1 / c_t+1, scattered into ``tmp`` (left zero).

    Adds the pairwise and initial counts if ``counts`` is not empty. Returns False, adding
    nothing more, as soon as some w exceeds ``limit`` (or is not finite).
    """
    want = counts.shape[0] > 0
    S = tmp.shape[0]
    for k in range(off[L] - off[L - 1]):
        beta_next[k] = 1.0
    for t in range(L - 2, -1, -1):
        y, yn = symbols[t], symbols[t + 1]
        inv = 1.0 / scale[t + 1]
        width = off[t + 2] - off[t + 1]
        for k in range(width):
            e = 1.0 if yn < 0 else ev_values[yn, k]
            v = e * beta_next[k] * inv
            if not v <= limit:
                for kk in range(width):
                    tmp[_slots(yn, ev_index, kk)] = 0.0
                return False
            tmp[_slots(yn, ev_index, k)] += v
        for k in range(off[t + 1] - off[t]):
            a = alpha[off[t] + k]
            if a == 0.0:
                beta_cur[k] = 0.0
                continue
            s = _slots(y, ev_index, k)
            acc = 0.0
            if kind == KIND_SPARSE:
                for kk in range(index.shape[1]):
                    v = values[s, kk] * tmp[index[s, kk]]
                    acc += v
                    if want:
                        counts[s, kk] += a * v
            else:
                for j in range(S):
                    v = mat[m, s, j] * tmp[j]
                    acc += v
                    if want:
                        counts[s, j] += a * v
            beta_cur[k] = acc
        for k in range(width):
            tmp[_slots(yn, ev_index, k)] = 0.0
        beta_next, beta_cur = beta_cur, beta_next
    if want:
        for k in range(off[1]):
            init_counts[_slots(symbols[0], ev_index, k)] += alpha[k] * beta_next[k]
    return True


def evidence_pass(init: Tensor, trans, ev_index: Tensor, ev_values: Tensor,
                  symbols: Tensor, lengths: Tensor, tiny: float, counts: bool, skip: Tensor
                  ) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
    """The scaled recursions on sparse evidence (see ``_evidence_pass``).

    Args:
        init: (B, S) shifted, exponentiated initial potentials; ``trans`` likewise.
        ev_index, ev_values: (Y, K) the states each symbol allows and exp(log p(y | s) - shift).
        symbols: (B, T) int64, -1 where missing; lengths (B,).
        tiny: the smallest safe step normaliser.
        counts: also run the backward pass and return the counts (pairwise weights are
            kept below finfo.max / S, so that a backward sum over S states cannot overflow).
        skip: (B,) bool trajectories known to be unsafe already: left out of the counts.

    Returns:
        sum_t log c_t (B,) float64, unsafe (B,) bool (the trajectories left out of the
        counts), the transition counts (S, K) on ``trans``'s slots or (S, S) (the products
        with P included) and the initial counts (S,), or ``None`` twice.
    """
    B, S = init.shape
    dtype = init.dtype
    kind, mat, index, values = _operands(trans, dtype, True)
    width = (index.shape[1] if kind == KIND_SPARSE else S) if counts else 0
    n = torch.zeros((S if counts else 0, width), dtype=dtype)
    n0 = torch.zeros(S if counts else 0, dtype=dtype)
    log_scale = torch.zeros(B, dtype=torch.float64)  # summed in float64 whatever the dtype
    unsafe = skip.clone()
    _evidence_pass(init.contiguous().numpy(), symbols.contiguous().numpy(),
                   lengths.contiguous().numpy(), ev_index.contiguous().numpy(),
                   ev_values.contiguous().numpy(), kind, mat, index, values, tiny,
                   torch.finfo(dtype).max / S, n.numpy(), n0.numpy(), log_scale.numpy(),
                   unsafe.numpy())
    return log_scale, unsafe, (n if counts else None), (n0 if counts else None)

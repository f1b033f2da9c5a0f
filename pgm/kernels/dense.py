"""Compiled one-pass helpers for dense (B, T, S) evidence on CPU float32/float64 tensors.

* :func:`step_maxima`: the per-step maxima of ``log_obs`` in one read that also checks that
  every entry is -inf or finite with ``|x| <= limit`` (the fast path of
  :func:`pgm.checks.log_potentials`: no temporaries);
* :func:`shifted_exp`: ``exp(log_obs - max_s log_obs)``, ones past each trajectory's length
  (what :func:`pgm.potentials.prepare` needs), skipping the -inf entries where most are;
* :func:`backward_counts`: the scaled backward pass that keeps only the EM statistics, the
  pairwise counts ``sum_{b,t} alpha_{t-1}[i] P[i, j] w_t[j]`` and the initial counts
  ``sum_b gamma_0``, and the marginals gamma only if asked (written over alpha): the E-step then
  holds the evidence and alpha instead of also gamma, w and their products
  (:func:`pgm.expected_counts`, :func:`pgm.forward_backward`).

The recursions are those of :mod:`pgm.kernels.chain` (same scaling, same padding rules).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .chain import KIND_BATCHED, KIND_SHARED, KIND_SPARSE, _jit, _operands, _times, empty

__all__ = ["step_maxima", "shifted_exp", "backward_counts"]

#: rows of (alpha_{t-1}, w_t) pairs gathered before one (S, n) x (n, S) BLAS product
_BLOCK = 256


@_jit
def _step_maxima(x, shift, limit):
    """shift[b, t] = max_s x[b, t, s] (0 if -inf). Returns how many entries are -inf, or -1 as
    soon as one is neither -inf nor within ``|x| <= limit`` (NaN fails the comparison)."""
    B, T, S = x.shape
    zeros = 0
    for b in range(B):
        for t in range(T):
            m = -np.inf
            for s in range(S):
                v = x[b, t, s]
                if not (abs(v) <= limit) and v != -np.inf:
                    return -1
                m = max(m, v)
                zeros += v == -np.inf
            shift[b, t] = 0.0 if m == -np.inf else m
    return zeros


def step_maxima(log_obs: Tensor, limit: float) -> tuple[Tensor, int] | None:
    """The per-step maxima (B, T) of ``log_obs`` (0 where -inf) and its number of -inf
    entries, in one read that also checks the range of every entry: None if some entry is NaN,
    +inf or finite beyond ``|x| <= limit``."""
    B, T, S = log_obs.shape
    shift = torch.empty(B, T, dtype=log_obs.dtype)
    zeros = _step_maxima(log_obs.contiguous().numpy(), shift.numpy(), limit)
    return None if zeros < 0 else (shift, zeros)


@_jit
def _sparse_exp(x, lengths, shift, out):
    """out = exp(x - shift) skipping the -inf entries (0), ones past the length."""
    B, T, S = x.shape
    for b in range(B):
        for t in range(T):
            for s in range(S):
                v = x[b, t, s]
                out[b, t, s] = 1.0 if t >= lengths[b] else (
                    0.0 if v == -np.inf else np.exp(v - shift[b, t]))


def shifted_exp(log_obs: Tensor, lengths: Tensor, maxima: tuple[Tensor, int]
                ) -> tuple[Tensor, Tensor]:
    """emis (B, T, S) = exp(log_obs - shift) and shift (B, T), from the validated ``log_obs``'s
    :func:`step_maxima`; emis = 1 and shift = 0 past ``lengths`` (B,). Mostly -inf evidence
    (as when observations rule out most states) is exponentiated entry by entry, skipping the
    zeros; otherwise by torch's vectorised exp."""
    B, T, S = log_obs.shape
    x = log_obs.contiguous()
    shift, zeros = maxima
    past = torch.arange(T) >= lengths[:, None]
    shift = shift.masked_fill(past, 0.0)
    emis = empty((B, T, S), x.dtype)
    if 2 * zeros > x.numel():
        _sparse_exp(x.numpy(), lengths.contiguous().numpy(), shift.numpy(), emis.numpy())
        return emis, shift
    torch.sub(x, shift[..., None], out=emis)
    emis.exp_()
    if bool(past.any()):
        emis[past] = 1.0
    return emis, shift


@_jit
def _add_pairs(a, w, kind, mat, m, index, pairs):
    """pairs += the pair products of a = alpha_{t-1} and w = w_t (S,) of one trajectory:
    a[i] w[index[i, k]] (sparse, (S, K)); a[i] P_m[i, j] w[j] stored at [j, i] (batched, with
    ``mat`` transposed)."""
    S = a.shape[0]
    if kind == KIND_SPARSE:
        for i in range(S):
            if a[i] != 0.0:
                for k in range(index.shape[1]):
                    pairs[i, k] += a[i] * w[index[i, k]]
    else:
        for j in range(S):
            if w[j] != 0.0:
                for i in range(S):
                    pairs[j, i] += mat[m, j, i] * w[j] * a[i]


@_jit
def _add_outer(a, w, pairs):
    """pairs += outer(a, w), skipping the zeros of a (S,)."""
    for i in range(a.shape[0]):
        if a[i] != 0.0:
            for j in range(w.shape[0]):
                pairs[i, j] += a[i] * w[j]


@_jit
def _backward_counts(emis, scale, alpha, lengths, kind, mat, index, values, pairs, n0, wmax,
                     gamma):
    """The backward pass of the scaled recursions (:mod:`pgm.chain`) keeping only statistics:
    ``pairs`` += sum a^T w (shared: (S, S), row by row where alpha_{t-1} has few non-zeros,
    else through BLAS in blocks of _BLOCK rows; other kinds as in _add_pairs), ``n0`` +=
    gamma_0, ``wmax[b]`` = max over t >= 1 of w_t (inf if NaN), and gamma_t = alpha_t beta_t
    (zero past the length) if ``gamma`` has T > 0 columns; ``gamma`` may be ``alpha`` itself
    (alpha_t is last read at step t)."""
    B, T, S = emis.shape
    beta = np.ones((B, S), dtype=emis.dtype)
    x = np.zeros((B, S), dtype=emis.dtype)  # w_t, zero past the length
    a_rows = np.empty((_BLOCK if kind == KIND_SHARED else 0, S), dtype=emis.dtype)
    w_rows = np.empty_like(a_rows)
    n = 0
    marginals = gamma.shape[1] > 0
    for t in range(T - 1, -1, -1):
        if t < T - 1:
            _times(x, beta, kind, mat, index, values, False)
        for b in range(B):
            if t >= lengths[b]:
                x[b] = 0.0
                if marginals:
                    gamma[b, t] = 0.0
                continue
            if t == lengths[b] - 1:
                beta[b] = 1.0
            inv = 1.0 / scale[b, t]
            for s in range(S):
                v = emis[b, t, s] * beta[b, s] * inv
                x[b, s] = v
                if t > 0 and not (v <= wmax[b]):
                    wmax[b] = v if v == v else np.inf
            if t > 0:  # the pairs (alpha_{t-1}, w_t), before alpha_t may become gamma_t
                a = alpha[b, t - 1]
                if kind != KIND_SHARED:
                    _add_pairs(a, x[b], kind, mat, b, index, pairs)
                elif 2 * np.count_nonzero(a) <= S:
                    _add_outer(a, x[b], pairs)  # few states of mass: O(nnz S)
                else:
                    a_rows[n] = a
                    w_rows[n] = x[b]
                    n += 1
                    if n == _BLOCK:
                        pairs += np.dot(a_rows.T, w_rows)
                        n = 0
            if t == 0 or marginals:
                for s in range(S):
                    g = alpha[b, t, s] * beta[b, s]
                    if t == 0:
                        n0[s] += g
                    if marginals:
                        gamma[b, t, s] = g
    if n > 0:
        pairs += np.dot(a_rows[:n].T, w_rows[:n])


def backward_counts(trans, emis: Tensor, scale: Tensor, alpha: Tensor, lengths: Tensor,
                    marginals: bool = False, in_place: bool = False
                    ) -> tuple[Tensor | None, Tensor, Tensor, Tensor]:
    """(gamma (B, T, S) or None, counts, initial (S,), wmax (B,)) of one scaled backward pass
    that stores no (B, T, S) array but gamma (only if ``marginals``; written over ``alpha`` if
    ``in_place``, which saves the allocation and destroys alpha): counts =
    sum_{b,t} alpha_t^T (e_{t+1} beta_{t+1} / c_{t+1}) * P in the operator's public form (as
    ``trans.counts`` gives them), initial = sum_b gamma_0, and wmax the largest pairwise weight
    of each trajectory (inf if one is NaN; for the range check of :mod:`pgm.chain`). Arguments
    as in :func:`pgm.kernels.chain.backward`."""
    B, T, S = emis.shape
    gamma = (alpha if in_place else empty((B, T, S), emis.dtype)) if marginals else \
        empty((0, 0, 0), emis.dtype)
    kind, mat, index, values = _operands(trans, emis.dtype, False)
    width = index.shape[1] if kind == KIND_SPARSE else S
    pairs = torch.zeros(S, width, dtype=emis.dtype)
    n0 = torch.zeros(S, dtype=emis.dtype)
    wmax = torch.zeros(B, dtype=emis.dtype)
    if in_place and not alpha.is_contiguous():
        raise ValueError("backward_counts(in_place=True) needs a contiguous alpha")
    _backward_counts(emis.contiguous().numpy(), scale.contiguous().numpy(),
                     alpha.contiguous().numpy(), lengths.contiguous().numpy(), kind, mat, index,
                     values, pairs.numpy(), n0.numpy(), wmax.numpy(), gamma.numpy())
    if kind == KIND_SPARSE:
        counts = pairs * trans.values.values
    elif kind == KIND_BATCHED:
        counts = pairs.T  # already weighted by each trajectory's matrix
    else:
        counts = pairs * trans.values
    return (gamma if marginals else None), trans.as_counts(counts), n0, wmax

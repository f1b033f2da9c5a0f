"""Compiled (numba) inner loops of the scaled forward and backward recursions, for CPU tensors.

The per-step work of :mod:`pgm.chain` is a (B, S) x (S, S) product, an elementwise product
with the evidence and a normalisation: a handful of operations whose Python and dispatch cost
dominates when done step by step in torch (~20 torch calls per step, ~100 us at S = 100).
Here each pass over T steps is one compiled call: dense products still go to BLAS (``np.dot``
on the (B, S) batch), row-sparse products are O(S K) loops that skip states of zero mass.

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

from .sparse import RowSparse

__all__ = ["usable", "forward", "backward"]

KIND_SHARED, KIND_BATCHED, KIND_SPARSE = 0, 1, 2

#: numba's default error model raises on float division by zero; the recursions rely on IEEE
#: results (a zero normaliser marks the trajectory for the log-space fallback).
_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _times(x, out, kind, mat, index, values, forward):
    """out = x @ M (``forward``) or out = (M @ x^T)^T (backward), per trajectory; (B, S)."""
    B, S = x.shape
    if kind == KIND_SHARED:
        np.dot(x, mat[0], out)
    elif kind == KIND_BATCHED:
        for b in range(B):
            out[b] = np.dot(x[b], mat[b])
    elif forward:
        K = index.shape[1]
        out[:] = 0.0
        for b in range(B):
            for i in range(S):
                xi = x[b, i]
                if xi != 0.0:
                    for k in range(K):
                        out[b, index[i, k]] += xi * values[i, k]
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


@_jit
def _backward(emis, scale, alpha, lengths, kind, mat, index, values, gamma, w):
    """gamma = alpha * beta and w_t = e_t * beta_t / c_t (B, T, S), zero past the lengths.

    beta_{T-1} = 1, beta_t = P @ w_{t+1} (module docstring of pgm.chain); w[:, 0] is unused.
    """
    B, T, S = emis.shape
    beta = np.ones((B, S), dtype=emis.dtype)
    x = np.empty((B, S), dtype=emis.dtype)
    for t in range(T - 1, -1, -1):
        if t < T - 1:
            _times(x, beta, kind, mat, index, values, False)
        for b in range(B):
            if t >= lengths[b]:
                gamma[b, t] = 0.0
                w[b, t] = 0.0
                x[b] = 0.0
                continue
            if t == lengths[b] - 1:
                beta[b] = 1.0
            inv = 1.0 / scale[b, t]
            for s in range(S):
                gamma[b, t, s] = alpha[b, t, s] * beta[b, s]
                v = emis[b, t, s] * beta[b, s] * inv
                w[b, t, s] = v
                x[b, s] = v


def usable(*tensors: Tensor) -> bool:
    """Whether the compiled loops apply: CPU float32/float64 tensors."""
    return all(t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64)
               for t in tensors)


def _operands(trans: Tensor | RowSparse, dtype: torch.dtype, forward: bool):
    """(kind, mat, index, values) numpy operands of the transition matrix (module docstring)."""
    empty_mat = np.empty((0, 0, 0), dtype=_NUMPY[dtype])
    empty_index = np.empty((0, 0), dtype=np.int64)
    empty_values = np.empty((0, 0), dtype=_NUMPY[dtype])
    if isinstance(trans, RowSparse):
        return (KIND_SPARSE, empty_mat, trans.index.contiguous().numpy(),
                trans.values.contiguous().numpy())
    m = trans if forward else trans.transpose(-1, -2)
    kind = KIND_BATCHED if trans.dim() == 3 else KIND_SHARED
    mat = m.reshape(-1, *m.shape[-2:]).contiguous().numpy()
    return kind, mat, empty_index, empty_values


_NUMPY = {torch.float32: np.float32, torch.float64: np.float64}


def forward(init: Tensor, trans: Tensor | RowSparse, emis: Tensor, lengths: Tensor,
            store: bool = True) -> tuple[Tensor | None, Tensor]:
    """Scaled forward pass: alpha (B, T, S) (``None`` unless ``store``) and scales c (B, T).

    ``init`` (B, S), ``emis`` (B, T, S) and ``trans`` are the shifted, exponentiated potentials
    of :class:`pgm.chain._Chain`; alpha_t ∝ (alpha_{t-1} @ P) * e_t, c_t its normaliser, c = 1
    and alpha frozen past the length.
    """
    B, T, S = emis.shape
    alpha = torch.empty((B, T, S) if store else (0, 0, 0), dtype=emis.dtype)
    scale = torch.empty(B, T, dtype=emis.dtype)
    _forward(init.contiguous().numpy(), emis.contiguous().numpy(), lengths.contiguous().numpy(),
             *_operands(trans, emis.dtype, True), alpha.numpy(), scale.numpy())
    return (alpha if store else None), scale


def backward(trans: Tensor | RowSparse, emis: Tensor, scale: Tensor, alpha: Tensor,
             lengths: Tensor) -> tuple[Tensor, Tensor]:
    """Smoothed marginals gamma (B, T, S) and the pairwise weights w (B, T, S) of one pass.

    gamma_t = alpha_t * beta_t and w_t = e_t * beta_t / c_t with the scaled backward messages
    beta_t = P @ w_{t+1} (beta = 1 at a trajectory's last step); both are zero past the length.
    """
    gamma = torch.empty_like(alpha)
    w = torch.empty_like(alpha)
    _backward(emis.contiguous().numpy(), scale.contiguous().numpy(),
              alpha.contiguous().numpy(), lengths.contiguous().numpy(),
              *_operands(trans, emis.dtype, False), gamma.numpy(), w.numpy())
    return gamma, w

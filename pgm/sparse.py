"""Row-sparse (S, S) matrices for chains whose states have few successors.

A :class:`RowSparse` stores row ``i`` as ``K`` (column, value) pairs: ``index[i, k]`` and
``values[i, k]``; unused slots repeat a valid column with value 0 (or -inf for log potentials).
Grid worlds and Gymnasium environments have ``K <= 5``-ish successors per state, so one
propagation step costs O(B S K) instead of O(B S^2).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from .checks import as_float64, as_int64
from .errors import ModelError

__all__ = ["RowSparse"]


def _wide(dtype: torch.dtype) -> torch.dtype:
    """The dtype the CSR products run in: float32 for float16 and bfloat16, which torch's
    sparse CPU kernels lack (results are cast back)."""
    return torch.float32 if dtype in (torch.float16, torch.bfloat16) else dtype


def _times(csr: Tensor, x: Tensor) -> Tensor:
    """``(csr @ x.T).T`` for a CSR matrix and (B, S) rows, in ``x``'s dtype."""
    dtype = _wide(x.dtype)
    return (csr.to(dtype) @ x.T.to(dtype)).T.to(x.dtype)


@dataclass(frozen=True)
class RowSparse:
    """An (S, S) matrix by rows: ``M[i, index[i, k]] += values[i, k]``.

    Attributes:
        index: (S, K) int64 column of each stored entry; a column may repeat within a row
            only in empty slots (value 0, or -inf for log potentials).
        values: (S, K) real entries (probabilities, counts, or log potentials with -inf for
            empty slots).

    Array-likes (nested lists, numpy arrays) are converted: the index to int64, the values to
    float64; an integer tensor index becomes int64.
    """

    index: Tensor
    values: Tensor

    def __post_init__(self):
        index = as_int64(self.index, "RowSparse index", axes=("row", "slot"))
        values = self.values if isinstance(self.values, Tensor) else \
            as_float64(self.values, "RowSparse values")
        if values.is_complex():
            raise ModelError(f"RowSparse values must be real, got a {values.dtype} tensor")
        object.__setattr__(self, "index", index)  # frozen dataclass: set the converted fields
        object.__setattr__(self, "values", values)
        if index.dim() != 2 or index.shape != values.shape or index.shape[0] == 0:
            raise ModelError(f"RowSparse needs (S, K) index and values of one shape, got "
                             f"{tuple(index.shape)} and {tuple(values.shape)}")
        if ((index < 0) | (index >= index.shape[0])).any():
            i = int(((index < 0) | (index >= index.shape[0])).nonzero()[0, 0])
            raise ModelError(f"RowSparse row {i} refers to a column outside 0..{len(index) - 1}: "
                             f"{index[i].tolist()}")

    @property
    def n_states(self) -> int:
        return self.index.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_states, self.n_states)

    def with_values(self, values: Tensor) -> RowSparse:
        """The same sparsity pattern with other (S, K) values."""
        return RowSparse(self.index, values)

    def to_dense(self, fill: float = 0.0) -> Tensor:
        """The dense (S, S) matrix, absent entries ``fill`` (``-inf`` for log potentials)."""
        S = self.n_states
        if fill == float("-inf"):
            return RowSparse(self.index, self.values.exp()).to_dense().log()
        dense = torch.zeros(S, S, dtype=self.values.dtype, device=self.values.device)
        dense.scatter_add_(1, self.index, self.values)
        if fill != 0.0:
            present = torch.zeros(S, S, dtype=torch.bool, device=dense.device)
            present.scatter_(1, self.index, True)
            dense = torch.where(present, dense, torch.full_like(dense, fill))
        return dense

    @classmethod
    def from_dense(cls, dense: Tensor, fill: float = 0.0) -> RowSparse:
        """Keep the entries of each row that differ from ``fill`` (K = the fullest row)."""
        if dense.dim() != 2 or dense.shape[0] != dense.shape[1]:
            raise ModelError(f"from_dense needs a square matrix, got {tuple(dense.shape)}")
        keep = dense != fill
        K = max(int(keep.sum(-1).max()), 1)
        order = torch.argsort((~keep).to(torch.int8), dim=-1, stable=True)[:, :K]
        values = dense.gather(1, order)
        kept = keep.gather(1, order)
        return cls(order, torch.where(kept, values, torch.full_like(values, fill)))

    def transpose(self, fill: float = 0.0) -> RowSparse:
        """The transpose as a RowSparse (columns become rows; K = the fullest column)."""
        S, K = self.index.shape
        rows = torch.arange(S, device=self.index.device).repeat_interleave(K)
        cols = self.index.reshape(-1)
        vals = self.values.reshape(-1)
        real = vals != fill
        rows, cols, vals = rows[real], cols[real], vals[real]
        order = torch.argsort(cols, stable=True)
        rows, cols, vals = rows[order], cols[order], vals[order]
        counts = torch.bincount(cols, minlength=S)
        width = max(int(counts.max()) if len(counts) else 1, 1)
        start = torch.cumsum(counts, 0) - counts
        slot = torch.arange(len(cols), device=cols.device) - start[cols]
        index = torch.arange(S, device=cols.device)[:, None].repeat(1, width)
        values = torch.full((S, width), fill, dtype=self.values.dtype, device=vals.device)
        index[cols, slot] = rows
        values[cols, slot] = vals
        return RowSparse(index, values)

    # ------------------------------------------------------------------ products
    def _csr(self, transpose: bool) -> Tensor:
        S, K = self.index.shape
        rows = torch.arange(S, device=self.index.device).repeat_interleave(K)
        cols = self.index.reshape(-1)
        if transpose:
            rows, cols = cols, rows
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support.*")
            coo = torch.sparse_coo_tensor(torch.stack([rows, cols]), self.values.reshape(-1),
                                          (S, S), check_invariants=False).coalesce()
            return coo.to_sparse_csr()

    @functools.cached_property
    def _csr_rows(self) -> Tensor:
        return self._csr(transpose=False)

    @functools.cached_property
    def _csr_columns(self) -> Tensor:
        return self._csr(transpose=True)

    @functools.cached_property
    def _slot_positions(self) -> Tensor:
        """(S, K) position of each slot's (row, column) among the CSR pattern's values."""
        csr = self._csr_rows
        S = self.n_states
        rows = torch.arange(S, device=self.index.device).repeat_interleave(
            csr.crow_indices().diff())
        keys = rows * S + csr.col_indices()
        return torch.searchsorted(keys, torch.arange(S, device=keys.device)[:, None] * S
                                  + self.index)

    def pairs(self, a: Tensor, w: Tensor) -> Tensor:
        """(S, K) ``sum_n a[n, i] w[n, index[i, k]]`` for (N, S) ``a`` and ``w``.

        The product ``a^T w`` sampled on the pattern (``torch.sparse.sampled_addmm``): the
        pairwise statistics of forward-backward in O(N S K).
        """
        dtype = _wide(a.dtype)
        sampled = torch.sparse.sampled_addmm(self._csr_rows.to(dtype), a.T.contiguous().to(dtype),
                                             w.to(dtype), beta=0.0)
        return sampled.values()[self._slot_positions].to(a.dtype)

    def left(self, x: Tensor) -> Tensor:
        """(B, S) row vectors times the matrix: ``x @ M`` (a CSR product, O(B S K))."""
        return _times(self._csr_columns, x)

    def right(self, x: Tensor) -> Tensor:
        """The matrix times (B, S) column vectors: ``(M @ x.T).T``."""
        return _times(self._csr_rows, x)

    def log_left(self, x: Tensor) -> Tensor:
        """``log(exp(x) @ exp(M))`` for log potentials: (B, S) -> (B, S), exact in log space."""
        B, S = x.shape[0], self.n_states
        terms = (x.unsqueeze(-1) + self.values).reshape(B, -1)
        cols = self.index.reshape(-1).expand(B, -1)
        top = torch.full((B, S), float("-inf"), dtype=x.dtype, device=x.device)
        top = top.scatter_reduce(1, cols, terms, reduce="amax")
        safe = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
        acc = torch.zeros(B, S, dtype=x.dtype, device=x.device)
        acc.index_add_(1, self.index.reshape(-1), (terms - safe.gather(1, cols)).exp())
        return acc.log() + safe

    def log_right(self, x: Tensor) -> Tensor:
        """``log(exp(M) @ exp(x))`` per row for log potentials: (B, S) -> (B, S)."""
        return torch.logsumexp(self.values + x[:, self.index], dim=-1)

    def max_left(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Max-product step: ``max_i x[b, i] + M[i, j]`` and its lowest argmax ``i`` (B, S)."""
        B, S = x.shape[0], self.n_states
        terms = (x.unsqueeze(-1) + self.values).reshape(B, -1)
        cols = self.index.reshape(-1).expand(B, -1)
        best = torch.full((B, S), float("-inf"), dtype=x.dtype, device=x.device)
        best = best.scatter_reduce(1, cols, terms, reduce="amax")
        source = torch.arange(S, device=x.device).repeat_interleave(self.index.shape[1])
        hit = terms == best.gather(1, cols)
        candidates = torch.where(hit, source.expand(B, -1), torch.full_like(cols, S))
        arg = torch.full((B, S), S, dtype=torch.long, device=x.device)
        arg = arg.scatter_reduce(1, cols, candidates, reduce="amin")
        return best, arg.clamp_(max=S - 1)

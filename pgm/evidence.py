"""Sparse evidence: per-step observation log-likelihoods given as symbols and a sparse table.

When each observation symbol is compatible with only a few states (a noisy sensor that
reports a cell or one of its neighbours, an exact observation), the dense (B, T, S) array
``log_obs`` is almost all ``-inf`` and costs O(B T S) memory and time to build. A
:class:`SparseEvidence` stores the same numbers as a (Y, K) table of the states each symbol
``y`` allows and their log-likelihoods, plus the (B, T) symbols:

    log_obs[b, t, s] = values[y, k]   where y = symbols[b, t] >= 0 and index[y, k] = s,
    log_obs[b, t, s] = -inf           for the states no slot of row y names,
    log_obs[b, t, s] = 0              for every s where symbols[b, t] = -1 (missing, padding).

:func:`pgm.log_likelihood` and :func:`pgm.expected_counts` run on it at O(K) per step and
state kept; the functions that return per-step arrays take :meth:`SparseEvidence.dense`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .checks import log_potentials
from .errors import ModelError

__all__ = ["SparseEvidence"]


@dataclass(frozen=True)
class SparseEvidence:
    """Observation log-likelihoods by symbol (module docstring).

    Attributes:
        index: (Y, K) int64 states each symbol allows; empty slots repeat a state with value
            ``-inf``.
        values: (Y, K) float log p(y | s) of those states.
        symbols: (B, T) int64 observed symbol per step, -1 where missing or padding.
        n_states: S.
    """

    index: Tensor
    values: Tensor
    symbols: Tensor
    n_states: int

    def __post_init__(self):
        index, values, symbols = self.index, self.values, self.symbols
        if index.dim() != 2 or index.shape != values.shape or index.shape[1] == 0:
            raise ModelError(f"SparseEvidence needs (Y, K) index and values of one shape, got "
                             f"{tuple(index.shape)} and {tuple(values.shape)}")
        if index.is_floating_point() or symbols.is_floating_point():
            raise ModelError("SparseEvidence index and symbols must be integer tensors")
        if not values.is_floating_point():
            raise ModelError(f"SparseEvidence values must be floating point, got {values.dtype}")
        if symbols.dim() != 2 or 0 in symbols.shape:
            raise ModelError(f"SparseEvidence symbols must have shape (B, T) with B, T >= 1, "
                             f"got {tuple(symbols.shape)}")
        bad = (index < 0) | (index >= self.n_states)
        if bad.any():
            y = int(bad.nonzero()[0, 0])
            raise ModelError(f"SparseEvidence row {y} names a state outside 0..{self.n_states - 1}:"
                             f" {index[y].tolist()}")
        bad = (symbols < -1) | (symbols >= index.shape[0])
        if bad.any():
            b, t = (int(i) for i in bad.nonzero()[0])
            raise ModelError(f"trajectory {b}, time step {t}: symbol {int(symbols[b, t])} is "
                             f"outside 0..{index.shape[0] - 1} (-1 marks a missing one)")
        log_potentials(values, "SparseEvidence values", symbols.shape[1])

    @property
    def shape(self) -> tuple[int, int, int]:
        """(B, T, S) of the dense ``log_obs`` this stands for."""
        return (*self.symbols.shape, self.n_states)

    def rows(self, rows: Tensor) -> SparseEvidence:
        """The evidence of the trajectories ``rows`` selects (a bool mask or indices)."""
        return SparseEvidence(self.index, self.values, self.symbols[rows], self.n_states)

    def dense(self) -> Tensor:
        """The (B, T, S) ``log_obs`` array (O(B T S) memory)."""
        y = self.symbols.clamp(min=0)
        out = torch.full((*self.symbols.shape, self.n_states), float("-inf"),
                         dtype=self.values.dtype, device=self.values.device)
        out.scatter_reduce_(-1, self.index[y], self.values[y], reduce="amax")
        return torch.where((self.symbols < 0)[..., None], torch.zeros((), dtype=out.dtype), out)

"""What the chain engine returns: :class:`Posterior` (forward-backward) and :class:`Counts`
(the EM statistics alone)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from .sparse import RowSparse

__all__ = ["Counts", "Posterior", "add_counts"]


@dataclass(frozen=True)
class Posterior:
    """Exact posterior summaries of a batch of chains.

    Attributes:
        log_likelihood: (B,) log p(y_b), float64.
        state_marginals: (B, T, S) p(s_t = s | y_b); rows past a trajectory's length are zero.
        transition_counts: (S, S) sum over b and t of p(s_t = i, s_{t+1} = j | y_b); a
            :class:`RowSparse` on the pattern of ``log_trans`` when that is sparse; (T', S, S)
            per move for a :class:`pgm.TimeVarying` ``log_trans``.
        initial_counts: (S,) sum over b of p(s_1 = s | y_b).
    """

    log_likelihood: Tensor
    state_marginals: Tensor
    transition_counts: Tensor | RowSparse
    initial_counts: Tensor


@dataclass(frozen=True)
class Counts:
    """The EM statistics of a batch of chains (a :class:`Posterior` without the marginals).

    Attributes:
        log_likelihood: (B,) log p(y_b), float64.
        transition_counts: (S, S), or a :class:`RowSparse` on the pattern of a sparse
            ``log_trans`` (per move (T', S, S) for a time-varying one): sum over b and t of
            p(s_t = i, s_{t+1} = j | y_b).
        initial_counts: (S,) sum over b of p(s_1 = s | y_b).
    """

    log_likelihood: Tensor
    transition_counts: Tensor | RowSparse | None
    initial_counts: Tensor | None


def add_counts(a: Tensor | RowSparse, b: Tensor | RowSparse) -> Tensor | RowSparse:
    """The sum of two transition-count tables (dense, or RowSparse on one pattern)."""
    return a.with_values(a.values + b.values) if isinstance(a, RowSparse) else a + b

"""The engine's two representation choices, in one place: dense or sparse evidence
(:func:`choose_evidence`) and dense or row-sparse transitions (:func:`choose_transitions`)."""

from __future__ import annotations

from collections.abc import Callable

from torch import Tensor

from .evidence import SparseEvidence

__all__ = ["SPARSE_EVIDENCE_DIVISOR", "SPARSE_MIN_STATES", "SPARSE_RATIO", "choose_evidence",
           "choose_transitions"]

#: Row-sparse transitions pay when S >= SPARSE_MIN_STATES and K * SPARSE_RATIO <= S (K the
#: most successors of a state): below, a dense (S, S) product on BLAS is as fast.
SPARSE_MIN_STATES = 256
SPARSE_RATIO = 8

#: Sparse evidence is used when each observation allows at most S / this many states.
SPARSE_EVIDENCE_DIVISOR = 8


def choose_transitions(n_states: int, n_successors: int) -> str:
    """``"row_sparse"`` when S >= :data:`SPARSE_MIN_STATES` and K * :data:`SPARSE_RATIO` <= S
    (K = ``n_successors``, the most successors of any state), else ``"dense"``."""
    sparse = n_states >= SPARSE_MIN_STATES and n_successors * SPARSE_RATIO <= n_states
    return "row_sparse" if sparse else "dense"


def choose_evidence(n_states: int, symbol_table: Callable[[int], tuple | None],
                    symbols: Tensor, dense: Callable[[], Tensor] | None = None
                    ) -> SparseEvidence | Tensor | None:
    """Sparse evidence when each symbol allows at most S / :data:`SPARSE_EVIDENCE_DIVISOR`
    states, else the dense (B, T, S) log-likelihoods.

    Args:
        n_states: S.
        symbol_table: ``symbol_table(K)`` returns the (Y, K') index and log-likelihood tables
            of the states each symbol allows when no symbol allows more than K (else None).
        symbols: (B, T) int64 padded symbols (-1 missing).
        dense: builds the (B, T, S) array; ``None``: return None instead of dense evidence.
    """
    table = symbol_table(max(1, n_states // SPARSE_EVIDENCE_DIVISOR))
    if table is not None:
        return SparseEvidence(*table, symbols, n_states)
    return None if dense is None else dense()

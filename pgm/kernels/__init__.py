"""Compiled (numba) loops of the engine, for CPU float32/float64 tensors: the scaled forward pass
and the sparse-evidence pass (:mod:`.chain`), and the backward pass that keeps only the
statistics with the one-pass helpers for dense evidence (:mod:`.dense`). The numba backend
(:mod:`pgm.backends.numba`) calls them."""

from __future__ import annotations

import torch

from ..sparse import RowSparse
from .chain import evidence_pass, forward, usable
from .dense import backward_counts, shifted_exp, step_maxima

__all__ = ["usable", "forward", "backward_counts", "evidence_pass", "shifted_exp", "step_maxima",
           "warm_up"]


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache, ``cache=True``) every kernel for float32 and
    float64, on a 2-state chain: ``scripts/setup.sh`` runs it once, so that the first call of
    a fresh install does not wait ~10 s for the compiler."""
    from ..operators import Batched, Dense, Sparse

    for dtype in (torch.float32, torch.float64):
        init = torch.full((1, 2), 0.5, dtype=dtype)
        lengths = torch.tensor([3])
        for x in (torch.zeros(1, 3, 2, dtype=dtype),  # and mostly -inf, exp entry by entry:
                  torch.tensor([[[0.0, -torch.inf, -torch.inf]] * 3], dtype=dtype)):
            shifted_exp(x, lengths, step_maxima(x, 1.0))
        emis = torch.ones(1, 3, 2, dtype=dtype)
        dense = Dense(torch.full((2, 2), 0.5, dtype=dtype))
        batched = Batched(torch.full((1, 2, 2), 0.5, dtype=dtype))
        sparse = Sparse(RowSparse(torch.tensor([[0], [1]]), torch.ones(2, 1, dtype=dtype)))
        for trans in (dense, batched, sparse):
            alpha, scale = forward(init, trans, emis, lengths)
            backward_counts(trans, emis, scale, alpha, lengths, marginals=True)
        for trans in (dense, sparse):
            evidence_pass(init, trans, torch.tensor([[0], [1]]), torch.ones(2, 1, dtype=dtype),
                          torch.tensor([[0, -1, 1]]), lengths, 1e-30, True,
                          torch.zeros(1, dtype=torch.bool))

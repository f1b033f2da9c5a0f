"""The latent state of the regions priors and the small numpy helpers they share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from pgm import checks

from ..base import argmax_keep

__all__ = ["MAX_ENUMERATION", "RegionState", "argmax_keep_np", "beats", "count_partitions",
           "majority", "partitions"]

#: :meth:`Regions.start` is exact (enumerates every partition of the states into at most K
#: regions) when there are at most this many such partitions.
MAX_ENUMERATION = 20_000
#: Block-coordinate rounds per M-step (each accepted round raises F, so this is a safety cap).
_MAX_ROUNDS = 200
#: Rounds allowed while F is still -inf (no improvement is measurable there).
_MAX_INFEASIBLE_ROUNDS = 5
#: Elements per chunk of the (policies, partitions, regions, actions) count tensor.
_CHUNK = 2**22


@dataclass(frozen=True, eq=False)
class RegionState:
    """The latent state of a regions prior: ``labels`` (S,) int64 region of each state and
    ``actions`` (K,) int64 action of each region (unused regions keep an arbitrary action).

    Unpacks like a tuple: ``z, c = state``.
    """

    labels: Tensor
    actions: Tensor

    def __iter__(self):
        return iter((self.labels, self.actions))

    @property
    def n_used(self) -> int:
        """How many regions hold at least one state."""
        return int(torch.unique(self.labels).numel())

def argmax_keep_np(scores: np.ndarray, current: np.ndarray | None) -> np.ndarray:
    """Row argmax with :func:`models.priors.base.argmax_keep`'s tie rule, on numpy arrays."""
    with np.errstate(invalid="ignore"):
        best = argmax_keep(torch.from_numpy(np.ascontiguousarray(scores, dtype=np.float64)),
                           None if current is None else torch.from_numpy(
                               np.ascontiguousarray(current, dtype=np.int64)))
    return best.numpy()


def beats(new: float, old: float) -> bool:
    """``new > old`` beyond the tie tolerance (:func:`pgm.checks.beats`)."""
    return bool(checks.beats(new, old))


def majority(pi: np.ndarray, z: np.ndarray, c: np.ndarray, A: int) -> np.ndarray:
    """Each region's most frequent action (keeps ``c[k]`` on ties and for empty regions)."""
    K = len(c)
    counts = np.bincount(z * A + pi, minlength=K * A).reshape(K, A)
    best = counts.max(1)
    keep = counts[np.arange(K), c] == best
    return np.where(keep, c, counts.argmax(1))


def count_partitions(S: int, K: int, cap: int) -> int:
    """Number of set partitions of S items into at most K blocks (stops counting above cap)."""
    # row[j] = Stirling2(n, j) for n = 0, 1, ...
    row = [1] + [0] * K
    for _ in range(S):
        row = [0] + [j * row[j] + row[j - 1] for j in range(1, K + 1)]
        if sum(row) > cap:
            return cap + 1
    return sum(row)


def partitions(S: int, K: int) -> np.ndarray:
    """(N, S) every partition into at most K blocks as a restricted growth string."""
    rows = np.zeros((1, 1), dtype=np.int64)
    top = np.zeros(1, dtype=np.int64)  # largest label so far
    for _ in range(1, S):
        new_rows, new_top = [], []
        for v in range(min(K, S)):
            ok = v <= top + 1
            if not ok.any():
                continue
            new_rows.append(np.concatenate([rows[ok], np.full((int(ok.sum()), 1), v)], 1))
            new_top.append(np.maximum(top[ok], v))
        rows, top = np.concatenate(new_rows), np.concatenate(new_top)
    order = np.lexsort(rows.T[::-1])
    return rows[order]


"""Reproducible categorical draws (inverse CDF on a torch.Generator)."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["categorical"]


def categorical(weights: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """One draw per row of non-negative, not necessarily normalised ``weights`` (..., K).

    Returns (...,) int64 indices; the same generator state gives the same draws.
    """
    cdf = weights.cumsum(-1)
    u = torch.rand(weights.shape[:-1] + (1,), dtype=weights.dtype, device=weights.device,
                   generator=generator) * cdf[..., -1:]
    return (cdf <= u).sum(-1).clamp_(max=weights.shape[-1] - 1)

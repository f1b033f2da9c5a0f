"""Input validation shared by every public entry point: clear ModelErrors that say where."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .errors import ModelError

__all__ = ["ROW_SUM_TOL", "as_float64", "probability_table"]

#: Distributions must sum to one within this absolute tolerance.
ROW_SUM_TOL = 1e-8


def as_float64(x: Any, what: str) -> Tensor:
    """A float64 CPU tensor copy of a list, numpy array or tensor of real numbers."""
    try:
        if isinstance(x, Tensor):
            if x.is_complex():
                raise TypeError("complex values")
            return x.detach().to(device="cpu", dtype=torch.float64).clone()
        arr = np.asarray(x)
        if arr.dtype == object or np.iscomplexobj(arr):
            raise TypeError(f"dtype {arr.dtype}")
        return torch.as_tensor(arr.astype(np.float64)).clone()
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{what} could not be converted to a float64 array ({exc}); pass a "
                         f"rectangular nested list, numpy array or torch tensor of real "
                         f"numbers") from exc


def _where(what: str, index: Sequence[int], axes: Sequence[str]) -> str:
    if not index:
        return what
    labels = ", ".join(f"{name} {i}" for name, i in zip(axes, index, strict=False))
    return f"{what}[{', '.join(map(str, index))}] ({labels})"


def probability_table(x: Any, what: str, axes: Sequence[str], *, hint: str = "") -> Tensor:
    """``x`` as float64 whose last axis holds probability distributions.

    Args:
        x: array-like of any shape (..., K).
        what: the argument's name, for messages.
        axes: names of all axes, e.g. ``("action", "state", "next state")``.
        hint: appended to the row-sum message (how to fix it).

    Raises ModelError naming the first non-finite or negative entry, or the first row whose sum
    is off by more than ``ROW_SUM_TOL`` (with the sum and how many rows are off).
    """
    t = as_float64(x, what)
    if t.dim() != len(axes) or t.numel() == 0:
        raise ModelError(f"{what} must be a non-empty ({', '.join(axes)}) array, got shape "
                         f"{tuple(t.shape)}")
    for bad, problem in ((~torch.isfinite(t), "not finite"), (t < 0, "negative")):
        if bad.any():
            index = [int(i) for i in bad.nonzero()[0]]
            raise ModelError(f"{_where(what, index, axes)} is {t[tuple(index)].item()}: "
                             f"{problem}; probabilities must be finite and non-negative")
    sums = t.sum(-1)
    off = (sums - 1).abs() > ROW_SUM_TOL
    if off.any():
        index = [int(i) for i in off.nonzero()[0]]
        row = f"row {_where(what, index, axes[:-1])}" if index else what
        raise ModelError(f"{row} sums to "
                         f"{sums[tuple(index)].item():.12g}, not 1 (tolerance {ROW_SUM_TOL:g}); "
                         f"{int(off.sum())} of {off.numel()} rows are off. {hint}".rstrip())
    return t

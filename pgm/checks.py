"""Input validation shared by every public entry point: clear ModelErrors that say where."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .errors import ModelError

__all__ = ["ROW_SUM_TOL", "TIE_RTOL", "as_float64", "as_int64", "beats", "integer",
           "log_potentials", "potential_limit", "probability_table", "real_number"]

#: The one tie tolerance of every score comparison (EM, the priors' M-steps, the MRF solvers):
#: ``new`` beats ``old`` only by more than ``TIE_RTOL * (1 + |old|)``, so round-off cannot pick
#: a winner.
TIE_RTOL = 1e-9


def beats(new, old, rtol: float = TIE_RTOL):
    """``new > old`` beyond the tie tolerance, for floats or NumPy arrays (an ``old`` of
    ``-inf`` is beaten by any larger ``new``)."""
    slack = rtol * (1 + np.abs(old))
    return (new > old + np.where(np.isfinite(slack), slack, 0.0)) & (new > old)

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
    at = f"{what}[{', '.join(map(str, index))}]"
    labels = ", ".join(f"{name} {i}" for name, i in zip(axes, index, strict=False))
    return f"{at} ({labels})" if labels else at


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


def real_number(x: Any, what: str, low: float = -math.inf, high: float = math.inf, *,
                open_low: bool = False, open_high: bool = False, hint: str = "") -> float:
    """``x`` as a finite Python float in the interval from ``low`` to ``high``.

    Accepts real numbers: int, float, numpy scalars, 0-d numeric arrays and tensors; refuses
    bool, str, None, sequences and complex numbers.

    Args:
        x: the value.
        what: the argument's name, for messages.
        low, high: bounds, included unless ``open_low`` / ``open_high``.
        hint: appended to the message (what the number means, how to fix it).

    Raises ModelError naming ``what``, the interval and the value received.
    """
    interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
    problem = f"{what} must be a finite real number in {interval}, got {x!r:.80}"
    if isinstance(x, (np.ndarray, np.generic, Tensor)) and x.ndim == 0:
        x = x.item()
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise ModelError(f"{problem} ({type(x).__name__}). {hint}".rstrip())
    try:
        value = float(x)
    except OverflowError as exc:
        raise ModelError(f"{problem} (too large for a float). {hint}".rstrip()) from exc
    inside = (value > low if open_low else value >= low) and \
        (value < high if open_high else value <= high)
    if not (math.isfinite(value) and inside):
        raise ModelError(f"{problem}. {hint}".rstrip())
    return value


_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def _bounds(low: int | None, high: int | None) -> str:
    if low is not None and high is not None:
        return f" in {low}..{high}"
    if low is not None:
        return f" >= {low}"
    return f" <= {high}" if high is not None else ""


def integer(x: Any, what: str, low: int | None = None, high: int | None = None, *,
            hint: str = "") -> int:
    """``x`` as a Python int in ``low..high`` (either bound may be None) that fits in int64.

    Accepts int, numpy integers and 0-d integer arrays and tensors; refuses bool, float (even
    2.0), str, None and sequences. Raises ModelError naming ``what``, the bounds and the value.
    """
    if isinstance(x, (np.ndarray, np.generic, Tensor)) and x.ndim == 0:
        x = x.item()
    is_int = isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))
    lo = _INT64_MIN if low is None else max(low, _INT64_MIN)
    hi = _INT64_MAX if high is None else min(high, _INT64_MAX)
    if is_int and lo <= x <= hi:
        return int(x)
    why = "" if is_int else f" ({type(x).__name__})"
    if is_int and not _INT64_MIN <= x <= _INT64_MAX:
        why = " (outside int64)"
    raise ModelError(f"{what} must be an integer{_bounds(low, high)}, got {x!r:.80}{why}. "
                     f"{hint}".rstrip())


def as_int64(x: Any, what: str, low: int | None = None, high: int | None = None, *,
             axes: Sequence[str] = (), hint: str = "") -> Tensor:
    """An int64 tensor of a tensor (same device), numpy array or nested list of integers in
    ``low..high`` (either bound may be None).

    Raises ModelError naming the first entry that is not such an integer (``what[i]`` with the
    ``axes`` names, worded as by :func:`integer`: a bool, float, str or None entry of a list is
    one), or the dtype of a float, complex or bool tensor or array.
    """
    if isinstance(x, Tensor):
        if x.is_floating_point() or x.is_complex() or x.dtype == torch.bool:
            raise ModelError(f"{what} must hold integers, got a {x.dtype} tensor. "
                             f"{hint}".rstrip())
        t = x.long()
    else:
        arr = x if isinstance(x, np.ndarray) else None  # lists: each entry is checked
        if arr is None or arr.dtype.kind not in "iu" or (arr.size and arr.max() > _INT64_MAX):
            try:
                arr = np.asarray(x, dtype=object)
            except ValueError as exc:
                raise ModelError(f"{what} could not be read as an array of integers ({exc}). "
                                 f"{hint}".rstrip()) from exc
            for i in np.ndindex(arr.shape):  # name the first entry that is no int64
                integer(arr[i], _where(what, i, axes), low, high, hint=hint)
        t = torch.as_tensor(arr.astype(np.int64))
    if low is not None or high is not None:
        bad = (t < (_INT64_MIN if low is None else low)) | \
            (t > (_INT64_MAX if high is None else high))
        if bad.any():
            i = tuple(int(j) for j in bad.nonzero()[0])
            integer(int(t[i]), _where(what, i, axes), low, high, hint=hint)
    return t


def potential_limit(dtype: torch.dtype, T: int) -> float:
    """The largest |log potential| a T-step chain accepts: finfo.max / (8 T) (log_potentials)."""
    return torch.finfo(dtype).max / (8 * T)


def log_potentials(x: Tensor, name: str, T: int) -> None:
    """Raise ModelError at the first NaN or +inf entry of the log potentials ``x``, or finite
    one with ``|x| > finfo.max / (8 T)``: a path's log potential, a sum of 2T entries (and the
    log-space engine's differences of such sums), must stay within float range.

    Valid input costs one min/max pass (two when ``x`` holds -inf); the entry is located only
    when something is wrong.
    """
    if x.numel() == 0:
        return
    limit = potential_limit(x.dtype, T)
    lo, hi = torch.aminmax(x)
    if hi <= limit and (lo >= -limit or torch.where(torch.isneginf(x), 0.0, x).amin() >= -limit):
        return  # (NaN compares false: it takes the slow path)
    bad = torch.isnan(x) | (x == math.inf)
    if bad.any():
        where = tuple(int(i) for i in bad.nonzero()[0])
        raise ModelError(f"{name} contains NaN or +inf at index {where}; log potentials must "
                         f"be finite or -inf (zero probability)")
    big = torch.isfinite(x) & (x.abs() > limit)
    where = tuple(int(i) for i in big.nonzero()[0])
    raise ModelError(
        f"{name} at index {where} is {x[where].item():.3g}: finite log potentials must "
        f"have |x| <= finfo({x.dtype}).max / (8 T) = {limit:.3g} (T = {T} steps), or a "
        f"trajectory's log-likelihood, a sum of 2T of them, overflows; use -inf for "
        f"a zero probability, or subtract a constant (e.g. each step's maximum)")

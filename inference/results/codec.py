"""JSON values of results, exactly: arrays, log probabilities, and a validating reader.

Python's :mod:`json` writes a float with ``repr``, the shortest decimal string that parses back
to the same float64, so every finite float64 round-trips bit for bit and integers are exact.
Standard JSON has no infinities: a log probability of ``-inf`` is ``null``; in arrays the
non-finite floats are the strings ``"-inf"``, ``"inf"`` and ``"nan"``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from pgm.errors import ModelError

__all__ = ["Reader", "array", "log_prob", "log_probs", "plain", "short"]

_DTYPES = {"int64": torch.int64, "float64": torch.float64, "bool": torch.bool}
_SPECIAL = {"-inf": -math.inf, "inf": math.inf, "nan": math.nan}
#: The largest |integer| a numeric field may hold (int64).
_INT_MAX = 2**63 - 1
#: The most entries an array in a result file may declare.
_MAX_ENTRIES = 10**8


def log_prob(x: Any, what: str) -> float | None:
    """A log probability for the file: the float, or None for -inf; NaN / +inf refused."""
    try:
        value = float(x)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f"cannot save: {what} is {x!r:.60}, not a number") from exc
    if value == -math.inf:
        return None
    if not math.isfinite(value):
        raise ModelError(f"cannot save: {what} is {value}; a result holds finite log "
                         f"probabilities (or -inf), so this one is broken")
    return value


def log_probs(values: Any, what: str) -> list[float | None]:
    try:
        items = list(values)
    except TypeError as exc:
        raise ModelError(f"cannot save: {what} is not a list of numbers") from exc
    return [log_prob(v, f"{what}[{i}]") for i, v in enumerate(items)]


def array(x: Tensor | None) -> dict | None:
    """A tensor as ``{"dtype", "shape", "data"}`` (flat, non-finite floats as strings)."""
    if x is None:
        return None
    x = torch.as_tensor(x).detach().cpu()
    if x.dtype == torch.bool:
        name = "bool"
    elif x.is_floating_point():
        name, x = "float64", x.double()
    else:
        name, x = "int64", x.long()
    data = x.reshape(-1).tolist()
    if name == "float64":
        data = [v if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
                for v in data]
    return {"dtype": name, "shape": list(x.shape), "data": data}


def plain(x: Any, what: str) -> Any:
    """``x`` as JSON types: tensors and arrays to lists, numpy scalars to Python ones, paths
    to strings, non-finite floats to None. ModelError naming ``what`` for anything else."""
    if isinstance(x, Tensor):
        x = x.detach().cpu().tolist()
    elif isinstance(x, np.ndarray):
        if x.dtype == object:
            raise ModelError(f"cannot save {what}: an object array is not JSON data")
        x = x.tolist()
    elif isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, (bool, int, str)) or x is None:
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise ModelError(f"cannot save {what}: key {k!r} is not a string")
            out[k] = plain(v, f"{what}[{k!r}]")
        return out
    if isinstance(x, (list, tuple)):
        return [plain(v, f"{what}[{i}]") for i, v in enumerate(x)]
    raise ModelError(f"cannot save {what}: {type(x).__name__} is not JSON data (use numbers, "
                     f"strings, lists, dicts or tensors)")


def short(value: Any) -> str:
    """A value for a message, at most 60 characters."""
    try:
        text = json.dumps(value) if not isinstance(value, float) else repr(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class Reader:
    """Typed access to the fields of a parsed result; ModelError naming the file and field."""

    def __init__(self, path: Path | None, data: dict, prefix: str = ""):
        self.path, self.data, self.prefix = path, data, prefix

    def fail(self, key: str, problem: str) -> ModelError:
        where = f"{self.path}: " if self.path is not None else ""
        return ModelError(f"{where}field {self.prefix + key!r} {problem}; the file is corrupt or "
                          f"was not written by inference.save; refit and save it again")

    def get(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "is missing")
            return default
        return self.data[key]

    def log_prob(self, key: str, value: Any = ..., where: str = "") -> float:
        value = self.get(key) if value is ... else value
        if value is None:
            return -math.inf
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"{where}is {short(value)}, not a number")
        if isinstance(value, int) and abs(value) > _INT_MAX:
            raise self.fail(key, f"{where}is {short(value)}, out of range")
        value = float(value)
        if math.isnan(value) or value == math.inf:
            raise self.fail(key, f"{where}is {value}, not a log probability")
        return value

    def log_probs(self, key: str, default: Any = ...) -> list[float]:
        values = self.get(key, default)
        if not isinstance(values, list):
            raise self.fail(key, f"is {short(values)}, not a list of numbers")
        return [self.log_prob(key, v, f"entry {i} ") for i, v in enumerate(values)]

    def integer(self, key: str, low: int | None = None, value: Any = ..., where: str = "",
                default: Any = ...) -> int:
        value = (self.get(key, default) if value is ... else value)
        if isinstance(value, bool) or not isinstance(value, int) or abs(value) > _INT_MAX:
            raise self.fail(key, f"{where}is {short(value)}, not an integer (int64)")
        if low is not None and value < low:
            raise self.fail(key, f"{where}is {value}, expected >= {low}")
        return value

    def number(self, key: str, low: float = -math.inf, default: Any = ...) -> float:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or \
                (isinstance(value, int) and abs(value) > _INT_MAX) or \
                not (math.isfinite(value) and value >= low):
            raise self.fail(key, f"is {short(value)}, not a finite number >= {low}")
        return float(value)

    def boolean(self, key: str, default: Any = ...) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"is {short(value)}, not true or false")
        return value

    def mapping(self, key: str, default: Any = ...) -> dict | None:
        value = self.get(key, default)
        if value is not None and not isinstance(value, dict):
            raise self.fail(key, f"is {short(value)}, not an object")
        return value

    def array(self, key: str, default: Any = ...) -> Tensor | None:
        """A tensor written by :func:`array` (None stays None)."""
        value = self.get(key, default)
        if value is None:
            return None
        if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
            raise self.fail(key, f"is {short(value)}, not an array {{dtype, shape, data}}")
        dtype = _DTYPES.get(value["dtype"])
        shape, data = value["shape"], value["data"]
        if dtype is None or not isinstance(shape, list) or not isinstance(data, list) or \
                not all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= _MAX_ENTRIES
                        for n in shape) or math.prod(shape) != len(data):
            raise self.fail(key, f"has dtype {short(value['dtype'])}, shape {short(shape)} and "
                            f"{len(data) if isinstance(data, list) else '?'} entries, which do "
                            f"not make an array")
        return torch.tensor(self._entries(key, data, dtype), dtype=dtype).reshape(shape)

    def _entries(self, key: str, data: list, dtype: torch.dtype) -> list:
        if dtype == torch.bool:
            ok = all(isinstance(v, bool) for v in data)
        elif dtype == torch.int64:
            ok = all(isinstance(v, int) and not isinstance(v, bool) and abs(v) <= _INT_MAX
                     for v in data)
        else:
            data = [_SPECIAL.get(v, v) if isinstance(v, str) else v for v in data]
            ok = all(isinstance(v, int | float) and not isinstance(v, bool)
                     and (not isinstance(v, int) or abs(v) <= _INT_MAX) for v in data)
        if not ok:
            raise self.fail(key, f"holds an entry that is not a {dtype} value")
        return data

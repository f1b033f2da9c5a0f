"""Argument types and limits of the ``pgm`` command line: every number is checked (type, range,
cap) when the command line is parsed, before any work starts."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
from collections.abc import Callable
from typing import Any

__all__ = ["MAX_LENGTH", "MAX_RESTARTS", "MAX_SEED", "MAX_STEPS", "MAX_TRAJECTORIES",
           "MAX_RENDER_LENGTH", "UsageError", "bounded_int", "cell", "cpu_count", "finite_float",
           "gym_kwarg", "join_negative_values", "positive_float", "probability", "seed", "walls"]

#: Most trajectories of one simulation.
MAX_TRAJECTORIES = 10**5
#: Most steps of one simulated trajectory (about 6 s at ~57 us a step).
MAX_LENGTH = 10**5
#: Most simulated steps in all (trajectories x length): about 240 MB of arrays.
MAX_STEPS = 10**7
#: Most EM restarts of one command.
MAX_RESTARTS = 1000
#: Largest seed (the seeds ``inference.em`` accepts: 0..2**63 - 1).
MAX_SEED = 2**63 - 1
#: Most time steps ``pgm render`` unrolls (the drawing has three nodes a step).
MAX_RENDER_LENGTH = 50


class UsageError(Exception):
    """An option that does not apply, or options that contradict each other (status 2)."""


def _number(kind: type, what: str, ok: Callable[[Any], bool]) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` if it satisfies ``ok``, else "expected {what}"."""
    def convert(text: str):
        try:
            value = kind(text.strip())
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r:.40}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value
    convert.__name__ = what  # argparse names the type by it in its own messages
    return convert


def _integer(text: str) -> int:
    """A plain ASCII decimal integer (no ``1_0``, no other scripts' digits, at most 30 digits)."""
    if not re.fullmatch(r"[+-]?[0-9]{1,30}", text, re.ASCII):
        raise ValueError(text)
    return int(text)


def bounded_int(low: int, high: int, what: str = "") -> Callable[[str], int]:
    """An argparse type for an integer in ``low..high``."""
    return _number(_integer, what or f"an integer in {low}..{high}",
                   lambda v: low <= v <= high)


def _real(text: str) -> float:
    if not re.fullmatch(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", text,
                        re.ASCII):
        raise ValueError(text)
    return float(text)


def finite_float(low: float = -math.inf, high: float = math.inf,
                 what: str = "") -> Callable[[str], float]:
    """An argparse type for a finite decimal number in ``[low, high]``."""
    return _number(_real, what or f"a finite number in [{low:g}, {high:g}]",
                   lambda v: math.isfinite(v) and low <= v <= high)


probability = finite_float(0.0, 1.0, "a probability in [0, 1]")
positive_float = _number(_real, "a positive finite number", lambda v: 0.0 < v < math.inf)
seed = bounded_int(0, MAX_SEED, f"a seed in 0..{MAX_SEED} (2**63 - 1)")


def cpu_count() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def cell(text: str) -> tuple[int, int]:
    """``ROW,COL`` as a pair of integers."""
    try:
        r, c = (_integer(v.strip()) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a cell ROW,COL such as 2,3, got "
                                         f"{text!r:.40}") from None
    return r, c


def walls(text: str) -> list[tuple[int, int]]:
    """``R,C;R,C;...`` as a list of cells."""
    return [cell(part.strip()) for part in text.split(";") if part.strip()]


def gym_kwarg(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` for ``gymnasium.make``; VALUE is read as JSON, else kept as a string."""
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier() or not key.isascii():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. is_slippery=false), got "
                                         f"{text!r:.60}")
    try:
        return key, json.loads(value)
    except (ValueError, RecursionError):
        return key, value  # a plain string such as map_name=8x8


_NEGATIVE = re.compile(r"-\.?[0-9]")


def join_negative_values(argv: list[str]) -> list[str]:
    """``--goal -1,-1`` as ``--goal=-1,-1``: argparse reads a value that starts with ``-``
    and is not a plain negative number (``-1,-1``, ``-1e3``) as an option."""
    out: list[str] = []
    for token in argv:
        prev = out[-1] if out else ""
        if _NEGATIVE.match(token) and prev.startswith("--") and "=" not in prev and \
                len(prev) > 2:
            out[-1] = f"{prev}={token}"
        else:
            out.append(token)
    return out

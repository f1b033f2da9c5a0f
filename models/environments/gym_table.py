"""Gymnasium's transition table ``P[s][a] = [(prob, next_state, reward, terminated), ...]`` as
a successor table, with terminal states made absorbing (or kept as Gymnasium has them)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from pgm.checks import ROW_SUM_TOL
from pgm.errors import ModelError

__all__ = ["GymTable", "read_table"]


class GymTable:
    """``index`` (S, K) successor states, ``probs`` (A, S, K), ``terminal`` (sorted states
    entered by a transition flagged ``terminated``)."""

    def __init__(self, index: torch.Tensor, probs: torch.Tensor, terminal: list[int]):
        self.index, self.probs, self.terminal = index, probs, terminal


def _entry(name: str, entry: Any, s: int, a: int, k: int, S: int) -> tuple[float, int, bool]:
    """(prob, next state, terminated) of ``P[s][a][k]``; ModelError if malformed."""
    where = f"{name}: P[{s}][{a}][{k}] (state {s}, action {a})"
    try:
        prob, nxt = float(entry[0]), int(entry[1])
        terminated = bool(entry[3]) if len(entry) > 3 else False
    except (TypeError, ValueError, IndexError, OverflowError) as exc:
        raise ModelError(f"{where} is {entry!r:.60}, not (prob, next_state, reward, "
                         f"terminated)") from exc
    if not 0 <= nxt < S:
        raise ModelError(f"{where} goes to next state {nxt}, outside 0..{S - 1}.")
    if not (math.isfinite(prob) and prob >= 0):
        raise ModelError(f"{where} has probability {prob}; probabilities must be finite and "
                         f"non-negative.")
    return prob, nxt, terminated


def _outcomes(name: str, P: dict, s: int, a: int, S: int) -> tuple[dict[int, float], set]:
    """({next state: probability} of ``P[s][a]``, the next states flagged terminated)."""
    row = P[s]
    if isinstance(row, dict):
        entries = row.get(a)
    else:
        entries = row[a] if isinstance(row, list | tuple) and a < len(row) else None
    if not entries:
        raise ModelError(f"{name}: P[{s}][{a}] (state {s}, action {a}) is missing or empty, so "
                         f"p(. | s, a) is undefined; every state needs an outcome for every "
                         f"action.")
    out: dict[int, float] = {}
    terminal = set()
    for k, entry in enumerate(entries):
        prob, nxt, terminated = _entry(name, entry, s, a, k, S)
        out[nxt] = out.get(nxt, 0.0) + prob
        if terminated and prob > 0:
            terminal.add(nxt)
    total = math.fsum(out.values())
    if abs(total - 1.0) > ROW_SUM_TOL:
        raise ModelError(f"{name}: P[{s}][{a}] (state {s}, action {a}) probabilities sum to "
                         f"{total:.12g}, not 1; gymnasium's table is not a distribution here, "
                         f"fix the environment or renormalise its P before converting.")
    return out, terminal


def read_table(name: str, P: dict, S: int, A: int, absorbing: bool) -> GymTable:
    """The successor table of ``P`` (states ``0..S-1``, actions ``0..A-1``).

    With ``absorbing``, every action keeps a terminal state where it is (p = 1), the episode's
    end as a Markov chain; otherwise ``P``'s own rows are kept (Gymnasium never uses them:
    ``step`` is not called after ``terminated``, and in CliffWalking and Taxi they move on).
    """
    rows: list[list[dict[int, float]]] = []
    terminal: set[int] = set()
    for s in range(S):
        row = []
        for a in range(A):
            out, ends = _outcomes(name, P, s, a, S)
            row.append(out)
            terminal |= ends
        rows.append(row)
    if absorbing:
        for s in terminal:
            rows[s] = [{s: 1.0} for _ in range(A)]
    K = max(len(set().union(*row)) for row in rows)
    index = np.empty((S, K), dtype=np.int64)
    probs = np.zeros((A, S, K))
    for s, row in enumerate(rows):
        nexts = sorted(set().union(*row))
        index[s] = nexts + [nexts[0]] * (K - len(nexts))
        slot = {n: k for k, n in enumerate(nexts)}
        for a, out in enumerate(row):
            for n, p in out.items():
                probs[a, s, slot[n]] = p
    probs /= probs.sum(-1, keepdims=True)  # the last-ulp drift of the sums
    return GymTable(torch.as_tensor(index), torch.as_tensor(probs), sorted(terminal))

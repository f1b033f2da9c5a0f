"""Transition operators: the handful of products the chain recursions need, one class per kind.

Every recursion of the engine (the scaled forward and backward passes, the log-space fallback,
Viterbi, path sampling) is written once against this interface; ``t`` is always the source
step of a move ``t -> t + 1`` (0-based, ``0 <= t <= T - 2``), the same ``t`` for the whole
batch. An operator holds either log potentials (``log p(s_{t+1} = j | s_t = i)`` at
``[..., i, j]``, -inf for a structural zero) or their shifted exponentials (:meth:`exp`); the
products are named for which:

* probability space: ``left(x, t) = x @ P_t``, ``right(x, t) = P_t @ x`` for (B, S) rows,
  ``counts(a, w) = sum_{b,t} a_t^T w_t * P_t`` (the pairwise statistics);
* log space: ``log_left``, ``log_right`` (log-sum-exp products), ``max_left`` (max-product
  with the lowest argmax), ``log_pairs`` (the (B, S, W) pairwise log weights of one move),
  ``log_column`` (one column of log P_t per sampled state), ``log_steps`` (the dense
  (B or 1, T - 1, S, S) matrices, for the parallel scan).

Kinds: :class:`Dense` (S, S), :class:`Batched` (B, S, S), :class:`TimeVarying` (T', S, S) or
(B, T', S, S) with ``T' >= T - 1`` and :class:`Sparse` (a :class:`pgm.RowSparse` (S, S)).
:func:`as_operator` turns what the public functions accept into one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .checks import log_potentials
from .errors import ModelError
from .sparse import RowSparse

__all__ = ["Batched", "Dense", "Sparse", "TimeVarying", "Transitions", "as_operator"]

_NEG_INF = float("-inf")


def _shift(values: Tensor, dims: tuple[int, ...]) -> tuple[Tensor, Tensor]:
    """exp(values - max) with the max over ``dims`` (0 where it is -inf), and the max (kept)."""
    top = values.amax(dim=dims, keepdim=True)
    top = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
    return torch.exp(values - top), top


def _lost(values: Tensor, log_values: Tensor) -> Tensor:
    """Entries whose log potential is finite but whose shifted exponential is below tiny."""
    return (values < torch.finfo(values.dtype).tiny) & torch.isfinite(log_values)


@dataclass(frozen=True)
class Transitions:
    """Base of the transition kinds (module docstring).

    Attributes:
        values: the kind's tensor (log potentials, or shifted exponentials after :meth:`exp`).
        shift: what :meth:`exp` subtracted (None for log potentials).
    """

    values: Tensor
    shift: Tensor | None = None

    #: whether the operator has one matrix per trajectory (rows() selects them)
    batched = False

    # ---------------------------------------------------------------- bookkeeping
    def check(self, B: int, T: int, S: int) -> None:
        """Raise ModelError unless the operator fits B trajectories of T steps over S states."""
        raise NotImplementedError

    def with_values(self, values: Tensor, shift: Tensor | None = None) -> Transitions:
        return replace(self, values=values, shift=shift)

    def to(self, dtype: torch.dtype) -> Transitions:
        return self.with_values(self.values.to(dtype))

    def exp(self) -> Transitions:
        """The shifted exponentials, ``shift`` the (per-trajectory) maximum subtracted."""
        values, top = _shift(self.values, (-2, -1))
        return self.with_values(values, top[..., 0, 0])

    def shift_total(self, lengths: Tensor) -> Tensor:
        """(B,) float64 sum of the shifts over each trajectory's ``length - 1`` moves."""
        return self.shift.double() * (lengths - 1).double()

    def step_shift(self, T: int) -> Tensor:
        """(B or 1, T - 1) the shift :meth:`exp` subtracted from each move's log potentials."""
        return self.shift.reshape(-1, 1).expand(-1, T - 1)

    def lost(self, log: Transitions) -> Tensor:
        """() or (B,) bool: a finite log potential whose exponential here is subnormal or 0."""
        bad = _lost(self.values, log.values)
        return bad.flatten(1).any(-1) if self.batched else bad.any()

    def rows(self, rows: Tensor) -> Transitions:
        """The operator of the sub-batch ``rows`` (itself unless :attr:`batched`)."""
        if not self.batched:
            return self
        return self.with_values(self.values[rows],
                                None if self.shift is None else self.shift[rows])

    @property
    def width(self) -> int:
        """W: the slots per row of the counts (S for dense kinds)."""
        return self.values.shape[-1]

    def matrix(self, t: int) -> Tensor:
        """The (S, S) or (B, S, S) matrix of move ``t``."""
        return self.values

    def as_counts(self, counts: Tensor) -> Tensor | RowSparse:
        """The public form of summed (S, W) counts from :meth:`collect`."""
        return counts

    # ---------------------------------------------------------------- probability space
    def left(self, x: Tensor, t: int) -> Tensor:
        m = self.matrix(t)
        return x @ m if m.dim() == 2 else torch.bmm(x.unsqueeze(1), m).squeeze(1)

    def right(self, x: Tensor, t: int) -> Tensor:
        m = self.matrix(t).transpose(-1, -2)
        return x @ m if m.dim() == 2 else torch.bmm(x.unsqueeze(1), m).squeeze(1)

    def counts(self, a: Tensor, w: Tensor) -> Tensor | RowSparse:
        """sum over b, t of ``a[b, t, i] P_t[i, j] w[b, t, j]`` for (B, T - 1, S) a and w."""
        S = a.shape[-1]
        return (a.reshape(-1, S).T @ w.reshape(-1, S)) * self.values

    # ---------------------------------------------------------------- log space
    def log_left(self, x: Tensor, t: int) -> Tensor:
        return torch.logsumexp(x.unsqueeze(-1) + self.matrix(t), dim=-2)

    def log_right(self, x: Tensor, t: int) -> Tensor:
        return torch.logsumexp(self.matrix(t) + x.unsqueeze(-2), dim=-1)

    def max_left(self, x: Tensor, t: int) -> tuple[Tensor, Tensor]:
        """``max_i x[b, i] + log P_t[i, j]`` and its lowest argmax ``i``, (B, S) each."""
        return (x.unsqueeze(-1) + self.matrix(t)).max(dim=-2)

    def log_pairs(self, ahead: Tensor, t: int) -> Tensor:
        """(B, S, W) ``log P_t[i, j] + ahead[b, j]`` on the operator's slots (W = S dense)."""
        return self.matrix(t) + ahead[:, None, :]

    def collect(self, per_step: list[Tensor], width: int) -> Tensor | RowSparse:
        """The counts from per-move (S, W) sums (moves T - 2 down to 0)."""
        return self.as_counts(sum(per_step))

    def log_column(self, state: Tensor, t: int) -> Tensor:
        """(n, B, S) ``log P_t[:, state[n, b]]`` for (n, B) states."""
        m = self.matrix(t).transpose(-1, -2)
        if m.dim() == 2:
            return m[state]
        return m[torch.arange(state.shape[1], device=state.device).expand_as(state), state]

    def log_steps(self, B: int, T: int) -> Tensor:
        """(B or 1, T - 1, S, S) dense log matrices of the moves (for the parallel scan)."""
        m = self.values if self.batched else self.values.unsqueeze(0)
        return m.unsqueeze(1).expand(-1, T - 1, -1, -1)


@dataclass(frozen=True)
class Dense(Transitions):
    """One (S, S) matrix for every trajectory and step."""

    def check(self, B: int, T: int, S: int) -> None:
        if self.values.shape != (S, S):
            raise ModelError(f"log_trans must have shape (S, S) or (B, S, S) with S = {S}, "
                             f"B = {B}, got {tuple(self.values.shape)}")
        log_potentials(self.values, "log_trans", T)


@dataclass(frozen=True)
class Batched(Transitions):
    """One (S, S) matrix per trajectory: values (B, S, S)."""

    batched = True

    def check(self, B: int, T: int, S: int) -> None:
        if self.values.shape != (B, S, S):
            raise ModelError(f"log_trans must have shape (S, S) or (B, S, S) with S = {S}, "
                             f"B = {B}, got {tuple(self.values.shape)}")
        log_potentials(self.values, "log_trans", T)

    def counts(self, a: Tensor, w: Tensor) -> Tensor:
        return (torch.einsum("bts,btr->bsr", a, w) * self.values).sum(0)


@dataclass(frozen=True)
class TimeVarying(Transitions):
    """One matrix per move: values (T', S, S), or (B, T', S, S) per trajectory, with
    ``values[..., t, i, j] = log p(s_{t+1} = j | s_t = i)`` (0-based t, ``T' >= T - 1``;
    entries from T - 1 on are unused). Counts come back per move, (T', S, S)."""

    def __post_init__(self):
        if not isinstance(self.values, Tensor) or self.values.dim() not in (3, 4):
            shape = tuple(getattr(self.values, "shape", ()))
            raise ModelError(f"TimeVarying needs a (T, S, S) or (B, T, S, S) tensor, got "
                             f"shape {shape}")

    @property
    def batched(self) -> bool:  # type: ignore[override]
        return self.values.dim() == 4

    def check(self, B: int, T: int, S: int) -> None:
        shape = tuple(self.values.shape)
        lead = (B,) if self.batched else ()
        if shape[:-3] != lead or shape[-2:] != (S, S) or shape[-3] < T - 1:
            raise ModelError(f"TimeVarying log_trans must have shape (T', S, S) or (B, T', S, S) "
                             f"with T' >= T - 1 = {T - 1}, S = {S}, B = {B}; got {shape}")
        log_potentials(self.values, "TimeVarying log_trans", T)

    def exp(self) -> TimeVarying:
        values, top = _shift(self.values, (-2, -1))  # one shift per move
        return self.with_values(values, top[..., 0, 0])

    def shift_total(self, lengths: Tensor) -> Tensor:
        shift = self.shift.double()
        if not self.batched:
            shift = shift.expand(len(lengths), -1)
        total = torch.cat([torch.zeros_like(shift[:, :1]), shift.cumsum(-1)], -1)
        return total.gather(1, (lengths - 1)[:, None])[:, 0]

    def step_shift(self, T: int) -> Tensor:
        shift = self.shift if self.batched else self.shift.unsqueeze(0)
        return shift[:, :T - 1]

    def matrix(self, t: int) -> Tensor:
        return self.values[..., t, :, :]

    def counts(self, a: Tensor, w: Tensor) -> Tensor:
        moves = a.shape[1]
        per = torch.einsum("bts,btr->btsr", a, w) * (
            self.values[:, :moves] if self.batched else self.values[:moves])
        return self._pad(per.sum(0))

    def _pad(self, per_move: Tensor) -> Tensor:
        out = torch.zeros(self.values.shape[-3:], dtype=per_move.dtype, device=per_move.device)
        out[:len(per_move)] = per_move
        return out

    def collect(self, per_step: list[Tensor], width: int) -> Tensor:
        if not per_step:
            return self._pad(self.values.new_zeros(0, *self.values.shape[-2:]))
        return self._pad(torch.stack(per_step[::-1]))

    def log_steps(self, B: int, T: int) -> Tensor:
        m = self.values if self.batched else self.values.unsqueeze(0)
        return m[:, :T - 1]


@dataclass(frozen=True)
class Sparse(Transitions):
    """A :class:`pgm.RowSparse` (S, S): ``values`` is the RowSparse (O(S K) products)."""

    def check(self, B: int, T: int, S: int) -> None:
        if self.values.n_states != S:
            raise ModelError(f"the RowSparse log_trans is over {self.values.n_states} states, "
                             f"log_obs over S = {S}")
        log_potentials(self.values.values, "log_trans", T)

    def to(self, dtype: torch.dtype) -> Sparse:
        return self.with_values(self.values.with_values(self.values.values.to(dtype)))

    def exp(self) -> Sparse:
        values, top = _shift(self.values.values, (-2, -1))
        return self.with_values(self.values.with_values(values), top[0, 0])

    def lost(self, log: Transitions) -> Tensor:
        return _lost(self.values.values, log.values.values).any()

    @property
    def width(self) -> int:
        return self.values.index.shape[1]

    def as_counts(self, counts: Tensor) -> RowSparse:
        return self.values.with_values(counts)

    def left(self, x: Tensor, t: int) -> Tensor:
        return self.values.left(x)

    def right(self, x: Tensor, t: int) -> Tensor:
        return self.values.right(x)

    def counts(self, a: Tensor, w: Tensor) -> RowSparse:
        S = a.shape[-1]
        pairs = self.values.pairs(a.reshape(-1, S), w.reshape(-1, S))
        return self.as_counts(pairs * self.values.values)

    def log_left(self, x: Tensor, t: int) -> Tensor:
        return self.values.log_left(x)

    def log_right(self, x: Tensor, t: int) -> Tensor:
        return self.values.log_right(x)

    def max_left(self, x: Tensor, t: int) -> tuple[Tensor, Tensor]:
        return self.values.max_left(x)

    def log_pairs(self, ahead: Tensor, t: int) -> Tensor:
        return self.values.values + ahead[:, self.values.index]

    def log_column(self, state: Tensor, t: int) -> Tensor:
        transposed = self._transposed
        out = torch.full((*state.shape, self.values.n_states), _NEG_INF,
                         dtype=transposed.values.dtype, device=state.device)
        return out.scatter_reduce(-1, transposed.index[state], transposed.values[state],
                                  reduce="amax")

    @property
    def _transposed(self) -> RowSparse:
        cached = self.__dict__.get("_transpose")
        if cached is None:
            cached = self.values.transpose(fill=_NEG_INF)
            object.__setattr__(self, "_transpose", cached)
        return cached

    def log_steps(self, B: int, T: int) -> Tensor:
        dense = self.values.to_dense(fill=_NEG_INF)
        return dense[None, None].expand(1, T - 1, -1, -1)


def as_operator(log_trans) -> Transitions:
    """The operator of a public ``log_trans``: an operator as given, a RowSparse as
    :class:`Sparse`, a (S, S) tensor as :class:`Dense` and a (B, S, S) one as :class:`Batched`
    (array-likes through ``to_tensor``, which the caller supplies validated)."""
    if isinstance(log_trans, Transitions):
        return log_trans
    if isinstance(log_trans, RowSparse):
        return Sparse(log_trans)
    return Batched(log_trans) if log_trans.dim() == 3 else Dense(log_trans)

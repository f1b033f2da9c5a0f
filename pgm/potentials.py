"""Validated, shifted chain potentials: what every recursion and backend of :mod:`pgm.chain`
works on (the conventions are those of :mod:`pgm.chain`).

:func:`prepare` checks ``log_init``, ``log_trans`` and ``log_obs`` and returns a
:class:`Chain` holding them as given and as shifted exponentials (``exp(x - max)``, per step
for the evidence, per move for the transitions); :func:`unsafe` says which trajectories the
scaled recursions may have got wrong, so that the log-space path redoes them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from . import kernels
from .checks import as_float64, as_int64, log_potentials, potential_limit
from .errors import ModelError
from .evidence import SparseEvidence
from .operators import Transitions, as_operator
from .sparse import RowSparse

__all__ = ["Chain", "as_float", "lengths_of", "prepare", "prepare_potentials", "unsafe"]


@dataclass(frozen=True)
class Chain:
    """Validated, exponentiated potentials of B trajectories padded to T steps over S states."""

    init: Tensor  # (B, S) exp(log_init - init_shift)
    init_shift: Tensor  # (B,)
    trans: Transitions  # exp(log_trans - shift), the shift in trans.shift
    emis: Tensor  # (B, T, S) exp(log_obs - emis_shift), ones past the length
    emis_shift: Tensor  # (B, T), zeros past the length
    mask: Tensor  # (B, T) bool, t < length
    lengths: Tensor  # (B,) int64
    log_init: Tensor  # (B, S) as given (for Viterbi)
    log_trans: Transitions  # as given (for the log-space paths)
    log_obs: Tensor  # (B, T, S) as given, zeros past the length
    ids: Tensor  # (B,) trajectory numbers as the caller knows them (for error messages)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.emis.shape)  # type: ignore[return-value]

    def rows(self, rows: Tensor) -> Chain:
        """The sub-batch of trajectories selected by the (B,) bool mask (or indices) ``rows``."""
        fields = {name: getattr(self, name)[rows] for name in _BATCH_FIELDS}
        return replace(self, trans=self.trans.rows(rows), log_trans=self.log_trans.rows(rows),
                       **fields)


_BATCH_FIELDS = ("init", "init_shift", "emis", "emis_shift", "mask", "lengths", "log_init",
                 "log_obs", "ids")


def as_float(x, name: str) -> Tensor:
    """A real floating tensor: floating tensors as given, integer and bool tensors and
    array-likes as float64; complex or non-numeric input is a ModelError."""
    if not isinstance(x, Tensor):
        return as_float64(x, name)
    if x.is_complex():
        raise ModelError(f"{name} is a complex tensor ({x.dtype}); log potentials are real "
                         f"numbers: pass {name}.real if its imaginary part is meant to be zero")
    return x if x.is_floating_point() else x.to(torch.float64)


def _shifted_exp(x: Tensor, dims: tuple[int, ...]) -> tuple[Tensor, Tensor]:
    """exp(x - max) with the max over ``dims`` (0 where the max is -inf), and the max."""
    shift = x.amax(dim=dims, keepdim=True)
    shift = torch.where(torch.isfinite(shift), shift, torch.zeros_like(shift))
    return torch.exp(x - shift), shift


def lengths_of(lengths, B: int, T: int, device) -> Tensor:
    """The validated (B,) int64 lengths in 1..T (all T if ``None``)."""
    if lengths is None:
        return torch.full((B,), T, dtype=torch.long, device=device)
    lengths = as_int64(lengths, "lengths", 1, T, axes=("trajectory",),
                       hint=f"lengths[b] is the number of valid steps of trajectory b, at "
                            f"most T = {T} (the padded length of log_obs)")
    if lengths.shape != (B,):
        raise ModelError(f"lengths must have shape ({B},), one length per trajectory of "
                         f"log_obs, got shape {tuple(lengths.shape)}")
    return lengths.to(device)


def prepare(log_init, log_trans, log_obs, lengths) -> Chain:
    """The :class:`Chain` of public arguments (a SparseEvidence ``log_obs`` is expanded)."""
    if isinstance(log_obs, SparseEvidence):  # the functions that need (B, T, S) arrays
        log_obs = log_obs.dense()
    log_obs = as_float(log_obs, "log_obs")
    if log_obs.dim() != 3:
        raise ModelError(
            f"log_obs must have shape (B, T, S) = (trajectories, steps, states), got shape "
            f"{tuple(log_obs.shape)}; add a leading batch axis for a single trajectory"
        )
    B, T, S = log_obs.shape
    if B == 0 or T == 0 or S == 0:
        raise ModelError(f"log_obs has an empty axis: shape (B, T, S) = {(B, T, S)}")
    dtype = log_obs.dtype
    log_init, log_trans, init, init_shift, trans = prepare_potentials(
        log_init, log_trans, B, T, S, dtype)
    # compiled: the range check in the read of the per-step maxima
    maxima = kernels.step_maxima(log_obs, potential_limit(dtype, T)) \
        if kernels.usable(log_obs) else None
    if maxima is None:
        log_potentials(log_obs, "log_obs", T)  # (raises, locating what is wrong, if anything is)
    lengths = lengths_of(lengths, B, T, log_obs.device)
    mask = torch.arange(T, device=log_obs.device) < lengths[:, None]
    if maxima is not None:  # ones past the lengths
        emis, emis_shift = kernels.shifted_exp(log_obs, lengths, maxima)
    if not bool(mask.all()):
        log_obs = torch.where(mask[..., None], log_obs, torch.zeros((), dtype=dtype))
    if maxima is None:
        emis, emis_shift = _shifted_exp(log_obs, (-1,))
        emis_shift = emis_shift[..., 0]
    return Chain(init=init, init_shift=init_shift, trans=trans, emis=emis,
                 emis_shift=emis_shift, mask=mask, lengths=lengths, log_init=log_init,
                 log_trans=log_trans, log_obs=log_obs, ids=torch.arange(B, device=log_obs.device))


def prepare_potentials(log_init, log_trans, B: int, T: int, S: int, dtype: torch.dtype):
    """Validated log_init (B, S) and log_trans (an operator) in ``dtype``, and their shifted
    exponentials: (log_init, log_trans, init, init_shift (B,), trans)."""
    log_init = as_float(log_init, "log_init").to(dtype)
    if not isinstance(log_trans, Transitions | RowSparse):
        log_trans = as_float(log_trans, "log_trans")
    log_trans = as_operator(log_trans).to(dtype)
    if log_init.shape == (S,):
        log_init = log_init.expand(B, S)
    elif log_init.shape != (B, S):
        raise ModelError(f"log_init must have shape (S,) or (B, S) = ({S},) or ({B}, {S}), "
                         f"got {tuple(log_init.shape)}")
    log_trans.check(B, T, S)
    log_potentials(log_init, "log_init", T)
    init, init_shift = _shifted_exp(log_init, (-1,))
    return log_init, log_trans, init, init_shift[..., 0], log_trans.exp()


def unsafe(chain: Chain, scale: Tensor) -> Tensor:
    """(B,) bool: trajectories whose scaled recursion may have lost states to underflow.

    A step normaliser c_t below tiny^0.9 (~1e-277) means the mass now sits on states whose
    filtered probability was once near float underflow, so their rounding may matter; c_t = 0
    may be an impossible sequence or total underflow. So are trajectories whose initial or
    transition potentials lost entries to underflow (:func:`lost_potentials`).
    """
    tiny = torch.finfo(scale.dtype).tiny ** 0.9
    return ((~(scale >= tiny) | ~torch.isfinite(scale)).any(-1)
            | lost_potentials(chain.init, chain.log_init, chain.trans, chain.log_trans))


def lost_potentials(init: Tensor, log_init: Tensor, trans: Transitions,
                    log_trans: Transitions) -> Tensor:
    """(B,) bool: trajectories with a finite initial or transition log potential more than
    ~708 nats (float64; ~87 in float32) below its maximum, so that its exponential is subnormal
    or zero: the scaled recursion would drop a move that later steps can make decisive."""
    lost = (init < torch.finfo(init.dtype).tiny) & torch.isfinite(log_init)
    return lost.any(-1) | trans.lost(log_trans)


def scaled_log_likelihood(chain: Chain, scale: Tensor) -> Tensor:
    """(B,) float64 log p(y) = sum_t log c_t + the shifts of the evidence, init and moves
    (:func:`shift_total`, summed apart: huge shifts that cancel do not swallow the log c_t)."""
    return torch.where(chain.mask, scale.double().log(), 0.0).sum(-1) + shift_total(chain)


def shift_total(chain: Chain) -> Tensor:
    """(B,) float64 sum of what :func:`prepare` subtracted along each trajectory: the shift of
    the initial potentials, of the evidence at each step within the length, of each move."""
    emis = torch.where(chain.mask, chain.emis_shift.double(), 0.0).sum(-1)
    return emis + chain.init_shift.double() + chain.trans.shift_total(chain.lengths)


def last(x: Tensor, lengths: Tensor) -> Tensor:
    """x[b, lengths[b] - 1] for (B, T, ...) x."""
    return x[torch.arange(len(lengths), device=x.device), lengths - 1]

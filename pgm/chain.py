"""Exact inference on a discrete Markov chain with per-step evidence (an HMM's marginal chain).

Everything here is a pure function of potentials, batched over ``B`` trajectories padded to a
common length ``T``:

* ``log_init``  (S,) or (B, S): log p(s_1 = s), or any log potential on the first state;
* ``log_trans`` (S, S) or (B, S, S): log p(s_{t+1} = j | s_t = i) at ``[..., i, j]``, or a
  :class:`pgm.RowSparse` (S, S) of log potentials (-inf in empty slots) costing O(S K) a step;
* ``log_obs``   (B, T, S): log p(y_t | s_t = s) (0 for a missing observation);
* ``lengths``   (B,) int: the number of valid steps of each trajectory (default ``T``).

Log potentials are real and finite or -inf (zero probability); a complex, NaN or +inf entry is
a :class:`pgm.ModelError`, and so is a finite one with ``|x| > finfo(dtype).max / (8 T)``
(~2e307 / T in float64): a path's log potential sums 2T entries and must not overflow.

Conventions: no transition before the first observation (``s_1 ~ init``), no end-state
potential, entries past a trajectory's length are ignored. The recursions run in probability
space with one scale factor per step (``c_t = p(y_t | y_<t)``), after subtracting the per-step
maximum of ``log_obs`` and the global maxima of ``log_init``/``log_trans``, so they neither
underflow nor overflow at any ``T``; ``log p(y) = sum_t log c_t + shifts``, summed once in float64.
No autograd graph is built (cost: two matrix-vector products per step and O(B T S) memory).
On CPU tensors each pass over T runs as one compiled loop (:mod:`pgm.kernels`); elsewhere (and
with ``COMPILED = False``) the same recursions run step by step in torch.
:func:`expected_counts` returns the EM statistics alone and takes :class:`pgm.SparseEvidence`.

An impossible sequence (zero likelihood) raises :class:`pgm.ModelError` naming the trajectory
and the first time step at which no state is possible.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from . import kernels
from .checks import as_float64, as_int64, integer, log_potentials
from .draws import categorical
from .errors import ImpossibleData, ModelError
from .evidence import SparseEvidence
from .sparse import RowSparse

__all__ = ["Counts", "Posterior", "expected_counts", "forward_backward", "log_likelihood",
           "viterbi", "sample_paths"]

#: Run the scaled recursions through the compiled loops of :mod:`pgm.kernels` on CPU tensors
#: (False: the step-by-step torch loops, which serve every other device).
COMPILED = True


@dataclass(frozen=True)
class Posterior:
    """Exact posterior summaries of a batch of chains.

    Attributes:
        log_likelihood: (B,) log p(y_b), float64.
        state_marginals: (B, T, S) p(s_t = s | y_b); rows past a trajectory's length are zero.
        transition_counts: (S, S) sum over b and t of p(s_t = i, s_{t+1} = j | y_b); a
            :class:`RowSparse` on the pattern of ``log_trans`` when that is sparse.
        initial_counts: (S,) sum over b of p(s_1 = s | y_b).
    """

    log_likelihood: Tensor
    state_marginals: Tensor
    transition_counts: Tensor | RowSparse
    initial_counts: Tensor


@dataclass(frozen=True)
class _Chain:
    """Validated, exponentiated potentials (private)."""

    init: Tensor  # (B, S) exp(log_init - init_shift)
    init_shift: Tensor  # (B,)
    trans: Tensor | RowSparse  # (S, S), (B, S, S) or RowSparse: exp(log_trans - trans_shift)
    trans_shift: Tensor  # () or (B,)
    emis: Tensor  # (B, T, S) exp(log_obs - emis_shift), ones past the length
    emis_shift: Tensor  # (B, T), zeros past the length
    mask: Tensor  # (B, T) bool, t < length
    lengths: Tensor  # (B,) int64
    log_init: Tensor  # (B, S) as given (for Viterbi)
    log_trans: Tensor | RowSparse  # as given (for the log-space paths)
    log_obs: Tensor  # (B, T, S) as given, zeros past the length
    ids: Tensor  # (B,) trajectory numbers as the caller knows them (for error messages)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.emis.shape)  # type: ignore[return-value]

    @property
    def batched_trans(self) -> bool:
        return isinstance(self.trans, Tensor) and self.trans.dim() == 3

    @property
    def sparse(self) -> bool:
        return isinstance(self.trans, RowSparse)


def _as_float(x, name: str) -> Tensor:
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


def _lengths(lengths, B: int, T: int, device) -> Tensor:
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


def _prepare(log_init, log_trans, log_obs, lengths) -> _Chain:
    if isinstance(log_obs, SparseEvidence):  # the functions that need (B, T, S) arrays
        log_obs = log_obs.dense()
    log_obs = _as_float(log_obs, "log_obs")
    if log_obs.dim() != 3:
        raise ModelError(
            f"log_obs must have shape (B, T, S) = (trajectories, steps, states), got shape "
            f"{tuple(log_obs.shape)}; add a leading batch axis for a single trajectory"
        )
    B, T, S = log_obs.shape
    if B == 0 or T == 0 or S == 0:
        raise ModelError(f"log_obs has an empty axis: shape (B, T, S) = {(B, T, S)}")
    dtype = log_obs.dtype
    log_init, log_trans, init, init_shift, trans, trans_shift = _potentials(
        log_init, log_trans, B, T, S, dtype)
    log_potentials(log_obs, "log_obs", T)
    lengths = _lengths(lengths, B, T, log_obs.device)
    mask = torch.arange(T, device=log_obs.device) < lengths[:, None]
    if not bool(mask.all()):
        log_obs = torch.where(mask[..., None], log_obs, torch.zeros((), dtype=dtype))
    emis, emis_shift = _shifted_exp(log_obs, (-1,))
    return _Chain(init=init, init_shift=init_shift, trans=trans, trans_shift=trans_shift,
                  emis=emis, emis_shift=emis_shift[..., 0], mask=mask, lengths=lengths,
                  log_init=log_init, log_trans=log_trans, log_obs=log_obs,
                  ids=torch.arange(B, device=log_obs.device))


def _potentials(log_init, log_trans, B: int, T: int, S: int, dtype: torch.dtype):
    """Validated log_init (B, S) and log_trans in ``dtype``, and their shifted exponentials:
    (log_init, log_trans, init, init_shift (B,), trans, trans_shift (() or (B,)))."""
    log_init = _as_float(log_init, "log_init").to(dtype)
    sparse = isinstance(log_trans, RowSparse)
    if sparse:
        if log_trans.n_states != S:
            raise ModelError(f"the RowSparse log_trans is over {log_trans.n_states} states, "
                             f"log_obs over S = {S}")
        log_trans = log_trans.with_values(log_trans.values.to(dtype))
    else:
        log_trans = _as_float(log_trans, "log_trans").to(dtype)
    if log_init.shape == (S,):
        log_init = log_init.expand(B, S)
    elif log_init.shape != (B, S):
        raise ModelError(f"log_init must have shape (S,) or (B, S) = ({S},) or ({B}, {S}), "
                         f"got {tuple(log_init.shape)}")
    if not sparse and log_trans.shape not in ((S, S), (B, S, S)):
        raise ModelError(f"log_trans must have shape (S, S) or (B, S, S) with S = {S}, B = {B}, "
                         f"got {tuple(log_trans.shape)}")
    log_potentials(log_init, "log_init", T)
    log_potentials(log_trans.values if sparse else log_trans, "log_trans", T)
    init, init_shift = _shifted_exp(log_init, (-1,))
    if sparse:
        values, trans_shift = _shifted_exp(log_trans.values.unsqueeze(0), (-2, -1))
        trans, trans_shift = log_trans.with_values(values[0]), trans_shift[0]
    else:
        trans, trans_shift = _shifted_exp(log_trans, (-2, -1))
    return log_init, log_trans, init, init_shift[..., 0], trans, trans_shift[..., 0, 0]


_BATCH_FIELDS = ("init", "init_shift", "emis", "emis_shift", "mask", "lengths", "log_init",
                 "log_obs", "ids")


def _rows(chain: _Chain, rows: Tensor) -> _Chain:
    """The sub-batch of trajectories selected by the (B,) bool mask ``rows``."""
    fields = list(_BATCH_FIELDS)
    if chain.batched_trans:
        fields += ["trans", "log_trans", "trans_shift"]
    return replace(chain, **{name: getattr(chain, name)[rows] for name in fields})


def _propagate(x: Tensor, trans: Tensor | RowSparse) -> Tensor:
    """(B, S) row vectors times the transition matrix: ``x @ P``."""
    if isinstance(trans, RowSparse):
        return trans.left(x)
    if trans.dim() == 2:
        return x @ trans
    return torch.bmm(x.unsqueeze(1), trans).squeeze(1)


def _pull(x: Tensor, trans: Tensor | RowSparse) -> Tensor:
    """The transition matrix times (B, S) column vectors: ``P @ x`` per trajectory."""
    if isinstance(trans, RowSparse):
        return trans.right(x)
    return _propagate(x, trans.transpose(-1, -2))


def _compiled(chain: _Chain) -> bool:
    return COMPILED and kernels.usable(chain.emis)


def _forward(chain: _Chain, store: bool = True) -> tuple[Tensor | None, Tensor]:
    """Filtered marginals alpha (B, T, S), alpha_t = p(s_t | y_<=t), and scales c (B, T).

    alpha_t ∝ (alpha_{t-1} @ P) * e_t, c_t = its normaliser; c_t = 1 past the length.
    alpha may be ``None`` when not ``store``.
    """
    if _compiled(chain):
        return kernels.forward(chain.init, chain.trans, chain.emis, chain.lengths, store)
    B, T, S = chain.shape
    emis, mask = chain.emis, chain.mask
    all_valid = mask.all(0).tolist()
    alpha = torch.empty_like(emis)
    scale = torch.ones(B, T, dtype=emis.dtype, device=emis.device)
    a = chain.init * emis[:, 0]
    c = a.sum(-1)
    a = a / c[:, None]
    alpha[:, 0], scale[:, 0] = a, c
    for t in range(1, T):
        new = _propagate(a, chain.trans) * emis[:, t]
        c = new.sum(-1)
        new = new / c[:, None]
        if not all_valid[t]:
            valid = mask[:, t]
            new = torch.where(valid[:, None], new, a)
            c = torch.where(valid, c, torch.ones_like(c))
        alpha[:, t], scale[:, t] = new, c
        a = new
    return alpha, scale


def _unsafe(chain: _Chain, scale: Tensor) -> Tensor:
    """(B,) bool: trajectories whose scaled recursion may have lost states to underflow.

    A step normaliser c_t below tiny^0.9 (~1e-277) means the mass now sits on states whose filtered
    probability was once near float underflow, so their rounding may matter; c_t = 0 may be an
    impossible sequence or total underflow. So are trajectories whose initial or transition
    potentials lost entries to underflow (:func:`_lost_potentials`).
    """
    tiny = torch.finfo(scale.dtype).tiny ** 0.9
    return ((~(scale >= tiny) | ~torch.isfinite(scale)).any(-1)
            | _lost_potentials(chain.init, chain.log_init, chain.trans, chain.log_trans))


def _lost_potentials(init: Tensor, log_init: Tensor, trans: Tensor | RowSparse,
                     log_trans: Tensor | RowSparse) -> Tensor:
    """(B,) bool: trajectories with a finite initial (B, S) or transition ((S, S), (B, S, S)
    or RowSparse) log potential more than ~708 nats (float64; ~87 in float32) below its
    maximum, so that its exponential is subnormal or zero: the scaled recursion would drop a
    move that later steps can make decisive (all other paths shrinking as fast)."""
    def lost(x, log_x):
        return (x < torch.finfo(x.dtype).tiny) & torch.isfinite(log_x)

    if isinstance(trans, RowSparse):
        trans, log_trans = trans.values, log_trans.values
    bad = lost(trans, log_trans)
    bad = bad.flatten(1).any(-1) if trans.dim() == 3 else bad.any()
    return lost(init, log_init).any(-1) | bad


def _log_likelihood(chain: _Chain, scale: Tensor) -> Tensor:
    logs = torch.where(chain.mask, scale.double().log() + chain.emis_shift.double(), 0.0)
    return (logs.sum(-1) + chain.init_shift.double()
            + chain.trans_shift.double() * (chain.lengths - 1).double())


def _backward(chain: _Chain, scale: Tensor) -> Tensor:
    """Scaled backward messages beta (B, T, S): beta_t = p(y_>t | s_t) / prod_{u>t} c_u.

    beta_t = P @ (e_{t+1} * beta_{t+1}) / c_{t+1}; beta_t = 1 for t >= length - 1.
    """
    B, T, S = chain.shape
    emis, mask = chain.emis, chain.mask
    all_valid = mask.all(0).tolist()
    beta = torch.empty_like(emis)
    b = torch.ones(B, S, dtype=emis.dtype, device=emis.device)
    beta[:, T - 1] = b
    for t in range(T - 2, -1, -1):
        new = _pull(emis[:, t + 1] * b / scale[:, t + 1, None], chain.trans)
        if not all_valid[t + 1]:
            new = torch.where(mask[:, t + 1, None], new, torch.ones_like(new))
        beta[:, t] = new
        b = new
    return beta


def _smoothed(chain: _Chain, alpha: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
    """gamma = alpha beta (B, T, S), and the weights w_t = e_t beta_t / c_t (B, T - 1, S) of
    steps t >= 1 in the pairwise marginals (zero past the length), so that
    p(s_t = i, s_t+1 = j | y) = alpha_t[i] P[i, j] w_t+1[j]."""
    if _compiled(chain):
        gamma, w = kernels.backward(chain.trans, chain.emis, scale, alpha, chain.lengths)
    else:
        beta = _backward(chain, scale)
        gamma = alpha * beta * chain.mask[..., None]
        w = chain.emis * beta / scale[..., None] * chain.mask[..., None]
    return gamma, w[:, 1:]


def _in_range(w: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """(B,) bool: trajectories whose pairwise weights keep the counts finite.

    w_t+1[j] is about 1 / (c_t c_t+1) where P[i, j] is tiny, so it can overflow although every
    pair marginal alpha_t[i] P[i, j] w_t+1[j] is at most 1; the counts sum B T S products of
    alpha <= 1, P <= 1 and w, so w <= finfo.max / (B T S) keeps them finite. Trajectories
    beyond (or with non-finite w) are redone in log space.
    """
    if w.shape[1] == 0:
        return torch.ones(w.shape[0], dtype=torch.bool, device=w.device)
    B, T, S = shape
    return w.flatten(1).amax(-1) <= torch.finfo(w.dtype).max / (B * T * S)


def _fast_posterior(chain: _Chain, alpha: Tensor, scale: Tensor
                    ) -> tuple[Posterior | None, Tensor]:
    """The scaled posterior of the trajectories whose weights are in range (None if none is),
    and the (B,) mask of those trajectories."""
    gamma, w = _smoothed(chain, alpha, scale)
    ok = _in_range(w, chain.shape)
    if not ok.all():
        chain, alpha, scale, gamma, w = _rows(chain, ok), alpha[ok], scale[ok], gamma[ok], w[ok]
    return (_scaled_posterior(chain, alpha, scale, gamma, w) if len(alpha) else None), ok


def _scaled_posterior(chain: _Chain, alpha: Tensor, scale: Tensor, gamma: Tensor,
                      w: Tensor) -> Posterior:
    """The Posterior from the scaled messages (:func:`_smoothed`'s gamma and w)."""
    a = alpha[:, :-1]
    S = chain.shape[2]
    if chain.sparse:
        pairs = chain.trans.pairs(a.reshape(-1, S), w.reshape(-1, S))
        counts = chain.trans.with_values(pairs * chain.trans.values)
    elif chain.batched_trans:
        counts = (torch.einsum("bts,btr->bsr", a, w) * chain.trans).sum(0)
    else:
        counts = (a.reshape(-1, S).T @ w.reshape(-1, S)) * chain.trans
    return Posterior(log_likelihood=_log_likelihood(chain, scale), state_marginals=gamma,
                     transition_counts=counts, initial_counts=gamma[:, 0].sum(0))


# ---------------------------------------------------------------- log-space fallback
def _log_matvec(x: Tensor, log_trans: Tensor | RowSparse) -> Tensor:
    """log(exp(x) @ exp(log_trans)) for (B, S) rows and (S, S), (B, S, S) or sparse matrices."""
    if isinstance(log_trans, RowSparse):
        return log_trans.log_left(x)
    return torch.logsumexp(x.unsqueeze(-1) + log_trans, dim=-2)


def _log_pull(x: Tensor, log_trans: Tensor | RowSparse) -> Tensor:
    """log(exp(log_trans) @ exp(x)) per trajectory for (B, S) columns."""
    if isinstance(log_trans, RowSparse):
        return log_trans.log_right(x)
    return _log_matvec(x, log_trans.transpose(-1, -2))


def _log_forward(chain: _Chain, strict: bool = True) -> Tensor:
    """log p(s_t, y_<=t) (B, T, S), frozen past the length, by log-sum-exp recursions.

    Exact for any dynamic range (O(B T S^2) work). If ``strict``, raises ImpossibleData naming
    the trajectory and the first step with zero probability.
    """
    B, T, S = chain.shape
    log_alpha = torch.empty_like(chain.log_obs)
    la = chain.log_init + chain.log_obs[:, 0]
    log_alpha[:, 0] = la
    for t in range(1, T):
        new = _log_matvec(la, chain.log_trans) + chain.log_obs[:, t]
        la = torch.where(chain.mask[:, t, None], new, la)
        log_alpha[:, t] = la
    dead = torch.isneginf(torch.logsumexp(log_alpha, -1)) & chain.mask
    if strict and dead.any():
        b, t = (int(i) for i in dead.nonzero()[0])
        raise ImpossibleData(
            f"impossible observation sequence: trajectory {int(chain.ids[b])} has zero "
            f"probability at time step {t} (0-based): no state that the initial distribution "
            f"and transitions allow is compatible with the observations up to that step; check "
            f"the observation model, the transitions (or policy) and the initial distribution"
        )
    return log_alpha


def _last(x: Tensor, lengths: Tensor) -> Tensor:
    """x[b, lengths[b] - 1] for (B, T, ...) x."""
    return x[torch.arange(len(lengths), device=x.device), lengths - 1]


def _log_posterior(chain: _Chain) -> Posterior:
    """The same posterior summaries as the scaled engine, computed in log space.

    Each step's marginals (pairwise marginals) are a softmax over that step's states (state
    pairs) rather than ``exp(la + lb - log p(y))``: the same in exact arithmetic, and still
    distributions when the log potentials exceed the dtype's resolution of O(1) differences
    (``|x| eps > 1``: 1e300 in float64, 1e8 in float32), where neither that difference nor a
    log-sum-exp normaliser is exact. They are then the marginals of potentials perturbed by the
    rounding of their sums (about ``eps |x| T`` nats): paths closer than that count as ties.
    """
    B, T, S = chain.shape
    log_alpha = _log_forward(chain)
    ll = torch.logsumexp(_last(log_alpha, chain.lengths), -1)
    log_beta = torch.zeros_like(log_alpha)
    sparse = chain.sparse
    width = chain.log_trans.index.shape[1] if sparse else S
    counts = torch.zeros(S, width, dtype=log_alpha.dtype, device=log_alpha.device)
    zero = torch.zeros((), dtype=log_alpha.dtype, device=log_alpha.device)
    lb = log_beta[:, T - 1]
    for t in range(T - 2, -1, -1):
        valid = chain.mask[:, t + 1]
        ahead = chain.log_obs[:, t + 1] + lb  # log p(y_{t+1}, y_>t+1 | s_{t+1})
        if sparse:
            pair = chain.log_trans.values + ahead[:, chain.log_trans.index]  # (B, S, K)
        else:
            pair = chain.log_trans + ahead[:, None, :]
        pair = torch.softmax((log_alpha[:, t, :, None] + pair).flatten(1), -1).view_as(pair)
        # torch.where, not a product: padded steps may hold NaN (all -inf pairs)
        counts += torch.where(valid[:, None, None], pair, zero).sum(0)
        lb = torch.where(valid[:, None], _log_pull(ahead, chain.log_trans), lb)
        log_beta[:, t] = lb
    gamma = torch.where(chain.mask[..., None], torch.softmax(log_alpha + log_beta, -1), zero)
    if sparse:
        counts = chain.log_trans.with_values(counts)
    return Posterior(log_likelihood=ll.double(), state_marginals=gamma,
                     transition_counts=counts, initial_counts=gamma[:, 0].sum(0))


# ---------------------------------------------------------------- public functions
def forward_backward(log_init, log_trans, log_obs, lengths=None) -> Posterior:
    """Exact smoothing on a batch of chains.

    Args:
        log_init: (S,) or (B, S) log initial potentials.
        log_trans: (S, S) or (B, S, S) log transition potentials, ``[i, j]`` for ``i -> j``.
        log_obs: (B, T, S) log evidence per step and state.
        lengths: (B,) valid lengths, default all ``T``.

    Returns:
        :class:`Posterior` with ``log_likelihood`` (B,), ``state_marginals`` (B, T, S),
        ``transition_counts`` (S, S) = ``P * sum_{b,t} alpha_t^T (e_{t+1} beta_{t+1} / c_{t+1})``
        and ``initial_counts`` (S,). Trajectories whose dynamic range within one step exceeds
        float range (potentials more than ~650 nats apart) are redone in log space. A
        :class:`pgm.SparseEvidence` ``log_obs`` is expanded to the dense array (as in
        :func:`viterbi` and :func:`sample_paths`).
    """
    return _posterior(_prepare(log_init, log_trans, log_obs, lengths))


def _posterior(chain: _Chain) -> Posterior:
    """forward_backward on prepared potentials."""
    alpha, scale = _forward(chain)
    unsafe = _unsafe(chain, scale)
    fast = None
    if not unsafe.all():
        safe = ~unsafe
        fast, ok = _fast_posterior(*((chain, alpha, scale) if not unsafe.any() else
                                     (_rows(chain, safe), alpha[safe], scale[safe])))
        unsafe[safe] = ~ok
    if not unsafe.any():
        return fast
    slow = _log_posterior(_rows(chain, unsafe))
    safe = ~unsafe
    ll = torch.empty(len(unsafe), dtype=torch.float64, device=alpha.device)
    gamma = torch.empty_like(alpha)
    ll[unsafe], gamma[unsafe] = slow.log_likelihood, slow.state_marginals
    counts, initial = slow.transition_counts, slow.initial_counts
    if fast is not None:
        ll[safe], gamma[safe] = fast.log_likelihood, fast.state_marginals
        initial = initial + fast.initial_counts
        counts = _add_counts(counts, fast.transition_counts)
    return Posterior(log_likelihood=ll, state_marginals=gamma, transition_counts=counts,
                     initial_counts=initial)


def log_likelihood(log_init, log_trans, log_obs, lengths=None, *,
                   impossible: str = "raise") -> Tensor:
    """log p(y_b) (B,) by the scaled forward pass alone (arguments as in forward_backward).

    ``impossible="raise"`` raises ImpossibleData for a zero-probability trajectory;
    ``impossible="-inf"`` returns -inf for it instead (for scoring many candidate models).
    ``log_obs`` may be a :class:`pgm.SparseEvidence` (O(K) work per step and kept state).
    """
    if impossible not in ("raise", "-inf"):
        raise ModelError(f"impossible must be 'raise' or '-inf', got {impossible!r}")
    if isinstance(log_obs, SparseEvidence):
        return _sparse_statistics(log_init, log_trans, log_obs, lengths, False,
                                  impossible == "raise").log_likelihood
    return _chain_log_likelihood(_prepare(log_init, log_trans, log_obs, lengths),
                                 impossible == "raise")


def _chain_log_likelihood(chain: _Chain, strict: bool) -> Tensor:
    """log_likelihood on prepared potentials."""
    _, scale = _forward(chain, store=False)
    ll = _log_likelihood(chain, scale)
    unsafe = _unsafe(chain, scale)
    if unsafe.any():
        sub = _rows(chain, unsafe)
        log_alpha = _log_forward(sub, strict=strict)
        ll[unsafe] = torch.logsumexp(_last(log_alpha, sub.lengths), -1).double()
    return ll


@dataclass(frozen=True)
class Counts:
    """The EM statistics of a batch of chains (a :class:`Posterior` without the marginals).

    Attributes:
        log_likelihood: (B,) log p(y_b), float64.
        transition_counts: (S, S), or a :class:`RowSparse` on the pattern of a sparse
            ``log_trans``: sum over b and t of p(s_t = i, s_{t+1} = j | y_b).
        initial_counts: (S,) sum over b of p(s_1 = s | y_b).
    """

    log_likelihood: Tensor
    transition_counts: Tensor | RowSparse
    initial_counts: Tensor


def expected_counts(log_init, log_trans, log_obs, lengths=None) -> Counts:
    """The expected transition and initial counts and log p(y_b), without the (B, T, S)
    marginals (arguments as in :func:`forward_backward`).

    With a :class:`pgm.SparseEvidence` ``log_obs`` the recursions keep only the states each
    observation allows: O(K K_P) per step for row-sparse transitions (K states per symbol,
    K_P successors per state), O(K S) for dense ones, and O(total slots) memory, so a
    10000-state grid costs what a 5-state chain does. Otherwise this is forward_backward.
    """
    if isinstance(log_obs, SparseEvidence):
        return _sparse_statistics(log_init, log_trans, log_obs, lengths, True, True)
    return _dense_statistics(_prepare(log_init, log_trans, log_obs, lengths), True, True)


def _dense_statistics(chain: _Chain, counts: bool, strict: bool) -> Counts:
    """log p(y_b) and, if ``counts``, the counts (else None) on prepared potentials."""
    if not counts:
        return Counts(_chain_log_likelihood(chain, strict), None, None)
    post = _posterior(chain)
    return Counts(post.log_likelihood, post.transition_counts, post.initial_counts)


def _add_counts(a: Tensor | RowSparse, b: Tensor | RowSparse) -> Tensor | RowSparse:
    """The sum of two transition-count tables (dense, or RowSparse on one pattern)."""
    return a.with_values(a.values + b.values) if isinstance(a, RowSparse) else a + b


def _sparse_statistics(log_init, log_trans, evidence: SparseEvidence, lengths, counts: bool,
                       strict: bool) -> Counts:
    """log p(y_b) and, if ``counts``, the counts (else None) on sparse evidence by the compiled
    pass; trajectories whose step normalisers underflow are redone on their dense evidence."""
    if not (COMPILED and kernels.usable(evidence.values)):
        return _dense_statistics(_prepare(log_init, log_trans, evidence.dense(), lengths),
                                 counts, strict)
    B, T, S = evidence.shape
    dtype = evidence.values.dtype
    log_init, log_trans, init, init_shift, trans, trans_shift = _potentials(
        log_init, log_trans, B, T, S, dtype)
    lengths = _lengths(lengths, B, T, torch.device("cpu"))
    ev_shift = evidence.values.amax(-1)
    ev_shift = torch.where(torch.isfinite(ev_shift), ev_shift, torch.zeros_like(ev_shift))
    ev_values = torch.exp(evidence.values - ev_shift[:, None])
    tiny = torch.finfo(dtype).tiny ** 0.9  # as in _unsafe
    valid = (torch.arange(T) < lengths[:, None]) & (evidence.symbols >= 0)
    symbols = evidence.symbols.clamp(min=0)
    log_scale, unsafe, n, n0 = kernels.evidence_pass(
        init, trans, evidence.index, ev_values, evidence.symbols, lengths, tiny, counts,
        _lost_potentials(init, log_init, trans, log_trans))  # as in _unsafe
    shifts = torch.where(valid, ev_shift[symbols], 0.0).double().sum(-1)
    ll = (log_scale + shifts + init_shift.double()
          + trans_shift.double() * (lengths - 1).double())
    sparse = isinstance(trans, RowSparse)
    if counts and sparse:
        n = trans.with_values(n)
    if unsafe.any():
        rows = unsafe.nonzero()[:, 0]
        batched = not sparse and trans.dim() == 3
        sub = _prepare(log_init[rows], log_trans[rows] if batched else log_trans,
                       evidence.rows(rows).dense(), lengths[rows])
        slow = _dense_statistics(replace(sub, ids=rows), counts, strict)
        ll[rows] = slow.log_likelihood
        if counts:
            n, n0 = _add_counts(n, slow.transition_counts), n0 + slow.initial_counts
    return Counts(ll, n, n0)


def _filtered_log(chain: _Chain) -> Tensor:
    """log alpha (B, T, S) up to a per-step constant: scaled where safe, log space elsewhere."""
    alpha, scale = _forward(chain)
    log_alpha = alpha.log()
    unsafe = _unsafe(chain, scale)
    if unsafe.any():
        log_alpha[unsafe] = _log_forward(_rows(chain, unsafe))
    return log_alpha


def viterbi(log_init, log_trans, log_obs, lengths=None) -> tuple[Tensor, Tensor]:
    """Most probable state paths by max-product in log space.

    Returns:
        paths: (B, T) int64 argmax_s p(s, y), -1 past each trajectory's length (ties go to the
            lowest state index);
        log_joint: (B,) float64 max_s log p(s, y).
    """
    chain = _prepare(log_init, log_trans, log_obs, lengths)
    B, T, S = chain.shape
    mask = chain.mask
    all_valid = mask.all(0).tolist()
    identity = torch.arange(S, device=mask.device).expand(B, S)
    back = torch.empty(B, T, S, dtype=torch.long, device=mask.device)
    delta = chain.log_init + chain.log_obs[:, 0]
    for t in range(1, T):
        if chain.sparse:
            best, arg = chain.log_trans.max_left(delta)
        else:
            best, arg = (delta.unsqueeze(-1) + chain.log_trans).max(dim=-2)
        new = best + chain.log_obs[:, t]
        if not all_valid[t]:
            valid = mask[:, t, None]
            new = torch.where(valid, new, delta)
            arg = torch.where(valid, arg, identity)
        back[:, t] = arg
        delta = new
    log_joint, state = delta.max(-1)
    impossible = torch.isneginf(log_joint)
    if impossible.any():
        _log_forward(_rows(chain, impossible))  # raises with the first impossible step
    paths = torch.empty(B, T, dtype=torch.long, device=mask.device)
    for t in range(T - 1, -1, -1):
        paths[:, t] = state
        if t > 0:
            state = back[:, t].gather(1, state[:, None]).squeeze(1)
    paths = torch.where(mask, paths, torch.full_like(paths, -1))
    return paths, log_joint.double()


def sample_paths(log_init, log_trans, log_obs, lengths=None, *, num_samples: int = 1,
                 generator: torch.Generator | None = None) -> Tensor:
    """Exact posterior samples of the state paths by forward filtering, backward sampling.

    s_L ~ alpha_L, then s_t ~ alpha_t(i) P[i, s_{t+1}] for t = L-1, ..., 1 (in log space).

    ``num_samples`` is a positive int (not a bool); ``generator`` a :class:`torch.Generator`
    or None (torch's global generator).

    Returns:
        (num_samples, B, T) int64 paths, -1 past each trajectory's length.
    """
    num_samples = integer(num_samples, "num_samples", low=1,
                          hint="It is the number of paths drawn per trajectory.")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ModelError(f"generator must be a torch.Generator or None, got "
                         f"{type(generator).__name__}; e.g. torch.Generator().manual_seed(0)")
    chain = _prepare(log_init, log_trans, log_obs, lengths)
    log_alpha = _filtered_log(chain)
    B, T, S = chain.shape
    if chain.sparse:
        log_trans_t = chain.log_trans.transpose(fill=float("-inf"))
    else:
        log_trans_t = chain.log_trans.transpose(-1, -2)
    batch = torch.arange(B, device=log_alpha.device).expand(num_samples, B)
    paths = torch.full((num_samples, B, T), -1, dtype=torch.long, device=log_alpha.device)
    state = paths[:, :, 0]
    for t in range(T - 1, -1, -1):
        weights = log_alpha[:, t].expand(num_samples, B, S)
        is_last = (chain.lengths - 1 == t).expand(num_samples, B)
        inside = (t < chain.lengths - 1).expand(num_samples, B)
        if inside.any():
            nxt = state.clamp(min=0)
            if chain.sparse:  # column nxt of log P, scattered into (n, B, S)
                back = torch.full_like(weights, float("-inf")).scatter_reduce(
                    -1, log_trans_t.index[nxt], log_trans_t.values[nxt], reduce="amax")
            elif log_trans_t.dim() == 2:
                back = log_trans_t[nxt]
            else:
                back = log_trans_t[batch, nxt]
            weights = torch.where(inside[..., None], weights + back, weights)
        weights = (weights - weights.amax(-1, keepdim=True)).exp()
        draw = categorical(weights, generator)
        state = torch.where(is_last | inside, draw, state)
        paths[:, :, t] = torch.where(is_last | inside, state, -1)
    return paths

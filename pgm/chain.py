"""Exact inference on a discrete Markov chain with per-step evidence (an HMM's marginal chain).

Everything here is a pure function of potentials, batched over ``B`` trajectories padded to a
common length ``T``:

* ``log_init``  (S,) or (B, S): log p(s_1 = s), or any log potential on the first state;
* ``log_trans`` (S, S) or (B, S, S): log p(s_{t+1} = j | s_t = i) at ``[..., i, j]``; or a
  :class:`pgm.RowSparse` (S, S) of log potentials (-inf in empty slots) costing O(S K) a step;
  or a :class:`pgm.TimeVarying` (T', S, S) / (B, T', S, S), one matrix per move (any
  :mod:`pgm.operators` kind);
* ``log_obs``   (B, T, S): log p(y_t | s_t = s) (0 for a missing observation);
* ``lengths``   (B,) int: the number of valid steps of each trajectory (default ``T``);
* ``backend``   ``"auto"`` (numba's compiled loops where they apply, else torch), ``"numba"``,
  ``"torch"`` or ``"scan"`` (:mod:`pgm.backends`).

Log potentials are real and finite or -inf (zero probability); a complex, NaN or +inf entry is
a :class:`pgm.ModelError`, and so is a finite one with ``|x| > finfo(dtype).max / (8 T)``
(~2e307 / T in float64): a path's log potential sums 2T entries and must not overflow.

Conventions: no transition before the first observation (``s_1 ~ init``), no end-state
potential, entries past a trajectory's length are ignored. The recursions run in probability
space with one scale factor per step (``c_t = p(y_t | y_<t)``), after subtracting the per-step
maximum of ``log_obs`` and the maxima of ``log_init``/``log_trans``, so they neither underflow
nor overflow at any ``T``; ``log p(y) = sum_t log c_t + shifts``, summed once in float64.
No autograd graph is built (cost: two matrix-vector products per step and O(B T S) memory).
Trajectories the scaled recursions may get wrong (:func:`pgm.potentials.unsafe`) are redone
in log space (:mod:`pgm.logspace`). :func:`expected_counts` returns the EM statistics alone
and takes :class:`pgm.SparseEvidence`.

An impossible sequence (zero likelihood) raises :class:`pgm.ModelError` naming the trajectory
and the first time step at which no state is possible.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from . import backends
from .errors import ModelError
from .evidence import SparseEvidence
from .logspace import log_forward, log_posterior
from .paths import sample_paths, viterbi
from .potentials import (
    Chain,
    last,
    lengths_of,
    lost_potentials,
    prepare,
    prepare_potentials,
    scaled_log_likelihood,
    unsafe,
)
from .summaries import Counts, Posterior, add_counts

__all__ = ["Counts", "Posterior", "expected_counts", "forward_backward", "log_likelihood",
           "viterbi", "sample_paths"]


def _in_range(wmax: Tensor, shape: tuple[int, int, int]) -> Tensor:
    """(B,) bool: trajectories whose pairwise weights keep the counts finite, from their largest
    weight ``wmax`` (B,).

    w_t+1[j] is about 1 / (c_t c_t+1) where P[i, j] is tiny, so it can overflow although every
    pair marginal alpha_t[i] P[i, j] w_t+1[j] is at most 1; the counts sum B T S products of
    alpha <= 1, P <= 1 and w, so w <= finfo.max / (B T S) keeps them finite. Trajectories
    beyond (or with non-finite w) are redone in log space.
    """
    B, T, S = shape
    return wmax <= torch.finfo(wmax.dtype).max / (B * T * S)


def _largest(w: Tensor) -> Tensor:
    """(B,) the largest pairwise weight of each trajectory of (B, T - 1, S) w (0 if T = 1)."""
    return w.flatten(1).amax(-1) if w.shape[1] else w.new_zeros(w.shape[0])


def _fast_statistics(chain: Chain, alpha: Tensor, scale: Tensor, backend, marginals: bool
                     ) -> tuple[Posterior | None, Tensor]:
    """The scaled statistics of the trajectories whose weights are in range (None if none is),
    and the (B,) mask of those trajectories; ``state_marginals`` is None unless ``marginals``.
    A backend's one-pass ``statistics`` is used where it has one (it may overwrite alpha),
    else ``smooth``."""
    one_pass = getattr(backend, "statistics", None)
    stats = one_pass(chain, alpha, scale, marginals) if one_pass is not None else None
    if stats is None:
        gamma, w = backend.smooth(chain, alpha, scale)
        wmax = _largest(w)
    else:
        gamma, counts, initial, wmax = stats
    ok = _in_range(wmax, chain.shape)
    if not ok.all():
        if not ok.any():
            return None, ok
        chain, alpha, scale = chain.rows(ok), alpha[ok], scale[ok]
        if stats is None:
            gamma, w = gamma[ok], w[ok]
        else:  # (alpha may have been overwritten: rerun the forward pass)
            alpha, scale = backend.forward(chain)
            gamma, counts, initial, _ = one_pass(chain, alpha, scale, marginals)
    if stats is None:
        counts, initial = chain.trans.counts(alpha[:, :-1], w), gamma[:, 0].sum(0)
    return Posterior(log_likelihood=scaled_log_likelihood(chain, scale),
                     state_marginals=gamma if marginals else None,
                     transition_counts=counts, initial_counts=initial), ok


def forward_backward(log_init, log_trans, log_obs, lengths=None, *,
                     backend: str = "auto") -> Posterior:
    """Exact smoothing on a batch of chains.

    Args:
        log_init: (S,) or (B, S) log initial potentials.
        log_trans: (S, S) or (B, S, S) log transition potentials, ``[i, j]`` for ``i -> j``
            (or a RowSparse / TimeVarying operator).
        log_obs: (B, T, S) log evidence per step and state.
        lengths: (B,) valid lengths, default all ``T``.
        backend: ``"auto"``, ``"numba"``, ``"torch"`` or ``"scan"`` (module docstring).

    Returns:
        :class:`Posterior` with ``log_likelihood`` (B,), ``state_marginals`` (B, T, S),
        ``transition_counts`` (S, S) = ``P * sum_{b,t} alpha_t^T (e_{t+1} beta_{t+1} / c_{t+1})``
        and ``initial_counts`` (S,). Trajectories whose dynamic range within one step exceeds
        float range (potentials more than ~650 nats apart) are redone in log space. A
        :class:`pgm.SparseEvidence` ``log_obs`` is expanded to the dense array (as in
        :func:`viterbi` and :func:`sample_paths`).
    """
    chain = prepare(log_init, log_trans, log_obs, lengths)
    return _posterior(chain, backends.resolve(backend, chain.trans, chain.emis))


def _posterior(chain: Chain, backend, marginals: bool = True) -> Posterior:
    """forward_backward on prepared potentials (``state_marginals`` None unless ``marginals``)."""
    alpha, scale = backend.forward(chain)
    bad = unsafe(chain, scale)
    fast = None
    if not bad.all():
        safe = ~bad
        fast, ok = _fast_statistics(*((chain, alpha, scale) if not bad.any() else
                                      (chain.rows(safe), alpha[safe], scale[safe])), backend,
                                    marginals)
        bad[safe] = ~ok
    if not bad.any():
        return fast
    slow = log_posterior(chain.rows(bad))
    safe = ~bad
    ll = torch.empty(len(bad), dtype=torch.float64, device=alpha.device)
    gamma = torch.empty_like(alpha) if marginals else None
    ll[bad] = slow.log_likelihood
    counts, initial = slow.transition_counts, slow.initial_counts
    if marginals:
        gamma[bad] = slow.state_marginals
    if fast is not None:
        ll[safe] = fast.log_likelihood
        if marginals:
            gamma[safe] = fast.state_marginals
        initial = initial + fast.initial_counts
        counts = add_counts(counts, fast.transition_counts)
    return Posterior(log_likelihood=ll, state_marginals=gamma, transition_counts=counts,
                     initial_counts=initial)


def log_likelihood(log_init, log_trans, log_obs, lengths=None, *, impossible: str = "raise",
                   backend: str = "auto") -> Tensor:
    """log p(y_b) (B,) by the scaled forward pass alone (arguments as in forward_backward).

    ``impossible="raise"`` raises ImpossibleData for a zero-probability trajectory;
    ``impossible="-inf"`` returns -inf for it instead (for scoring many candidate models).
    ``log_obs`` may be a :class:`pgm.SparseEvidence` (O(K) work per step and kept state).
    """
    if impossible not in ("raise", "-inf"):
        raise ModelError(f"impossible must be 'raise' or '-inf', got {impossible!r}")
    if isinstance(log_obs, SparseEvidence):
        return _sparse_statistics(log_init, log_trans, log_obs, lengths, False,
                                  impossible == "raise", backend).log_likelihood
    chain = prepare(log_init, log_trans, log_obs, lengths)
    return _chain_log_likelihood(chain, impossible == "raise",
                                 backends.resolve(backend, chain.trans, chain.emis))


def _chain_log_likelihood(chain: Chain, strict: bool, backend) -> Tensor:
    """log_likelihood on prepared potentials."""
    _, scale = backend.forward(chain, store=False)
    ll = scaled_log_likelihood(chain, scale)
    bad = unsafe(chain, scale)
    if bad.any():
        sub = chain.rows(bad)
        log_alpha = log_forward(sub, strict=strict)
        ll[bad] = torch.logsumexp(last(log_alpha, sub.lengths), -1).double()
    return ll


def expected_counts(log_init, log_trans, log_obs, lengths=None, *,
                    backend: str = "auto") -> Counts:
    """The expected transition and initial counts and log p(y_b), without the (B, T, S)
    marginals (arguments as in :func:`forward_backward`).

    With a :class:`pgm.SparseEvidence` ``log_obs`` and a backend with a sparse-evidence pass
    (numba's) the recursions keep only the states each observation allows: O(K K_P) per step
    for row-sparse transitions (K states per symbol, K_P successors per state), O(K S) for
    dense ones, and O(total slots) memory, so a 10000-state grid costs what a 5-state chain
    does. On dense evidence the numba backend's backward pass
    (:func:`pgm.kernels.backward_counts`) needs alpha and the exponentiated evidence and no
    other (B, T, S) array; other backends run forward_backward's recursions.
    """
    if isinstance(log_obs, SparseEvidence):
        return _sparse_statistics(log_init, log_trans, log_obs, lengths, True, True, backend)
    chain = prepare(log_init, log_trans, log_obs, lengths)
    return _dense_statistics(chain, True, True, backends.resolve(backend, chain.trans, chain.emis))


def _dense_statistics(chain: Chain, counts: bool, strict: bool, backend) -> Counts:
    """log p(y_b) and, if ``counts``, the counts (else None) on prepared potentials."""
    if not counts:
        return Counts(_chain_log_likelihood(chain, strict, backend), None, None)
    post = _posterior(chain, backend, marginals=False)
    return Counts(post.log_likelihood, post.transition_counts, post.initial_counts)


def _sparse_statistics(log_init, log_trans, evidence: SparseEvidence, lengths, counts: bool,
                       strict: bool, name: str) -> Counts:
    """log p(y_b) and, if ``counts``, the counts (else None) on sparse evidence by the
    backend's sparse-evidence pass; trajectories whose step normalisers underflow are redone on
    their dense evidence (and everything is, for a backend without such a pass)."""
    B, T, S = evidence.shape
    dtype = evidence.values.dtype
    log_init, log_trans, init, init_shift, trans = prepare_potentials(
        log_init, log_trans, B, T, S, dtype)
    lengths = lengths_of(lengths, B, T, evidence.values.device)
    backend = backends.resolve(name, trans, evidence.values)
    evidence_pass = backend.evidence(evidence.values)
    if evidence_pass is None:
        dense = prepare(log_init, log_trans, evidence.dense(), lengths)
        return _dense_statistics(dense, counts, strict, backend)
    ev_shift = evidence.values.amax(-1)
    ev_shift = torch.where(torch.isfinite(ev_shift), ev_shift, torch.zeros_like(ev_shift))
    ev_values = torch.exp(evidence.values - ev_shift[:, None])
    tiny = torch.finfo(dtype).tiny ** 0.9  # as in unsafe()
    valid = (torch.arange(T) < lengths[:, None]) & (evidence.symbols >= 0)
    symbols = evidence.symbols.clamp(min=0)
    log_scale, bad, n, n0 = evidence_pass(
        init, trans, evidence.index, ev_values, evidence.symbols, lengths, tiny, counts,
        lost_potentials(init, log_init, trans, log_trans))  # as in unsafe()
    shifts = torch.where(valid, ev_shift[symbols], 0.0).double().sum(-1)
    ll = log_scale + shifts + init_shift.double() + trans.shift_total(lengths)
    if counts:
        n = trans.as_counts(n)
    if bad.any():
        rows = bad.nonzero()[:, 0]
        sub = prepare(log_init[rows], log_trans.rows(rows), evidence.rows(rows).dense(),
                      lengths[rows])
        slow = _dense_statistics(replace(sub, ids=rows), counts, strict, backend)
        ll[rows] = slow.log_likelihood
        if counts:
            n, n0 = add_counts(n, slow.transition_counts), n0 + slow.initial_counts
    return Counts(ll, n, n0)

"""Most probable paths (:func:`viterbi`) and exact posterior path samples (:func:`sample_paths`),
written once against the transition operator (:mod:`pgm.operators`)."""

from __future__ import annotations

import torch
from torch import Tensor

from . import backends
from .checks import integer
from .draws import categorical
from .errors import ModelError
from .logspace import log_forward
from .potentials import Chain, prepare, shift_total, unsafe

__all__ = ["MAX_SAMPLED_ENTRIES", "sample_paths", "viterbi"]

#: sample_paths refuses to hold more than this many path entries (num_samples x B x T; 2 GiB).
MAX_SAMPLED_ENTRIES = 2**28


def viterbi(log_init, log_trans, log_obs, lengths=None, *,
            backend: str = "auto") -> tuple[Tensor, Tensor]:
    """Most probable state paths by max-product in log space (arguments as in
    :func:`pgm.forward_backward`; the max-product loop is torch's whatever the ``backend``,
    which is checked and used for nothing else).

    Returns:
        paths: (B, T) int64 argmax_s p(s, y), -1 past each trajectory's length (ties go to the
            lowest state index);
        log_joint: (B,) float64 max_s log p(s, y).
    """
    chain = prepare(log_init, log_trans, log_obs, lengths)
    backends.resolve(backend, chain.trans, chain.emis)
    B, T, S = chain.shape
    mask = chain.mask
    all_valid = mask.all(0).tolist()
    identity = torch.arange(S, device=mask.device).expand(B, S)
    back = torch.empty(B, T, S, dtype=torch.long, device=mask.device)
    # scores accumulate in float64, less the shifts of prepare (added back at the end, as the
    # log-likelihood adds them): huge potentials that cancel along a path keep small terms
    shift, moves = chain.emis_shift.double(), chain.trans.step_shift(T).double()
    delta = chain.log_init.double() - chain.init_shift.double()[:, None] \
        + (chain.log_obs[:, 0].double() - shift[:, :1])
    for t in range(1, T):
        best, arg = chain.log_trans.max_left(delta, t - 1)
        new = best - moves[:, t - 1, None] + (chain.log_obs[:, t].double() - shift[:, t, None])
        if not all_valid[t]:
            valid = mask[:, t, None]
            new = torch.where(valid, new, delta)
            arg = torch.where(valid, arg, identity)
        back[:, t] = arg
        delta = new
    log_joint, state = delta.max(-1)
    log_joint = log_joint + shift_total(chain)
    impossible = torch.isneginf(log_joint)
    if impossible.any():
        log_forward(chain.rows(impossible))  # raises with the first impossible step
    paths = torch.empty(B, T, dtype=torch.long, device=mask.device)
    for t in range(T - 1, -1, -1):
        paths[:, t] = state
        if t > 0:
            state = back[:, t].gather(1, state[:, None]).squeeze(1)
    paths = torch.where(mask, paths, torch.full_like(paths, -1))
    return paths, log_joint.double()


def filtered_log(chain: Chain, backend) -> Tensor:
    """log alpha (B, T, S) up to a per-step constant: scaled where safe, log space elsewhere."""
    alpha, scale = backend.forward(chain)
    log_alpha = alpha.log()
    bad = unsafe(chain, scale)
    if bad.any():
        log_alpha[bad] = log_forward(chain.rows(bad))
    return log_alpha


def sample_paths(log_init, log_trans, log_obs, lengths=None, *, num_samples: int = 1,
                 generator: torch.Generator | None = None, backend: str = "auto") -> Tensor:
    """Exact posterior samples of the state paths by forward filtering, backward sampling.

    s_L ~ alpha_L, then s_t ~ alpha_t(i) P_t[i, s_{t+1}] for t = L-1, ..., 1 (in log space).

    ``num_samples`` is a positive int (not a bool); ``generator`` a :class:`torch.Generator`
    or None (torch's global generator); ``backend`` runs the filtering pass.

    Returns:
        (num_samples, B, T) int64 paths, -1 past each trajectory's length.
    """
    num_samples = integer(num_samples, "num_samples", low=1,
                          hint="It is the number of paths drawn per trajectory.")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ModelError(f"generator must be a torch.Generator or None, got "
                         f"{type(generator).__name__}; e.g. torch.Generator().manual_seed(0)")
    chain = prepare(log_init, log_trans, log_obs, lengths)
    B, T, S = chain.shape
    if num_samples * B * T > MAX_SAMPLED_ENTRIES:
        raise ModelError(f"num_samples = {num_samples} paths of {B} x {T} steps would hold "
                         f"{num_samples * B * T:.3g} int64 entries (limit "
                         f"{MAX_SAMPLED_ENTRIES:.3g}, {MAX_SAMPLED_ENTRIES * 8 / 2**30:.0f} GiB); "
                         f"draw them in batches")
    log_alpha = filtered_log(chain, backends.resolve(backend, chain.trans, chain.emis))
    paths = torch.full((num_samples, B, T), -1, dtype=torch.long, device=log_alpha.device)
    state = paths[:, :, 0]
    for t in range(T - 1, -1, -1):
        weights = log_alpha[:, t].expand(num_samples, B, S)
        is_last = (chain.lengths - 1 == t).expand(num_samples, B)
        inside = (t < chain.lengths - 1).expand(num_samples, B)
        if inside.any():
            back = chain.log_trans.log_column(state.clamp(min=0), t)
            weights = torch.where(inside[..., None], weights + back, weights)
        weights = (weights - weights.amax(-1, keepdim=True)).exp()
        draw = categorical(weights, generator)
        state = torch.where(is_last | inside, draw, state)
        paths[:, :, t] = torch.where(is_last | inside, state, -1)
    return paths

"""The log-space recursions: exact for any dynamic range (O(B T S^2) work, or O(B T S K) on
row-sparse transitions), used for the trajectories the scaled backends cannot serve
(:func:`pgm.potentials.unsafe`). Written once against the transition operator."""

from __future__ import annotations

import torch
from torch import Tensor

from .errors import ImpossibleData
from .potentials import Chain, last
from .summaries import Posterior

__all__ = ["log_forward", "log_posterior"]


def log_forward(chain: Chain, strict: bool = True) -> Tensor:
    """log p(s_t, y_<=t) (B, T, S), frozen past the length, by log-sum-exp recursions.

    If ``strict``, raises ImpossibleData naming the trajectory and the first step with zero
    probability.
    """
    B, T, S = chain.shape
    log_alpha = torch.empty_like(chain.log_obs)
    la = chain.log_init + chain.log_obs[:, 0]
    log_alpha[:, 0] = la
    for t in range(1, T):
        new = chain.log_trans.log_left(la, t - 1) + chain.log_obs[:, t]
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


def log_posterior(chain: Chain) -> Posterior:
    """The posterior summaries of the scaled engine , in log space.

    Each step's marginals (pairwise marginals) are a softmax over that step's states (state
    pairs) rather than ``exp(la + lb - log p(y))``: the same in exact arithmetic, and still
    distributions when the log potentials exceed the dtype's resolution of O(1) differences
    (``|x| eps > 1``: 1e300 in float64, 1e8 in float32), where neither that difference nor a
    log-sum-exp normaliser is exact. They are then the marginals of potentials perturbed by the
    rounding of their sums (about ``eps |x| T`` nats): paths closer than that count as ties.
    """
    B, T, S = chain.shape
    log_alpha = log_forward(chain)
    ll = torch.logsumexp(last(log_alpha, chain.lengths), -1)
    log_beta = torch.zeros_like(log_alpha)
    zero = torch.zeros((), dtype=log_alpha.dtype, device=log_alpha.device)
    per_step = []
    lb = log_beta[:, T - 1]
    for t in range(T - 2, -1, -1):
        valid = chain.mask[:, t + 1]
        ahead = chain.log_obs[:, t + 1] + lb  # log p(y_{t+1}, y_>t+1 | s_{t+1})
        pair = chain.log_trans.log_pairs(ahead, t)  # (B, S, W)
        pair = torch.softmax((log_alpha[:, t, :, None] + pair).flatten(1), -1).view_as(pair)
        # torch.where, not a product: padded steps may hold NaN (all -inf pairs)
        per_step.append(torch.where(valid[:, None, None], pair, zero).sum(0))
        lb = torch.where(valid[:, None], chain.log_trans.log_right(ahead, t), lb)
        log_beta[:, t] = lb
    gamma = torch.where(chain.mask[..., None], torch.softmax(log_alpha + log_beta, -1), zero)
    width = chain.log_trans.width
    if not per_step:
        per_step = [torch.zeros(S, width, dtype=log_alpha.dtype, device=log_alpha.device)]
    return Posterior(log_likelihood=ll.double(), state_marginals=gamma,
                     transition_counts=chain.log_trans.collect(per_step, width),
                     initial_counts=gamma[:, 0].sum(0))

"""Importance sampling from the Gibbs sampler's marginals, and the VB lower bound.

Deterministic tables: a short collapsed Gibbs run gives the Rao-Blackwellised marginals
``m[i, a] ~ p(pi_i = a | y)``; the proposal ``q(pi) = prod_i ((1 - lam) m[i, pi_i] + lam / A)``
(defensive mixture, ``lam = 0.1``) is independent of the weights' draws, so
``log p(y) ~ log mean_n p(y | pi_n) p(pi_n) / q(pi_n)`` is unbiased on the probability scale;
standard error by the delta method and the ESS of the weights in the diagnostics.

Dirichlet tables: the proposal is a product of Dirichlets matched to the blocked sampler's
posterior mean ``mu_s`` with half the effective concentration (heavier tails than the
posterior), ``q_s = Dirichlet(c_s mu_s / 2)``, ``c_s = mean_a mu(1 - mu) / var - 1``.

``elbo``: :func:`inference.vb`'s evidence lower bound, reported as a bound.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..vb import vb
from . import gibbs
from .chib import blocked_counts
from .result import log_mean_exp

__all__ = ["deterministic", "dirichlet", "elbo"]


def deterministic(model, demos, prior, seed, *, n_chains: int = 4, n_sweeps: int = 200,
                  warmup: int = 30, n_draws: int = 4000, defensive: float = 0.1):
    """(log evidence, diagnostics, stderr) by importance sampling (module docstring)."""
    target = gibbs.sampling_prior(prior)
    shape, A = tuple(model.policy_shape), model.n_actions
    size = math.prod(shape)
    streams = gibbs.streams(seed, n_chains + 1)
    chains = streams[:n_chains]
    starts = gibbs.starts(model, demos, prior, [r for _, r in chains])
    draws = gibbs.run_chains(model, demos, target, starts, torch.arange(size), chains,
                             warmup + n_sweeps)[0][:, warmup:]
    flat = draws.reshape(-1, size)
    m = torch.nn.functional.one_hot(flat, A).double().mean(0)  # (size, A)
    q = (1 - defensive) * m + defensive / A
    rng = streams[-1][1]
    u = torch.from_numpy(rng.random((n_draws, size, 1)))
    x = (q.cumsum(-1)[None] < u).sum(-1).clamp(max=A - 1)  # (n_draws, size)
    log_q = q.log().gather(-1, x.T).sum(0)
    log_w = gibbs.joint(model, demos, prior, x.reshape(n_draws, *shape)) - log_q
    value, se, ess = log_mean_exp(log_w.numpy())
    return value, {"ess": ess, "n_draws": n_draws, "defensive": defensive}, se


def dirichlet(model, demos, prior, seed, *, n_chains: int = 4, n_sweeps: int = 500,
              warmup: int = 100, n_draws: int = 4000):
    """(log evidence, diagnostics, stderr) by importance sampling from matched Dirichlets."""
    S, A = model.n_states, model.n_actions
    alpha = prior.concentration(S, A)
    counts = blocked_counts(model, demos, alpha, seed, n_chains, n_sweeps, warmup)
    post = alpha.numpy() + counts.reshape(-1, S, A)
    means = post / post.sum(-1, keepdims=True)  # E[pi | paths] per draw
    mu = means.mean(0)
    # Var[pi | y] = E[Var[pi | n]] + Var[E[pi | n]]: Dirichlet variances plus the spread
    inner = (means * (1 - means) / (post.sum(-1, keepdims=True) + 1)).mean(0)
    var = inner + means.var(0)
    conc = np.clip((mu * (1 - mu) / np.maximum(var, 1e-300) - 1).mean(-1), 1e-3, 1e8)
    q = torch.from_numpy(np.maximum(conc[:, None] * mu / 2, 1e-3))  # (S, A)
    rng = gibbs.streams(seed, n_chains + 1)[-1][1]
    g = np.maximum(rng.standard_gamma(np.broadcast_to(q.numpy(), (n_draws, S, A))), 1e-300)
    x = torch.from_numpy(g / g.sum(-1, keepdims=True))
    ll = torch.cat([model.score(demos, x[i:i + 1024]).sum(-1) for i in range(0, n_draws, 1024)])
    log_w = ll + prior.log_prob_many(x, A) - _log_q(x, q)
    value, se, ess = log_mean_exp(log_w.numpy())
    return value, {"ess": ess, "n_draws": n_draws}, se


def _log_q(x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """(N,) log of the product-Dirichlet proposal ``q`` (S, A) at (N, S, A) tables."""
    return (torch.lgamma(q.sum(-1)) - torch.lgamma(q).sum(-1)).sum() + \
        torch.xlogy(q - 1, x).sum((-1, -2))


def elbo(model, demos, prior, seed, **options):
    """(ELBO, diagnostics with ``bound=True``, 0): a lower bound, not an estimate."""
    result = vb(model, demos, prior, **options)
    return result.elbo, {"bound": True, "converged": result.converged,
                         "n_iter": result.n_iter}, 0.0

"""Chib–Jeliazkov evidence from Gibbs output: ``log p(y) = log p(y | pi*) + log p(pi*) -
log p(pi* | y)`` at a high-posterior table ``pi*``.

Deterministic tables (Chib 1995, reduced runs): ``p(pi* | y) = prod_i p(pi*_i | pi*_<i, y)``,
each factor the average over a collapsed Gibbs run on entries ``i, i+1, ...`` (those before
fixed at ``pi*``) of the full conditional ``p(pi_i = pi*_i | pi*_<i, pi_>i, y)``; its standard
error by batch means over chains, the stages independent (errors add in quadrature).

Dirichlet tables (Rao-Blackwellised ordinate over sampled paths, blocked Gibbs of
:mod:`inference.samplers`): ``p(pi* | y) ~ mean_g prod_s Dirichlet(pi*_s | alpha_s + n_s^(g))``
with ``n^(g)`` the action counts of the g-th path draw and ``pi*`` the posterior mean.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from models.priors import Dirichlet

from ..samplers.chains import Blocked, _dirichlet
from . import gibbs
from .result import batch_means_log

__all__ = ["deterministic", "dirichlet", "log_dirichlet_density"]


def star_shape(model) -> tuple[int, ...]:
    return tuple(model.policy_shape)


def _best(model, demos, prior, draws: torch.Tensor):
    unique = torch.unique(draws.reshape(len(draws), -1), dim=0).reshape(-1, *draws.shape[1:])
    scores = gibbs.joint(model, demos, prior, unique)
    k = int(scores.argmax())
    return unique[k], float(scores[k])


def deterministic(model, demos, prior, seed, *, n_chains: int = 4, n_sweeps: int = 300,
                  warmup: int = 30, n_pilot: int = 100, n_batches: int = 10):
    """(log evidence, diagnostics, stderr) by Chib's reduced runs (module docstring)."""
    target = gibbs.sampling_prior(prior)
    size = math.prod(model.policy_shape)
    streams = gibbs.streams(seed, n_chains)
    full = torch.arange(size)
    starts = gibbs.starts(model, demos, prior, [r for _, r in streams])
    pilot = gibbs.run_chains(model, demos, target, starts, full, streams, n_pilot)[0]
    star, log_joint = _best(model, demos, prior, pilot.reshape(-1, *star_shape(model)))
    flat = star.reshape(-1)
    log_ordinate, var, stages = 0.0, 0.0, []
    for i in range(size):
        order = torch.arange(i, size)
        last = i == size - 1  # the last conditional is exact: one update suffices
        chains = streams[:1] if last else streams
        _, conds = gibbs.run_chains(model, demos, target, [star] * len(chains), order, chains,
                                    1 if last else warmup + n_sweeps, i)
        values = conds[:, 0 if last else warmup:, int(flat[i])].exp().numpy()
        log_m, se = batch_means_log(values, n_batches)
        log_ordinate, var = log_ordinate + log_m, var + se**2
        stages.append(log_m)
    value = log_joint - log_ordinate
    return value, {"log_joint_at_star": log_joint, "log_ordinate": log_ordinate,
                   "star": star.tolist(), "n_chains": n_chains, "n_sweeps": n_sweeps,
                   "stage_log_ordinates": stages}, math.sqrt(var)


def log_dirichlet_density(x: torch.Tensor, conc: torch.Tensor) -> torch.Tensor:
    """(N,) ``sum_s log Dirichlet(x_s | conc[n, s])`` of an (S, A) table x, (N, S, A) conc."""
    return (torch.lgamma(conc.sum(-1)) - torch.lgamma(conc).sum(-1)
            + torch.xlogy(conc - 1, x.expand_as(conc)).sum(-1)).sum(-1)


def blocked_counts(model, demos, alpha: torch.Tensor, seed: int, n_chains: int, n_sweeps: int,
                   warmup: int) -> np.ndarray:
    """(C, N, S, A) sampled action counts of blocked Gibbs chains (after ``warmup``)."""
    out = []
    for gen, rng in gibbs.streams(seed, n_chains):
        start = _dirichlet(rng, alpha.numpy())
        chain = Blocked(model, demos, alpha, torch.from_numpy(start), gen, rng)
        counts = []
        for sweep in range(warmup + n_sweeps):
            _, n, _, _ = chain.paths.draw(chain.table)
            chain.table = _dirichlet(rng, alpha.numpy() + n)
            if sweep >= warmup:
                counts.append(n)
        out.append(np.stack(counts))
    return np.stack(out)


def dirichlet(model, demos, prior: Dirichlet, seed, *, n_chains: int = 4, n_sweeps: int = 1000,
              warmup: int = 100, n_batches: int = 10):
    """(log evidence, diagnostics, stderr) by Chib with the Rao-Blackwellised ordinate."""
    alpha = prior.concentration(model.n_states, model.n_actions)
    counts = torch.from_numpy(blocked_counts(model, demos, alpha, seed, n_chains, n_sweeps,
                                             warmup))
    post = alpha + counts  # (C, N, S, A)
    star = (post / post.sum(-1, keepdim=True)).mean((0, 1))
    C, N = post.shape[:2]
    log_d = log_dirichlet_density(star, post.reshape(C * N, *star.shape)).reshape(C, N)
    top = float(log_d.max())
    log_m, se = batch_means_log(np.exp((log_d - top).numpy()), n_batches)
    ll = float(model.log_likelihood(demos, star).sum())
    value = ll + prior.log_prob(star, model.n_actions) - (top + log_m)
    return value, {"log_likelihood_at_star": ll, "star": star.tolist(),
                   "n_chains": n_chains, "n_sweeps": n_sweeps}, se

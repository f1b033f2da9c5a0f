"""Annealed importance sampling (Neal 2001) with the exact likelihood.

Particles start from a base ``q0`` and move through ``f_b(pi) = q0(pi) exp(b * g(pi))``,
``0 = b_0 < ... < b_T = 1`` (``b_t = (t / T)^4``: most temperatures where the likelihood first
bites), with ``q0 exp(g) = p(pi) p(y | pi)``; each particle's log weight gathers
``(b_t - b_{t-1}) g(pi)`` before the moves at ``b_t``, and
``log p(y) ~ log mean_p exp(log w_p)`` (standard error by the delta method, ESS of the
weights in the diagnostics).

* Deterministic tables (``n_moves`` updates per temperature, default one per entry): ``q0``
  is the prior itself where it can be sampled exactly
  (factorised, Boltzmann/goal, each policy of a (K, S) table under one), so ``g`` is the
  log-likelihood; otherwise the uniform table with ``g = log p(pi) + log p(y | pi) + size log
  A``. Moves: random-scan Gibbs updates, each particle redrawing
  one entry of its own choosing (one batched ``score`` of particles x A candidates per move).
* Dirichlet tables: ``q0 = Dirichlet(alpha)``, ``g`` the log-likelihood; moves: per state a
  Metropolis-Hastings step proposing ``pi'_s ~ Dirichlet(kappa pi_s + 1)`` (Hastings-corrected).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from models.priors import Boltzmann, Factorised

from .chib import log_dirichlet_density
from .gibbs import streams
from .priors import _inner, log_prior_many
from .result import log_mean_exp

__all__ = ["deterministic", "dirichlet", "schedule"]


def schedule(n: int) -> np.ndarray:
    """(n + 1,) temperatures ``(t / n)^4``."""
    return (np.arange(n + 1) / n) ** 4


def _prior_sampler(prior):
    """A function rng, N, S, A -> (N, *shape) exact prior draws, or None."""
    inner, K = _inner(prior)
    if isinstance(inner, Factorised):
        def one(rng, n, S, A):
            p = inner.log_table(S, A).exp().numpy()
            u = rng.random((n, S, 1))
            return (p.cumsum(-1)[None] < u).sum(-1).clip(max=A - 1)
    elif isinstance(inner, Boltzmann):
        def one(rng, n, S, A):
            inner.log_prob_many(torch.zeros(1, S, dtype=torch.long), A)  # checks the sizes
            g = rng.choice(len(inner.log_weights), size=n, p=inner.log_weights.exp().numpy())
            p = inner.log_tables.exp().numpy()[g]  # (n, S, A)
            return (p.cumsum(-1) < rng.random((n, S, 1))).sum(-1).clip(max=A - 1)
    else:
        return None
    if K is None:
        return lambda rng, n, S, A: torch.from_numpy(one(rng, n, S, A))
    return lambda rng, n, S, A: torch.from_numpy(
        one(rng, n * K, S, A).reshape(n, K, S))


def _g(model, demos, prior, tables, exact_base: bool, size: int) -> torch.Tensor:
    out = []
    for i in range(0, len(tables), 1024):
        t = tables[i:i + 1024]
        ll = model.score(demos, t).sum(-1)
        out.append(ll if exact_base else
                   ll + log_prior_many(prior, t, model.n_actions) + size * math.log(
                       model.n_actions))
    return torch.cat(out)


def _gibbs_move(model, demos, prior, x, g, b, exact_base, rng, rows):
    """One random-scan Gibbs update at temperature ``b``: each particle redraws one entry of
    its own choosing from its tempered conditional (one batched ``score`` of P x A
    candidates). Returns the new particles and their ``g``."""
    P, shape, A = len(x), x.shape[1:], model.n_actions
    size = math.prod(shape)
    flat = x.reshape(P, size).clone()
    entry = torch.from_numpy(rng.integers(0, size, size=P))
    cand = flat.repeat_interleave(A, 0)
    cand[torch.arange(P * A), entry.repeat_interleave(A)] = torch.arange(A).repeat(P)
    c = cand.reshape(P * A, *shape)
    gc = _g(model, demos, prior, c, exact_base, size)
    bc = log_prior_many(prior, c, A) if exact_base else torch.zeros_like(gc)
    f = (bc + b * gc).reshape(P, A)
    ok = torch.isfinite(f).any(-1)
    f = torch.where(ok[:, None], f, torch.zeros_like(f))  # dead particles stay put
    cdf = (f - torch.logsumexp(f, -1, keepdim=True)).exp().cumsum(-1)
    u = torch.from_numpy(rng.random((P, 1))) * cdf[:, -1:]
    pick = torch.where(ok, (cdf < u).sum(-1).clamp(max=A - 1), flat[rows, entry])
    flat[rows, entry] = pick
    return flat.reshape(P, *shape), gc.reshape(P, A)[rows, pick]


def deterministic(model, demos, prior, seed, *, n_particles: int = 64,
                  n_temperatures: int = 200, n_moves: int | None = None):
    """(log evidence, diagnostics, stderr) by AIS over deterministic tables."""
    rng = streams(seed, 1)[0][1]
    shape, A, S = tuple(model.policy_shape), model.n_actions, model.n_states
    size, P = math.prod(shape), n_particles
    sampler = _prior_sampler(prior)
    exact_base = sampler is not None
    x = sampler(rng, P, S, A) if exact_base else \
        torch.from_numpy(rng.integers(0, A, size=(P, *shape)))
    g = _g(model, demos, prior, x, exact_base, size)
    temps = schedule(n_temperatures)
    log_w = torch.zeros(P, dtype=torch.float64)
    rows = torch.arange(P)
    n_moves = size if n_moves is None else int(n_moves)
    for b0, b1 in zip(temps[:-1], temps[1:], strict=True):
        log_w = log_w + (b1 - b0) * torch.where(torch.isfinite(g), g, -math.inf)
        for _ in range(n_moves):
            x, g = _gibbs_move(model, demos, prior, x, g, b1, exact_base, rng, rows)
    value, se, ess = log_mean_exp(log_w.numpy())
    return value, {"n_particles": P, "n_temperatures": n_temperatures, "n_moves": n_moves,
                   "ess": ess, "base": "prior" if exact_base else "uniform"}, se


def _dirichlet_rows(rng, conc: np.ndarray) -> torch.Tensor:
    """One Dirichlet draw per row of ``conc`` (..., A), floored at 1e-300 (no exact zeros)."""
    g = np.maximum(rng.standard_gamma(conc), 1e-300)
    return torch.from_numpy(g / g.sum(-1, keepdims=True))


def dirichlet(model, demos, prior, seed, *, n_particles: int = 64, n_temperatures: int = 200,
              kappa: float = 30.0):
    """(log evidence, diagnostics, stderr) by AIS over Dirichlet tables."""
    rng = streams(seed, 1)[0][1]
    S, A, P = model.n_states, model.n_actions, n_particles
    alpha = prior.concentration(S, A)
    x = _dirichlet_rows(rng, alpha.expand(P, S, A).numpy())
    ll = model.score(demos, x).sum(-1)
    log_w = torch.zeros(P, dtype=torch.float64)
    accepted = proposed = 0
    for b0, b1 in zip(schedule(n_temperatures)[:-1], schedule(n_temperatures)[1:], strict=True):
        log_w = log_w + (b1 - b0) * ll
        for s in range(S):
            fwd = kappa * x[:, s] + 1.0  # (P, A)
            new_row = _dirichlet_rows(rng, fwd.numpy())
            y = x.clone()
            y[:, s] = new_row
            ll_y = model.score(demos, y).sum(-1)
            rev = kappa * new_row + 1.0
            log_q_fwd = log_dirichlet_density(new_row[:, None], fwd[:, None])
            log_q_rev = log_dirichlet_density(x[:, s][:, None], rev[:, None])
            prior_ratio = torch.xlogy(alpha[s] - 1, new_row).sum(-1) - \
                torch.xlogy(alpha[s] - 1, x[:, s]).sum(-1)
            log_a = b1 * (ll_y - ll) + prior_ratio + log_q_rev - log_q_fwd
            take = torch.from_numpy(np.log(rng.random(P))) < torch.nan_to_num(log_a, nan=-1.0)
            x = torch.where(take[:, None, None], y, x)
            ll = torch.where(take, ll_y, ll)
            accepted, proposed = accepted + int(take.sum()), proposed + P
    value, se, ess = log_mean_exp(log_w.numpy())
    return value, {"n_particles": P, "n_temperatures": n_temperatures, "ess": ess,
                   "acceptance": accepted / max(1, proposed)}, se

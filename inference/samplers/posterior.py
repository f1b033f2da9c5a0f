"""``inference.sample_posterior``: MCMC over the policy table, chains, seeds and starts.

Methods (``method="auto"`` picks the first of each line). For deterministic tables the choice
is measured by ``python -m bench.samplers`` (3x3 grid, 4 x 10 steps, 4 chains x 2000 draws):
collapsed Gibbs reached max R-hat 1.000 / 1.001 and min ESS 4094 / 3325 (Uniform / Potts(1)),
data augmentation R-hat 1.28 and ESS 11 / 15 — a sampled path pins the policy that generated
it, so the augmented chain barely moves:

* deterministic tables, any prior: ``"collapsed"`` (:class:`.chains.Collapsed`, any model of
  the protocol), ``"augmented"`` (:class:`.chains.Augmented`);
* stochastic tables under ``Dirichlet``: ``"blocked"`` (:class:`.chains.Blocked`),
  ``"collapsed"`` (:class:`.chains.CollapsedDirichlet`);
* clustered controllers (:class:`models.priors.ClusteredControllers`): ``"clustered"``
  (:mod:`.clustered`).

Chain ``c`` draws from ``numpy.random.SeedSequence(seed).spawn(n_chains)[c]`` (a torch and a
numpy generator), so a seed reproduces every chain exactly. Deterministic chains start from a
uniformly random table under which the data are possible (else from ``inference.em``'s MAP),
Dirichlet chains from a prior draw: dispersed starts, so that R-hat can see non-mixing.
"""

from __future__ import annotations

import secrets
import time

import numpy as np
import torch
from tqdm import tqdm

from models.demonstrations import Demonstrations
from models.priors import Dirichlet, Prior, Uniform, for_table
from models.protocol import PolicyModel
from pgm.checks import integer
from pgm.errors import ModelError

from . import chains
from .samples import PosteriorSamples

__all__ = ["METHODS", "sample_posterior"]

METHODS = {"deterministic": ("collapsed", "augmented"), "dirichlet": ("blocked", "collapsed"),
           "clustered": ("clustered",)}
_CHAINS = {("deterministic", "collapsed"): chains.Collapsed,
           ("deterministic", "augmented"): chains.Augmented,
           ("dirichlet", "blocked"): chains.Blocked,
           ("dirichlet", "collapsed"): chains.CollapsedDirichlet}
#: Random starts tried per deterministic chain before it falls back to the EM fit.
_TRIES = 20


def _family(prior) -> str:
    if getattr(prior, "clustered", False):
        return "clustered"
    return "dirichlet" if isinstance(prior, Dirichlet) else "deterministic"


def _check(model, demos, prior, numbers, seed, method, family):
    if not isinstance(model, PolicyModel):
        raise ModelError(f"model must implement models.PolicyModel, got {type(model).__name__}")
    if not isinstance(demos, Demonstrations):
        raise ModelError(f"demos must be models.Demonstrations, got {type(demos).__name__}")
    model.check(demos)
    if not isinstance(prior, Prior):
        raise ModelError(f"prior must be a models.priors.Prior, got {type(prior).__name__}")
    if getattr(prior, "stochastic", False) and family == "deterministic":
        raise ModelError(f"sample_posterior samples Dirichlet, clustered-controller or "
                         f"deterministic-policy priors; got {prior!r}")
    for name, (value, low) in numbers.items():
        integer(value, name, low)
    if seed is not None:
        integer(seed, "seed", 0, 2**63 - 1, hint="Pass None or a non-negative int.")
    allowed = ("auto", *METHODS[family])
    if method not in allowed:
        raise ModelError(f"unknown method {method!r} for a {family} prior; choose one of "
                         f"{allowed}")
    if family != "deterministic" and len(model.policy_shape) != 1:
        raise ModelError(f"{family} priors are sampled for models of one policy table (S, A); "
                         f"{type(model).__name__} has tables of shape {model.policy_shape}")


def streams(seed: int, n_chains: int):
    """``n_chains`` (torch generator, numpy generator) pairs spawned from ``seed``."""
    out = []
    for child in np.random.SeedSequence(seed).spawn(n_chains):
        gen = torch.Generator().manual_seed(int(child.generate_state(1, np.uint64)[0] >> 1))
        out.append((gen, np.random.default_rng(child)))
    return out


def _possible(model, demos, prior, table) -> bool:
    return bool(torch.isfinite(model.score(demos, table[None])).all()) and \
        bool(torch.isfinite(prior.log_prob_many(table[None], model.n_actions)).all())


def _deterministic_start(model, demos, prior, rng, fallback):
    for _ in range(_TRIES):
        table = torch.from_numpy(rng.integers(0, model.n_actions, size=model.policy_shape))
        if _possible(model, demos, prior, table):
            return table
    return fallback()


def _dirichlet_start(model, demos, alpha, rng):
    for _ in range(_TRIES):
        table = torch.from_numpy(chains._dirichlet(rng, alpha.numpy()))
        if torch.isfinite(model.score(demos, table[None])).all():
            return table
    return torch.full(alpha.shape, 1.0 / alpha.shape[-1], dtype=torch.float64)


def _starts(model, demos, prior, family, init, streams):
    """The start of each chain (``init`` for all when given)."""
    if init is not None:
        table = torch.as_tensor(init)
        model.action_table(table)  # validated
        return [table.clone() for _ in streams]
    if family == "dirichlet":
        alpha = prior.concentration(model.n_states, model.n_actions)
        return [_dirichlet_start(model, demos, alpha, rng) for _, rng in streams]
    if family == "clustered":
        return [None for _ in streams]
    fit = []

    def fallback():
        if not fit:
            from ..em import em
            fit.append(em(model, demos, prior).policy)
        return fit[0]

    return [_deterministic_start(model, demos, prior, rng, fallback) for _, rng in streams]


def _chain(model, demos, prior, family, method, start, gen, rng):
    if family == "clustered":
        from .clustered import ClusteredChain
        return ClusteredChain(model, demos, prior, gen, rng)
    if family == "dirichlet":
        alpha = prior.concentration(model.n_states, model.n_actions)
        return _CHAINS[family, method](model, demos, alpha, start, gen, rng)
    return _CHAINS[family, method](model, demos, prior, start, gen, rng)


def _run(chain, n_samples, warmup, thin, bar):
    draws, lls, rb, labels, lps = [], [], None, [], []
    for sweep in range(warmup + n_samples * thin):
        draw, ll, probs = chain.step()
        bar.update()
        if sweep < warmup or (sweep - warmup) % thin:
            continue
        draws.append(draw)
        lls.append(ll)
        if hasattr(chain, "labels_drawn"):  # clustered: the draw's labels and log p(pi, z)
            labels.append(chain.labels_drawn.clone())
            lps.append(chain.log_prior)
        if probs is not None:
            rb = probs.clone() if rb is None else rb + probs
    # the conditionals of every kept sweep (thinned ones too would be as valid; kept ones suffice)
    return (torch.stack(draws), torch.tensor(lls, dtype=torch.float64),
            None if rb is None else rb / len(draws), torch.stack(labels) if labels else None,
            torch.tensor(lps, dtype=torch.float64))


def sample_posterior(model: PolicyModel, demos: Demonstrations, prior: Prior | None = None,
                     n_samples: int = 1000, n_chains: int = 4, seed: int | None = None, *,
                     method: str = "auto", warmup: int | None = None, thin: int = 1,
                     init=None, progress: bool = False) -> PosteriorSamples:
    """Draw ``n_samples`` posterior tables per chain from ``n_chains`` chains (module docstring).

    Args:
        model: a :class:`models.PolicyModel` (the augmentation samplers and stochastic tables
            need :class:`models.PolicyRecognition`).
        demos: the observations.
        prior: None (``Uniform``), any deterministic-policy prior (``Categorical``, ``Potts``,
            ``Regions``, ``GoalDirected``, ...), ``Dirichlet(alpha)`` or
            ``ClusteredControllers``.
        n_samples: kept draws per chain; n_chains: independent chains.
        seed: None (a fresh seed, recorded in the result) or an int in 0..2**63 - 1.
        method: ``"auto"`` or one of :data:`METHODS` of the prior's family.
        warmup: sweeps discarded per chain (default ``max(50, n_samples // 4)``); thin: sweeps
            per kept draw.
        init: a start table for every chain (default: dispersed random starts).
        progress: a progress bar over sweeps.

    Returns:
        :class:`PosteriorSamples`.
    """
    prior = prior if prior is not None else Uniform()
    family = _family(prior)
    warmup = max(50, n_samples // 4) if warmup is None else warmup
    numbers = {"n_samples": (n_samples, 1), "n_chains": (n_chains, 1), "warmup": (warmup, 0),
               "thin": (thin, 1)}
    _check(model, demos, prior, numbers, seed, method, family)
    method = METHODS[family][0] if method == "auto" else method
    table_prior = for_table(prior, model.policy_shape) if family == "deterministic" else prior
    seed = secrets.randbits(63) if seed is None else int(seed)
    t0 = time.perf_counter()
    streams_ = streams(seed, n_chains)
    starts = _starts(model, demos, table_prior, family, init, streams_)
    out, acceptance = [], []
    with tqdm(total=n_chains * (warmup + n_samples * thin), disable=not progress,
              desc=f"{method} Gibbs", unit="sweep", leave=False) as bar:
        for (gen, rng), start in zip(streams_, starts, strict=True):
            chain = _chain(model, demos, table_prior, family, method, start, gen, rng)
            out.append(_run(chain, n_samples, warmup, thin, bar))
            if hasattr(chain, "acceptance"):
                acceptance.append(chain.acceptance)
    policies = torch.stack([o[0] for o in out])
    log_prior = _log_prior(table_prior, policies, out, model.n_actions)
    rb = [o[2] for o in out]
    return PosteriorSamples(
        policies=policies, log_likelihood=torch.stack([o[1] for o in out]), log_prior=log_prior,
        method=method, conditionals=None if rb[0] is None else torch.stack(rb),
        labels=None if out[0][3] is None else torch.stack([o[3] for o in out]), seed=seed,
        warmup=warmup, thin=thin, acceptance=float(np.mean(acceptance)) if acceptance else None,
        seconds=time.perf_counter() - t0)


def _log_prior(prior, policies, out, n_actions) -> torch.Tensor:
    C, N = policies.shape[:2]
    if getattr(prior, "clustered", False):  # log p(pi, z) as each chain scored it
        return torch.stack([o[4] for o in out])
    return prior.log_prob_many(policies.reshape(C * N, *policies.shape[2:]),
                               n_actions).reshape(C, N)

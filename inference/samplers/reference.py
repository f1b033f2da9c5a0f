"""Pyro's own inference on the same model, as independent references for the samplers.

The program is ``pi ~ Dirichlet(alpha)`` (one row per state) followed by the model's
:meth:`~models.PolicyRecognition.pyro_model` with ``pi`` as its (differentiable) policy table;
states and actions are enumerated exactly by ``TraceEnum``.

* :func:`nuts`: Pyro's NUTS on ``pi`` (the discrete sites summed out), as
  :class:`PosteriorSamples` (method ``"nuts"``);
* :func:`svi`: SVI with ``TraceEnum_ELBO`` and a Dirichlet guide ``q(pi) = prod_s
  Dirichlet(phi_s)``: a bound at least as tight as mean-field VB's (the states are not
  factorised from ``pi``), returned as the guide's concentrations and a Monte Carlo ELBO.

Slow (TraceEnum costs ~1-2 ms per step of a ``pyro.markov`` loop): for tiny problems.
"""

from __future__ import annotations

import time

import pyro
import pyro.distributions as dist
import torch
from pyro.infer import MCMC, NUTS, SVI, TraceEnum_ELBO
from pyro.optim import Adam

from pgm.checks import integer

from .samples import PosteriorSamples

__all__ = ["nuts", "program", "svi"]


def program(model, demos, alpha: torch.Tensor):
    """The Pyro program ``pi ~ Dirichlet(alpha); model.pyro_model(demos, pi)``."""

    def fn():
        pi = pyro.sample("pi", dist.Dirichlet(alpha).to_event(1))
        model.pyro_model(demos, pi)

    return fn


def nuts(model, demos, prior, n_samples: int = 500, warmup: int = 300, n_chains: int = 1,
         seed: int = 0) -> PosteriorSamples:
    """NUTS draws of ``pi`` under ``prior`` (a Dirichlet), chains run one after another."""
    integer(n_samples, "n_samples", 1)
    alpha = prior.concentration(model.n_states, model.n_actions)
    t0 = time.perf_counter()
    draws = []
    for chain in range(n_chains):
        pyro.set_rng_seed(seed + chain)
        pyro.clear_param_store()
        kernel = NUTS(program(model, demos, alpha), max_plate_nesting=1)
        mcmc = MCMC(kernel, num_samples=n_samples, warmup_steps=warmup, disable_progbar=True)
        mcmc.run()
        draws.append(mcmc.get_samples()["pi"].double())
    policies = torch.stack(draws)
    flat = policies.reshape(-1, *policies.shape[2:])
    ll = model.score(demos, flat).sum(-1).reshape(n_chains, n_samples)
    lp = prior.log_prob_many(flat, model.n_actions).reshape(n_chains, n_samples)
    return PosteriorSamples(policies=policies, log_likelihood=ll, log_prior=lp, method="nuts",
                            seed=seed, warmup=warmup, seconds=time.perf_counter() - t0)


def svi(model, demos, prior, steps: int = 1500, lr: float = 0.05, seed: int = 0,
        elbo_particles: int = 200):
    """(phi (S, A) the fitted Dirichlet guide, a Monte Carlo ELBO from ``elbo_particles``
    draws) by SVI with ``TraceEnum_ELBO``."""
    alpha = prior.concentration(model.n_states, model.n_actions)
    fn = program(model, demos, alpha)

    def guide():
        phi = pyro.param("phi", alpha.clone() + 1.0, constraint=dist.constraints.positive)
        pyro.sample("pi", dist.Dirichlet(phi).to_event(1))

    pyro.set_rng_seed(seed)
    pyro.clear_param_store()
    engine = SVI(fn, guide, Adam({"lr": lr}), TraceEnum_ELBO(max_plate_nesting=1))
    for _ in range(steps):
        engine.step()
    phi = pyro.param("phi").detach().clone()
    loss = TraceEnum_ELBO(max_plate_nesting=1, num_particles=elbo_particles,
                          vectorize_particles=False)
    elbo = -loss.loss(fn, guide)
    return phi, float(elbo)

"""Cross-checks with Pyro on the same declared model (``PolicyRecognition.pyro_model``).

* the program is differentiable in a policy table (no detach): TraceEnum's gradient equals a
  finite difference of the fast engine's log-likelihood (fast);
* NUTS on ``pi ~ Dirichlet(alpha)`` agrees with the exact posterior mean (quadrature) and with
  the blocked Gibbs sampler; SVI with TraceEnum_ELBO and a Dirichlet guide gives an ELBO
  between mean-field VB's and the exact log evidence (slow: TraceEnum costs ~ms per step).
"""

from __future__ import annotations

import pytest
import torch
from bayes_problems import quadrature, two_action_chain

import inference
import pgm
from inference.samplers import reference
from models.priors import Dirichlet

pytestmark = pytest.mark.usefixtures("torch_single_thread")

ALPHA = torch.tensor([[1.5, 0.7], [2.0, 1.0]], dtype=torch.float64)


def problem():
    model = two_action_chain(2, seed=2)
    demos = model.simulate(torch.tensor([[0.7, 0.3], [0.4, 0.6]], dtype=torch.float64), 2, 4,
                           seed=2)
    return model, demos


def test_pyro_model_is_differentiable_in_the_policy():
    model, demos = problem()
    pi = torch.tensor([[0.6, 0.4], [0.3, 0.7]], dtype=torch.float64, requires_grad=True)
    ll = pgm.enum.log_likelihood(model.pyro_model, demos, pi, max_plate_nesting=1)
    (grad,) = torch.autograd.grad(ll, pi)
    eps = 1e-6
    # the gradient along a direction inside the simplex, against the engine's likelihood
    direction = torch.tensor([[1.0, -1.0], [-0.5, 0.5]], dtype=torch.float64)
    num = (float(model.log_likelihood(demos, pi.detach() + eps * direction).sum())
           - float(model.log_likelihood(demos, pi.detach() - eps * direction).sum())) / (2 * eps)
    assert abs(float((grad * direction).sum()) - num) < 1e-6
    assert abs(float(ll.detach()) - float(model.log_likelihood(demos, pi.detach()).sum())) < 1e-9


@pytest.mark.slow
def test_nuts_agrees_with_quadrature_and_gibbs():
    model, demos = problem()
    mean, _ = quadrature(model, demos, ALPHA, n=60)
    s = reference.nuts(model, demos, Dirichlet(ALPHA), n_samples=300, warmup=200, n_chains=2)
    tol = 4.5 * s.marginal_stderr() + 2e-3
    assert ((s.action_marginals - mean).abs() <= tol).all()
    gibbs = inference.sample_posterior(model, demos, Dirichlet(ALPHA), n_samples=3000, seed=0)
    both = (s.marginal_stderr() ** 2 + gibbs.marginal_stderr() ** 2).sqrt()
    assert ((s.action_marginals - gibbs.action_marginals).abs() <= 4.5 * both + 2e-3).all()


@pytest.mark.slow
def test_svi_elbo_lies_between_vb_and_the_evidence():
    model, demos = problem()
    _, log_ev = quadrature(model, demos, ALPHA, n=60)
    phi, elbo = reference.svi(model, demos, Dirichlet(ALPHA), steps=800)
    vb = inference.vb(model, demos, Dirichlet(ALPHA))
    assert vb.elbo - 0.02 <= elbo <= log_ev + 0.02  # Monte Carlo error of the ELBO ~ 0.005
    assert elbo > vb.elbo  # the states are not factorised from pi: a tighter bound
    mean, _ = quadrature(model, demos, ALPHA, n=60)
    assert torch.allclose(phi / phi.sum(-1, keepdim=True), mean, atol=0.06)

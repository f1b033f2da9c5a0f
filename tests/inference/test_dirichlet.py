"""Stochastic policies under Dirichlet priors: MAP-EM, variational Bayes, calibration.

* MAP-EM (``inference.em(prior=Dirichlet(alpha))``) equals a direct numerical optimiser of
  ``log p(y | pi) + log Dirichlet(pi)`` for scalar, (A,) and (S, A) concentrations;
* VB-EM's ELBO never decreases, stays below the exact log evidence (quadrature), and equals it
  where the actions are identified by the states (a closed form);
* simulation-based calibration: the rank of the true ``pi`` among posterior draws is uniform
  (a fast small run here; the thorough one is marked slow).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from bayes_problems import quadrature, two_action_chain
from scipy import optimize, stats
from scipy.special import gammaln

import inference
import models
from models.priors import Dirichlet
from pgm.errors import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")


def objective(model, demos, prior, theta: np.ndarray, S: int, A: int) -> float:
    table = torch.softmax(torch.from_numpy(theta.reshape(S, A)), -1)
    return float(model.log_likelihood(demos, table).sum()) + prior.log_prob(table, A)


@pytest.mark.parametrize("alpha", [2.0, [1.5, 3.0], [[2.0, 1.2], [1.0, 4.0], [3.0, 3.0]]])
def test_map_em_equals_a_direct_optimiser(alpha):
    model = two_action_chain(3, seed=1)
    demos = model.simulate(torch.tensor([[0.8, 0.2], [0.3, 0.7], [0.5, 0.5]],
                                        dtype=torch.float64), 4, 8, seed=0)
    prior = Dirichlet(alpha)
    fit = inference.em(model, demos, prior, max_iter=5000, tol=1e-13)
    assert fit.policy.shape == (3, 2) and fit.stochastic
    best = optimize.minimize(lambda t: -objective(model, demos, prior, t, 3, 2), np.zeros(6),
                             method="Nelder-Mead",
                             options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000})
    direct = torch.softmax(torch.from_numpy(best.x.reshape(3, 2)), -1)
    assert abs(fit.log_posterior - (-best.fun)) < 1e-6
    assert torch.allclose(fit.policy, direct, atol=2e-4)


def test_map_with_alpha_one_is_stochastic_maximum_likelihood():
    model = two_action_chain(2, seed=2)
    demos = model.simulate(torch.tensor([[0.7, 0.3], [0.4, 0.6]], dtype=torch.float64), 5, 8,
                           seed=1)
    fit = inference.em(model, demos, Dirichlet(1.0), max_iter=5000, tol=1e-13)
    best = optimize.minimize(lambda t: -objective(model, demos, Dirichlet(1.0), t, 2, 2),
                             np.zeros(4), method="Nelder-Mead",
                             options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000})
    assert abs(fit.log_likelihood - (-best.fun + Dirichlet(1.0).log_prob(fit.policy, 2))) < 1e-6


def test_dirichlet_concentration_shapes_and_errors():
    assert Dirichlet(2.0).concentration(3, 2).shape == (3, 2)
    assert torch.equal(Dirichlet([1.0, 2.0]).concentration(3, 2)[2], torch.tensor([1.0, 2.0],
                                                                                  dtype=torch.float64))
    with pytest.raises(ModelError, match="> 0"):
        Dirichlet([1.0, 0.0])
    with pytest.raises(ModelError, match="shape"):
        Dirichlet(torch.ones(2, 2, 2))
    with pytest.raises(ModelError, match="has shape"):
        Dirichlet(torch.ones(4, 2)).concentration(3, 2)


def test_vb_elbo_is_monotone_and_below_the_evidence():
    model = two_action_chain(2, seed=2)
    demos = model.simulate(torch.tensor([[0.7, 0.3], [0.4, 0.6]], dtype=torch.float64), 3, 6,
                           seed=2)
    alpha = torch.tensor([[1.5, 0.7], [2.0, 1.0]], dtype=torch.float64)
    fit = inference.vb(model, demos, Dirichlet(alpha))
    h = np.array(fit.history)
    assert (np.diff(h) >= -1e-9).all() and fit.converged
    mean, log_ev = quadrature(model, demos, alpha, n=60)
    assert fit.elbo <= log_ev + 1e-9
    assert fit.elbo > log_ev - 3.0  # mean field is loose on 18 noisy steps, not absurd
    # and overconfident (measured: 0.90 where the exact mean is 0.82), but on the right side
    assert ((fit.policy - 0.5) * (mean - 0.5) > 0).all()


def test_vb_is_exact_when_actions_are_identified():
    # action 0 stays, action 1 switches: the state path reveals every action, so the posterior
    # is Dirichlet(alpha + n) and the evidence has a closed form that VB attains
    T = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]], dtype=torch.float64)
    env = models.Environment(T)
    model = models.PolicyRecognition(env, models.ExactObservation(env))
    demos = model.simulate(torch.tensor([[0.7, 0.3], [0.2, 0.8]], dtype=torch.float64), 3, 9,
                           seed=0)
    alpha = torch.tensor([[1.5, 2.0], [0.7, 1.2]], dtype=torch.float64)
    fit = inference.vb(model, demos, Dirichlet(alpha))
    n = torch.zeros(2, 2, dtype=torch.float64)
    for s, a in zip(demos.states, demos.actions, strict=True):
        for t in range(len(s) - 1):
            n[s[t], a[t]] += 1
    a, b = alpha.numpy(), (alpha + n).numpy()
    exact = (gammaln(a.sum(-1)) - gammaln(b.sum(-1)) + (gammaln(b) - gammaln(a)).sum(-1)).sum()
    exact += len(demos) * np.log(0.5)  # uniform initial state
    assert abs(fit.elbo - exact) < 1e-9
    assert torch.allclose(fit.concentration, alpha + n, atol=1e-9)


def test_vb_saves_and_loads(tmp_path):
    model = two_action_chain(2)
    demos = model.simulate(torch.tensor([[0.7, 0.3], [0.4, 0.6]], dtype=torch.float64), 2, 5,
                           seed=0)
    fit = inference.vb(model, demos, Dirichlet(1.0))
    inference.save(tmp_path / "vb.json", fit, model, prior=Dirichlet(1.0))
    back = inference.load(tmp_path / "vb.json")
    assert back.kind == "vb" and back.elbo == fit.elbo
    assert torch.equal(back.concentration, fit.concentration)


def sbc_ranks(method: str, n_reps: int, n_draws: int, thin: int, seed: int = 0):
    """Rank of the true pi[s, 0] among ``n_draws`` posterior draws, per replication and state."""
    model = two_action_chain(2, seed=3)
    alpha = torch.tensor([[1.2, 2.0], [2.5, 1.0]], dtype=torch.float64)
    rng = np.random.default_rng(seed)
    ranks = []
    for rep in range(n_reps):
        truth = torch.from_numpy(np.stack([rng.dirichlet(a) for a in alpha.numpy()]))
        demos = model.simulate(truth, 2, 5, seed=int(rng.integers(2**31)))
        s = inference.sample_posterior(model, demos, Dirichlet(alpha), n_samples=n_draws,
                                       n_chains=1, seed=rep, method=method, warmup=20,
                                       thin=thin)
        ranks.append((s.draws[:, :, 0] < truth[:, 0]).sum(0).numpy())
    return np.array(ranks)  # (reps, S) in 0..n_draws


def uniform_p_value(ranks: np.ndarray, n_draws: int, bins: int) -> float:
    counts = np.histogram(ranks.reshape(-1), bins=bins, range=(0, n_draws + 1))[0]
    return float(stats.chisquare(counts).pvalue)


def test_simulation_based_calibration_fast():
    ranks = sbc_ranks("blocked", 80, 9, 3)
    assert uniform_p_value(ranks, 9, 5) > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("method", ["blocked", "collapsed"])
def test_simulation_based_calibration_thorough(method):
    ranks = sbc_ranks(method, 500, 19, 5, seed=1)
    assert uniform_p_value(ranks, 19, 10) > 1e-3
    for s in range(ranks.shape[1]):  # per state too
        assert uniform_p_value(ranks[:, s], 19, 5) > 1e-3

"""The evidence estimators against exact values on tiny problems.

Each estimate must lie within 3 of its standard errors + 0.1 nats of the exact evidence
(:func:`inference.log_evidence` with ``method="exact"``, itself checked against brute force
in ``test_evidence.py``), for several seeds; the ELBO must lie below it.
"""

from __future__ import annotations

import warnings

import pytest
import torch

import inference
import inference.evidence.api as evidence_api
import models
from models.priors import Dirichlet, GoalDirected, Potts, Regions, Uniform
from pgm import ModelError

try:
    from tests.inference.bayes_problems import two_action_chain
except ImportError:  # pragma: no cover
    from bayes_problems import two_action_chain

SLACK = 0.1


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Batched scoring of small tables runs ~10x faster on one torch thread when the cores are
    shared (measured 11 ms against 130 ms per 256 tables on a loaded 2-core machine)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def grid():
    env = models.GridWorld(2, 3, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    demos = model.simulate(torch.tensor([3, 3, 1, 3, 3, 0]), 2, 4, seed=5)
    return env, model, demos


@pytest.fixture(scope="module")
def chain():
    model = two_action_chain(3, seed=2)
    demos = model.simulate(torch.tensor([0, 1, 0]), 2, 4, seed=1)
    return model, demos


def _close(estimate, exact):
    assert estimate.stderr > 0
    gap = abs(estimate.log_evidence - exact)
    assert gap <= 3 * estimate.stderr + SLACK, (estimate, exact)


def _prior(env, name):
    return {"uniform": Uniform(), "potts": Potts(env.neighbors, 0.8),
            "goal": GoalDirected(env, [0, 5], beta=1.0),
            "regions": Regions(env.neighbors, 2, beta=0.7, epsilon=0.1)}[name]


FAST = {"chib": {"n_sweeps": 150, "n_pilot": 50}, "importance": {"n_sweeps": 100},
        "ais": {"n_particles": 32, "n_temperatures": 50}}


@pytest.mark.parametrize("method", ["chib", "importance"])
@pytest.mark.parametrize("name", ["uniform", "potts"])
@pytest.mark.parametrize("seed", [0, 1])
def test_deterministic_estimators_agree_with_exact(grid, name, method, seed):
    env, model, demos = grid
    prior = _prior(env, name)
    exact = inference.log_evidence(model, demos, prior, method="exact").log_evidence
    est = inference.log_evidence(model, demos, prior, method=method, seed=seed,
                                 **FAST[method])
    assert est.method == method and est.diagnostics["seed"] == seed
    _close(est, exact)


@pytest.mark.parametrize("seed", [0, 1])
def test_ais_from_the_prior_agrees_with_exact(grid, seed):
    """AIS with an exactly sampled base (the Uniform prior), short schedule."""
    _, model, demos = grid
    exact = inference.log_evidence(model, demos, method="exact").log_evidence
    est = inference.log_evidence(model, demos, method="ais", seed=seed, **FAST["ais"])
    assert est.diagnostics["base"] == "prior"
    _close(est, exact)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["chib", "importance", "ais"])
@pytest.mark.parametrize("name", ["potts", "goal", "regions"])
def test_deterministic_estimators_other_priors(grid, name, method):
    """Potts and Regions anneal from the uniform table (their priors are not sampled
    exactly), so AIS gets its default schedule here."""
    env, model, demos = grid
    prior = _prior(env, name)
    exact = inference.log_evidence(model, demos, prior, method="exact").log_evidence
    options = {} if method == "ais" else FAST[method]
    _close(inference.log_evidence(model, demos, prior, method=method, seed=3, **options), exact)


@pytest.mark.parametrize("method,options", [("chib", {"n_sweeps": 400}),
                                            ("importance", {"n_sweeps": 300}),
                                            ("ais", {"n_particles": 32,
                                                     "n_temperatures": 60})])
@pytest.mark.parametrize("seed", [0, 1])
def test_dirichlet_estimators_agree_with_exact(chain, method, options, seed):
    model, demos = chain
    prior = Dirichlet(torch.tensor([[1.5, 0.7], [2.0, 2.0], [1.0, 3.0]], dtype=torch.float64))
    exact = inference.log_evidence(model, demos, prior, method="exact").log_evidence
    _close(inference.log_evidence(model, demos, prior, method=method, seed=seed, **options),
           exact)


def test_elbo_is_a_labelled_lower_bound(chain):
    model, demos = chain
    prior = Dirichlet(1.0)
    exact = inference.log_evidence(model, demos, prior, method="exact").log_evidence
    elbo = inference.log_evidence(model, demos, prior, method="elbo")
    assert elbo.bound and elbo.stderr == 0.0 and "lower bound" in str(elbo)
    assert elbo.log_evidence <= exact + 1e-9


def test_seed_reproduces_an_estimate(grid):
    _, model, demos = grid
    a = inference.log_evidence(model, demos, method="importance", seed=7, n_sweeps=50)
    b = inference.log_evidence(model, demos, method="importance", seed=7, n_sweeps=50)
    assert a.log_evidence == b.log_evidence and a.stderr == b.stderr


def test_auto_beyond_the_budget_runs_chib_and_ais(grid):
    env, model, demos = grid
    exact = inference.log_evidence(model, demos, method="exact").log_evidence
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # they agree: no warning
        est = inference.log_evidence(model, demos, seed=0, max_policies=10, n_sweeps=150,
                                     n_pilot=50, n_particles=32, n_temperatures=40)
    assert est.method == "chib+ais"
    assert {"chib", "ais", "disagreement"} <= set(est.diagnostics)
    _close(est, exact)


def test_auto_warns_when_the_estimators_disagree(grid, monkeypatch):
    _, model, demos = grid
    monkeypatch.setattr(evidence_api, "AGREEMENT_NATS", -1e6)  # any gap is too large
    with pytest.warns(RuntimeWarning, match="disagree"):
        inference.log_evidence(model, demos, seed=0, max_policies=10, n_sweeps=30,
                               n_pilot=10, n_particles=8, n_temperatures=5)


def test_unknown_option_is_named(grid):
    _, model, demos = grid
    with pytest.raises(ModelError, match="n_particles"):
        inference.log_evidence(model, demos, method="chib", n_particles=3)


def test_potts_beta_zero_has_the_uniform_evidence(grid):
    env, model, demos = grid
    a = inference.log_evidence(model, demos, Uniform(), method="exact").log_evidence
    b = inference.log_evidence(model, demos, Potts(env.neighbors, 0.0), method="exact")
    assert b.log_evidence == pytest.approx(a, abs=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["chib", "importance"])
def test_estimators_on_a_mixture_of_two_policies(method):
    """(K, S) tables of a MixturePolicy go through the model's batched score (the generic
    sampler path), each policy under the prior."""
    env = models.GridWorld(1, 3, slip=0.1)
    model = models.MixturePolicy(env, models.NeighborNoise(env, 0.8), 2)
    demos = model.simulate(torch.tensor([[1, 1, 0], [0, 0, 0]]), 2, 3, seed=0)
    exact = inference.log_evidence(model, demos, method="exact").log_evidence
    _close(inference.log_evidence(model, demos, method=method, seed=0, n_sweeps=100), exact)

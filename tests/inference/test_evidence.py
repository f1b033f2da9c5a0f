"""``inference.log_evidence`` by enumeration, against independent brute force.

The reference sums ``p(pi) p(y | pi)`` with plain loops: every deterministic policy, every
hidden path of every trajectory (numpy products over the environment's (A, S, S) table and the
observation table), and each prior's density written out from its definition.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.special import gammaln, logsumexp

import inference
import models
from models.priors import Dirichlet, GoalDirected, Potts, Regions, Uniform
from pgm import ModelError

try:
    from tests.inference.bayes_problems import quadrature, two_action_chain
except ImportError:  # pragma: no cover
    from bayes_problems import quadrature, two_action_chain


@pytest.fixture(scope="module")
def problem():
    env = models.GridWorld(2, 3, slip=0.1)
    obs = models.NeighborNoise(env, 0.8)
    model = models.PolicyRecognition(env, obs)
    demos = model.simulate(torch.tensor([3, 3, 1, 3, 3, 0]), 2, 3, seed=4)
    return env, model, demos


def _likelihoods(model, demos, policies):
    """(N,) p(y | pi) by summing every hidden path of every trajectory."""
    T = model.env.transitions.numpy()
    O = model.observation.probs.numpy()
    init = model.initial.numpy()
    S = T.shape[1]
    out = np.ones(len(policies))
    for y in demos.observations:
        y = y.numpy()
        paths = np.array(list(itertools.product(range(S), repeat=len(y))))  # (P, L)
        emit = np.prod(O[paths, y[None]], axis=1) * init[paths[:, 0]]
        for n, pi in enumerate(policies):
            p = emit.copy()
            for t in range(len(y) - 1):
                p *= T[pi[paths[:, t]], paths[:, t], paths[:, t + 1]]
            out[n] *= p.sum()
    return out


def _potts_log_density(edges, weights, beta, policies):
    energy = np.array([beta * sum(w for (i, j), w in zip(edges, weights, strict=True)
                                  if pi[i] == pi[j]) for pi in policies])
    return energy - logsumexp(energy)


def _goal_log_density(prior, policies):
    tables = torch.log_softmax(prior.beta * prior.q_values, -1).numpy()  # (G, S, A)
    w = prior.log_weights.exp().numpy()
    S = tables.shape[1]
    return np.array([math.log(sum(w[g] * math.exp(sum(tables[g, s, pi[s]] for s in range(S)))
                                  for g in range(len(w)))) for pi in policies])


def _regions_log_density(edges, K, beta, eps, A, policies):
    """sum over labels z in K^S and region actions c in A^K of p(z) p(c) p(pi | z, c)."""
    S = policies.shape[1]
    labels = np.array(list(itertools.product(range(K), repeat=S)))  # (Z, S)
    energy = np.array([beta * sum(z[i] == z[j] for i, j in edges) for z in labels])
    p_z = np.exp(energy - logsumexp(energy))
    actions = np.array(list(itertools.product(range(A), repeat=K)))  # (C, K)
    region_action = actions[:, labels].transpose(1, 0, 2)  # (Z, C, S): c_{z_s}
    out = []
    for pi in policies:
        p = np.prod((1 - eps) * (region_action == pi) + eps / A, axis=-1)  # (Z, C)
        out.append(math.log((p_z[:, None] * p).sum() / A**K))
    return np.array(out)


def _reference(model, demos, log_prior):
    A, S = model.n_actions, model.n_states
    policies = np.array(list(itertools.product(range(A), repeat=S)))
    lik = _likelihoods(model, demos, policies)
    return float(logsumexp(np.log(lik) + log_prior(policies)))


@pytest.fixture(scope="module")
def priors(problem):
    env = problem[0]
    edges = env.neighbors.tolist()
    return {
        "uniform": (Uniform(), lambda P: np.full(len(P), -P.shape[1] * math.log(4))),
        "potts": (Potts(env.neighbors, 0.8),
                  lambda P: _potts_log_density(edges, [1.0] * len(edges), 0.8, P)),
        "goal": (GoalDirected(env, [0, 5], beta=1.5), None),
        "regions": (Regions(env.neighbors, 2, beta=0.7, epsilon=0.1),
                    lambda P: _regions_log_density(edges, 2, 0.7, 0.1, 4, P)),
    }


@pytest.mark.parametrize("name", ["uniform", "potts", "goal", "regions"])
def test_exact_evidence_equals_brute_force(problem, priors, name):
    _, model, demos = problem
    prior, density = priors[name]
    density = density or (lambda P: _goal_log_density(prior, P))
    ev = inference.log_evidence(model, demos, prior, method="exact")
    assert ev.method == "exact" and ev.stderr == 0.0 and not ev.normaliser_estimated
    assert ev.log_evidence == pytest.approx(_reference(model, demos, density), abs=1e-9)
    assert ev.diagnostics["n_policies"] == 4**6


def test_regions_evidence_uses_the_generative_prior_not_the_profile(problem, priors):
    """The profile (max over regions), normalised by enumeration, is another prior: its
    evidence differs from the generative one."""
    _, model, demos = problem
    prior = priors["regions"][0]
    generative = inference.log_evidence(model, demos, prior, method="exact").log_evidence
    profile = inference.brute_force(model, demos, prior).log_evidence
    assert abs(generative - profile) > 1e-3


def test_mixture_with_fixed_weights_is_exact_over_both_tables():
    """A MixturePolicy of K = 2 (tables (2, S)) enumerates A^(2 S) tables; with Uniform on
    each, the evidence is the mean over pairs of the per-pair likelihoods, checked by
    scoring each pair with the model itself."""
    env = models.GridWorld(1, 3, slip=0.1)
    model = models.MixturePolicy(env, models.NeighborNoise(env, 0.8), 2)
    demos = model.simulate(torch.tensor([[1, 1, 0], [0, 0, 0]]), 2, 3, seed=0)
    ev = inference.log_evidence(model, demos, method="exact")
    pairs = torch.tensor(list(itertools.product(range(4), repeat=6))).reshape(-1, 2, 3)
    lik = model.score(demos, pairs).sum(-1)
    assert ev.log_evidence == pytest.approx(float(torch.logsumexp(lik, 0)) - 6 * math.log(4),
                                            abs=1e-9)


def test_default_prior_is_uniform_and_auto_is_exact(problem):
    _, model, demos = problem
    a = inference.log_evidence(model, demos)
    b = inference.log_evidence(model, demos, Uniform(), method="exact")
    assert a.method == "exact" and a.log_evidence == b.log_evidence


def test_dirichlet_exact_matches_quadrature():
    model = two_action_chain(3, seed=2)
    demos = model.simulate(torch.tensor([0, 1, 0]), 2, 4, seed=1)
    alpha = torch.tensor([[1.5, 0.7], [2.0, 2.0], [1.0, 3.0]], dtype=torch.float64)
    ev = inference.log_evidence(model, demos, Dirichlet(alpha), method="exact")
    _, reference = quadrature(model, demos, alpha, n=8)  # Gauss-Jacobi: exact to degree 15
    assert ev.log_evidence == pytest.approx(reference, abs=1e-9)
    assert ev.stderr == 0.0


def test_dirichlet_large_alpha_gives_the_uniform_stochastic_likelihood():
    """Dirichlet(alpha -> inf) concentrates on the uniform table: evidence -> log p(y | 1/A)."""
    model = two_action_chain(2, seed=3)
    demos = model.simulate(torch.tensor([1, 0]), 2, 4, seed=2)
    uniform = float(model.log_likelihood(demos, torch.full((2, 2), 0.5,
                                                           dtype=torch.float64)).sum())
    ev = inference.log_evidence(model, demos, Dirichlet(1e7), method="exact")
    assert ev.log_evidence == pytest.approx(uniform, abs=1e-5)


def test_polya_single_state_closed_form():
    """Exact observations, each successor reached by one action: p(y) = p(s_0) times the
    Polya probability of the action counts (a closed form)."""
    T = torch.zeros(2, 2, 2, dtype=torch.float64)
    T[0, :, 0] = 1.0
    T[1, :, 1] = 1.0
    env = models.Environment(T)
    model = models.PolicyRecognition(env, models.ExactObservation(env))
    demos = models.Demonstrations([torch.tensor([0, 0, 1, 1, 0])])
    alpha = torch.tensor([[0.5, 2.0], [1.0, 1.0]], dtype=torch.float64)
    # state 0 took actions 0, 1; state 1 took actions 1, 0 (the last step carries none)
    polya = sum(gammaln(a.sum()) - gammaln(a.sum() + 2) + gammaln(a + 1).sum()
                - gammaln(a).sum() for a in alpha.numpy())
    expect = math.log(float(model.initial[0])) + polya
    ev = inference.log_evidence(model, demos, Dirichlet(alpha), method="exact")
    assert ev.log_evidence == pytest.approx(expect, abs=1e-12)


def test_errors_name_the_problem(problem):
    env, model, demos = problem
    with pytest.raises(ModelError, match="no method 'harmonic'"):
        inference.log_evidence(model, demos, method="harmonic")
    with pytest.raises(ModelError, match="max_policies"):
        inference.log_evidence(model, demos, method="exact", max_policies=100)
    with pytest.raises(ModelError, match="PolicyModel"):
        inference.log_evidence("model", demos)
    with pytest.raises(ModelError, match="Prior"):
        inference.log_evidence(model, demos, prior="potts")
    clustered = models.priors.ClusteredControllers(models.priors.FinitePartition(2), 1.0)
    with pytest.raises(ModelError, match="clustered"):
        inference.log_evidence(model, demos, clustered)


def test_evidence_describe_round_trips_json(problem):
    import json
    _, model, demos = problem
    ev = inference.log_evidence(model, demos, method="exact", seed=3)
    d = json.loads(json.dumps(ev.describe()))
    assert d["log_evidence"] == ev.log_evidence and d["method"] == "exact"
    assert "exact" in str(ev)


def test_an_estimated_potts_normaliser_is_reported(problem, monkeypatch):
    """Where log Z is only estimated (AIS beyond the exact budget), the evidence says so and
    carries the normaliser's standard error."""
    from models.priors import normalisers
    env, model, demos = problem
    exact = inference.log_evidence(model, demos, Potts(env.neighbors, 0.8), method="exact")
    monkeypatch.setattr(normalisers, "EXACT_BUDGET", 8)
    est = inference.log_evidence(model, demos, Potts(env.neighbors, 0.8), method="exact")
    assert est.normaliser_estimated and not exact.normaliser_estimated
    assert est.stderr == pytest.approx(est.diagnostics["normaliser_stderr"]) and est.stderr > 0
    assert abs(est.log_evidence - exact.log_evidence) < 3 * est.stderr + 0.02
    assert "normaliser estimated" in str(est)


def test_evidence_saves_and_loads(problem, tmp_path):
    _, model, demos = problem
    ev = inference.log_evidence(model, demos, method="importance", seed=2, n_sweeps=40)
    path = inference.save(tmp_path / "ev.json", ev, model)
    back = inference.load(path).result
    assert back.log_evidence == ev.log_evidence and back.stderr == ev.stderr
    assert back.method == "importance" and back.diagnostics["seed"] == 2

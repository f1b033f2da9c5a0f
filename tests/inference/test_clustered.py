"""Clustered controllers: the Gibbs sampler against exact enumeration of partitions.

On 3 states x 2 actions the exact posterior of every partition is ``p(P) p(y | P)`` with the
controllers integrated by Gauss-Jacobi quadrature, and ``p(P)`` by enumeration (labelings for
a finite K, links for the ddCRP, the Ewens formula for the CRP). The sampler's co-clustering
matrix and posterior mean table must match within Monte Carlo error; the prior's draws, its
description round trip, the adjusted Rand index and the errors are checked too.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from bayes_problems import beta_nodes, two_action_chain

import inference
import models
from models.priors import CRP, ClusteredControllers, DistanceCRP, FinitePartition
from models.priors.partitions import components
from models.registry import build
from pgm.errors import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

DISTANCES = np.array([[0, 1, 2], [1, 0, 1], [2, 1, 0]], dtype=np.float64)


def set_partitions(S):
    """Canonical labelings (S,) of every set partition of S items."""
    out = set()
    for z in itertools.product(range(S), repeat=S):
        _, first, inv = np.unique(z, return_index=True, return_inverse=True)
        out.add(tuple(np.argsort(np.argsort(first))[inv]))
    return sorted(out)


def log_partition_prior(prior, z):
    p = prior.partition
    if isinstance(p, DistanceCRP):
        S = len(z)
        lp = [p.log_prob_links(c) for c in itertools.product(range(S), repeat=S)
              if tuple(components(np.array(c))) == tuple(z)]
        return np.logaddexp.reduce(lp) if lp else -np.inf
    return p.log_prob(np.array(z))


def exact(model, demos, prior, n=16):
    """Exact co-clustering (S, S) and posterior mean table (S, 2)."""
    S = model.n_states
    a = prior.concentration(2).numpy()
    x, w = beta_nodes(a[0], a[1], n)
    logs, cocl, means = [], [], []
    for z in set_partitions(S):
        K = max(z) + 1
        grid = np.stack(np.meshgrid(*[x] * K, indexing="ij"), -1).reshape(-1, K)
        wt = np.prod(np.stack(np.meshgrid(*[w] * K, indexing="ij"), -1).reshape(-1, K), 1)
        theta = grid[:, list(z)]
        tables = torch.from_numpy(np.stack([theta, 1 - theta], -1))
        ll = model.score(demos, tables).sum(-1).numpy() + np.log(wt)
        lz = np.logaddexp.reduce(ll)
        logs.append(log_partition_prior(prior, z) + lz)
        zz = np.array(z)
        cocl.append((zz[:, None] == zz[None, :]).astype(float))
        means.append(np.einsum("n,nsa->sa", np.exp(ll - lz), tables.numpy()))
    post = np.exp(np.array(logs) - np.logaddexp.reduce(logs))
    return np.einsum("p,pij->ij", post, cocl), np.einsum("p,psa->sa", post, means)


PRIORS = {"finite": ClusteredControllers(FinitePartition(2, 1.0), 1.2),
          "crp": ClusteredControllers(CRP(0.8), [1.0, 1.5]),
          "ddcrp": ClusteredControllers(DistanceCRP(DISTANCES, alpha=0.5, scale=1.0), 1.0)}


@pytest.mark.parametrize("name", list(PRIORS))
def test_clustered_posterior_equals_enumeration(name):
    prior = PRIORS[name]
    model = two_action_chain(3, seed=5)
    truth = torch.tensor([[0.85, 0.15], [0.8, 0.2], [0.2, 0.8]], dtype=torch.float64)
    demos = model.simulate(truth, 3, 7, seed=2)
    co, mean = exact(model, demos, prior)
    s = inference.sample_posterior(model, demos, prior, n_samples=700, n_chains=3, seed=0)
    assert s.method == "clustered" and s.labels.shape == (3, 700, 3)
    # co-clustering indicators: a binomial error with the log-likelihood trace's ESS (conservative)
    n_eff = min(s.summary()["ess_log_likelihood"], 2100)
    tol = 4.5 * np.sqrt(co * (1 - co) / n_eff) + 0.01
    assert (np.abs(s.co_clustering.numpy() - co) <= tol).all(), (s.co_clustering, co)
    err = np.abs(s.action_marginals.numpy() - mean)
    assert (err <= 4.5 * s.marginal_stderr().numpy() + 2e-3).all(), err
    assert s.summary()["rhat_log_likelihood"] < 1.02


def test_prior_draws_follow_the_partition_prior():
    prior = PRIORS["crp"]
    rng = np.random.default_rng(0)
    counts = {}
    for _ in range(3000):
        _, z = prior.sample(3, 2, rng)
        counts[tuple(z.tolist())] = counts.get(tuple(z.tolist()), 0) + 1
    for z in set_partitions(3):
        p = np.exp(prior.partition.log_prob(np.array(z)))
        assert abs(counts.get(z, 0) / 3000 - p) < 4 * np.sqrt(p * (1 - p) / 3000) + 1e-3
    total = sum(np.exp(log_partition_prior(PRIORS[k], z)) for z in set_partitions(3)
                for k in ["ddcrp"])
    assert abs(total - 1) < 1e-12  # the ddCRP's partition probabilities sum to one


def test_ddcrp_from_env_uses_path_distances_and_walls():
    env = models.GridWorld(3, 3, walls=[(1, 1)])
    d = DistanceCRP.from_env(env, alpha=1.0, scale=0.5)
    assert d.distances[env.state_of(0, 0), env.state_of(0, 2)] == 2
    assert d.distances[env.state_of(1, 0), env.state_of(1, 2)] == 4  # around the wall
    w = d.link_weights()
    assert w[0, 1] == 0.0 and np.isclose(w[0, 0], 0.0)


def test_description_round_trip_and_errors():
    for prior in PRIORS.values():
        back = build("prior", prior.describe())
        assert back.describe() == prior.describe()
    with pytest.raises(ModelError, match="sample_posterior"):
        inference.em(two_action_chain(3), two_action_chain(3).simulate(
            torch.tensor([[0.5, 0.5]] * 3, dtype=torch.float64), 1, 3, seed=0), PRIORS["crp"])
    with pytest.raises(ModelError, match="partition"):
        ClusteredControllers("crp")


def test_adjusted_rand_index():
    assert inference.adjusted_rand_index([0, 0, 1, 1], [5, 5, 2, 2]) == 1.0
    assert inference.adjusted_rand_index([0, 0, 0, 0], [0, 0, 0, 0]) == 1.0
    # by hand: index 1, expected 2 * 1 / 6, maximum 3 / 2: (1 - 1/3) / (3/2 - 1/3) = 4/7
    assert abs(inference.adjusted_rand_index([0, 0, 1, 1], [0, 0, 1, 2]) - 0.5714285714) < 1e-9
    rng = np.random.default_rng(0)
    vals = [inference.adjusted_rand_index(rng.integers(0, 3, 60), rng.integers(0, 3, 60))
            for _ in range(200)]
    assert abs(np.mean(vals)) < 0.02


def test_clustered_samples_save_and_load(tmp_path):
    env = models.GridWorld(2, 2, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    prior = ClusteredControllers(DistanceCRP.from_env(env, alpha=0.5, scale=1.0), 1.0)
    demos = model.simulate(torch.full((4, 4), 0.25, dtype=torch.float64), 2, 5, seed=0)
    s = inference.sample_posterior(model, demos, prior, n_samples=10, n_chains=2, seed=1)
    assert torch.isfinite(s.log_prior).all()
    inference.save(tmp_path / "c.json", s, model, prior=prior)
    back = inference.load(tmp_path / "c.json")
    assert torch.equal(back.labels, s.labels) and torch.equal(back.policies, s.policies)
    assert back.rebuild_prior().describe() == prior.describe()
    assert torch.equal(back.result.co_clustering, s.co_clustering)

"""Row-sparse transitions and the successor table: the same answers as the dense engine."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import inference
import models
import pgm
from models.recognition import PolicyRecognition
from pgm import ModelError, RowSparse

try:  # tests/ is a rootdir package in some layouts, a plain directory on sys.path in others
    from tests.oracles import brute_force_chain, random_chain
except ImportError:  # pragma: no cover
    from oracles import brute_force_chain, random_chain

INF = math.inf

#: every test runs on each backend (numba, torch) through the ``pgm`` name
pytestmark = pytest.mark.usefixtures("backend")


def sparse_instance(seed: int):
    rng = np.random.default_rng(seed)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 3, 6, 4, sparse=True)
    log_trans = torch.as_tensor(log_trans, dtype=torch.float64)
    return (torch.as_tensor(log_init, dtype=torch.float64), log_trans,
            torch.as_tensor(log_obs, dtype=torch.float64), torch.as_tensor(lengths))


@pytest.mark.parametrize("seed", range(12))
def test_sparse_engine_equals_dense_and_brute_force(seed):
    log_init, log_trans, log_obs, lengths = sparse_instance(seed)
    sparse = RowSparse.from_dense(log_trans, fill=-INF)
    dense = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    post = pgm.forward_backward(log_init, sparse, log_obs, lengths)
    truth = brute_force_chain(log_init.numpy(), log_trans.numpy(), log_obs.numpy(),
                              lengths.numpy())
    torch.testing.assert_close(post.log_likelihood, dense.log_likelihood, rtol=1e-12, atol=0)
    np.testing.assert_allclose(post.log_likelihood.numpy(), truth.log_likelihood, rtol=1e-9)
    torch.testing.assert_close(post.state_marginals, dense.state_marginals, rtol=1e-9,
                               atol=1e-12)
    assert isinstance(post.transition_counts, RowSparse)
    torch.testing.assert_close(post.transition_counts.to_dense(), dense.transition_counts,
                               rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(pgm.log_likelihood(log_init, sparse, log_obs, lengths),
                               dense.log_likelihood, rtol=1e-12, atol=0)
    paths, joint = pgm.viterbi(log_init, sparse, log_obs, lengths)
    dense_paths, dense_joint = pgm.viterbi(log_init, log_trans, log_obs, lengths)
    torch.testing.assert_close(joint, dense_joint, rtol=1e-12, atol=0)
    unique = torch.as_tensor(truth.viterbi_unique)
    assert torch.equal(paths[unique], dense_paths[unique])
    gen = [torch.Generator().manual_seed(7) for _ in range(2)]
    assert torch.equal(
        pgm.sample_paths(log_init, sparse, log_obs, lengths, num_samples=20, generator=gen[0]),
        pgm.sample_paths(log_init, log_trans, log_obs, lengths, num_samples=20, generator=gen[1]))


def forced_gap(gap: float):
    log_init = torch.tensor([0.0, -gap], dtype=torch.float64)
    log_trans = torch.tensor([[0.0, -INF], [-INF, 0.0]], dtype=torch.float64)
    log_obs = torch.tensor([[[0.0, 0.0], [-INF, 0.0]]], dtype=torch.float64)
    return log_init, RowSparse.from_dense(log_trans, fill=-INF), log_obs


def test_sparse_log_space_fallback():
    log_init, sparse, log_obs = forced_gap(800.0)
    post = pgm.forward_backward(log_init, sparse, log_obs)
    torch.testing.assert_close(post.log_likelihood, torch.tensor([-800.0], dtype=torch.float64))
    torch.testing.assert_close(post.transition_counts.to_dense(),
                               torch.tensor([[0.0, 0.0], [0.0, 1.0]], dtype=torch.float64))
    assert (pgm.sample_paths(log_init, sparse, log_obs, num_samples=4) == 1).all()


def test_sparse_impossible_sequence_is_named():
    log_init, sparse, log_obs = forced_gap(800.0)
    log_obs = torch.cat([log_obs, torch.tensor([[[0.0, -INF], [-INF, 0.0]]],
                                               dtype=torch.float64)])  # 0 -> 1 cannot happen
    with pytest.raises(pgm.ImpossibleData, match=r"trajectory 1 .*time step 1"):
        pgm.forward_backward(log_init, sparse, log_obs)
    assert torch.isneginf(pgm.log_likelihood(log_init, sparse, log_obs, impossible="-inf")[1])


def test_row_sparse_round_trips_and_transposes():
    dense = torch.tensor([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0], [0.2, 0.0, 0.8]], dtype=torch.float64)
    m = RowSparse.from_dense(dense)
    assert m.index.shape == (3, 2)
    torch.testing.assert_close(m.to_dense(), dense)
    torch.testing.assert_close(m.transpose().to_dense(), dense.T)
    x = torch.rand(4, 3, dtype=torch.float64)
    torch.testing.assert_close(m.left(x), x @ dense)
    torch.testing.assert_close(m.right(x), x @ dense.T)
    a, w = torch.rand(5, 3, dtype=torch.float64), torch.rand(5, 3, dtype=torch.float64)
    pairs = m.pairs(a, w)
    torch.testing.assert_close(pairs, (a.T @ w).gather(1, m.index))


def test_row_sparse_rejects_bad_input():
    with pytest.raises(ModelError, match="outside"):
        RowSparse(torch.tensor([[0, 5], [1, 0]]), torch.zeros(2, 2))
    with pytest.raises(ModelError, match="one shape"):
        RowSparse(torch.tensor([[0, 1]]), torch.zeros(2, 2))
    with pytest.raises(ModelError, match="integers"):
        RowSparse(torch.zeros(2, 2), torch.zeros(2, 2))
    with pytest.raises(ModelError, match="over 2 states"):
        pgm.log_likelihood(torch.zeros(3), RowSparse.from_dense(torch.eye(2)),
                           torch.zeros(1, 2, 3))


def test_gridworld_successor_table_matches_its_dense_transitions():
    env = models.GridWorld(3, 4, walls=[(1, 1)], slip=0.2, stay=True)
    index, probs = env.successor_table()
    assert index.shape == (env.n_states, env.max_successors) and env.max_successors <= 5
    dense = torch.zeros_like(env.transitions).scatter_add_(
        2, index.expand(env.n_actions, -1, -1), probs)
    torch.testing.assert_close(dense, env.transitions, rtol=0, atol=1e-15)
    rebuilt = models.Environment(successors=(index, probs))
    torch.testing.assert_close(rebuilt.transitions, env.transitions)


def test_large_gridworld_never_builds_the_dense_table():
    env = models.GridWorld(100, 100, slip=0.1)
    with pytest.raises(ModelError, match="successor_table"):
        _ = env.transitions
    model = PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    assert model.sparse
    policy = torch.full((env.n_states,), 3)
    demos = model.simulate(policy, 2, 20, seed=0)
    stats = inference.expected_counts(model, demos, policy)
    assert stats.transition_counts.shape == (env.n_states, env.max_successors)
    assert stats.transition_counts.sum().item() == pytest.approx(2 * 19)


def test_sparse_and_dense_models_give_the_same_fit(monkeypatch):
    env = models.GridWorld(5, 5, slip=0.1)
    model = PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    policy = torch.full((env.n_states,), 1)
    demos = model.simulate(policy, 4, 15, seed=3)
    assert not model.sparse
    dense = inference.em(model, demos, seed=0, polish=False)
    monkeypatch.setattr("pgm.select.SPARSE_MIN_STATES", 1)
    monkeypatch.setattr("pgm.select.SPARSE_RATIO", 1)
    assert model.sparse
    assert isinstance(model.potentials(demos, policy).log_trans, RowSparse)
    sparse = inference.em(model, demos, seed=0, polish=False)
    assert torch.equal(dense.policy, sparse.policy)
    assert sparse.log_likelihood == pytest.approx(dense.log_likelihood, rel=1e-12)


def test_chunked_e_step_equals_one_chunk(monkeypatch):
    env = models.GridWorld(4, 4, slip=0.1)
    model = PolicyRecognition(env, models.GaussianObservation(env, 0.7))  # dense evidence
    policy = torch.full((env.n_states,), 2)
    demos = model.simulate(policy, 7, 12, seed=1)
    whole = inference.expected_counts(model, demos, policy)
    monkeypatch.setattr(models.chains, "CACHE_BUDGET", 0)  # no cached evidence: chunks of
    monkeypatch.setattr(models.chains, "MEMORY_BUDGET", 1.0)  # one trajectory each
    chunked = inference.expected_counts(PolicyRecognition(env, model.observation), demos, policy)
    assert chunked.log_likelihood == pytest.approx(whole.log_likelihood, rel=1e-12)
    torch.testing.assert_close(chunked.transition_counts, whole.transition_counts)
    torch.testing.assert_close(chunked.initial_counts, whole.initial_counts)

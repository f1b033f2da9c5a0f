"""Sparse evidence (:class:`pgm.SparseEvidence`) and :func:`pgm.expected_counts`.

Oracles: brute-force enumeration of every path on tiny chains, and the dense engine on the
expanded evidence (the two paths share no code past the validation of log_init/log_trans).
"""

from __future__ import annotations

import math

import pytest
import torch

import inference
import models
import pgm
from inference.scoring import policy_log_likelihoods
from pgm import ModelError, SparseEvidence

try:  # tests/ is a rootdir package in some layouts, a plain directory on sys.path in others
    from tests.oracles import brute_force_chain, tiny_moves_chain
except ImportError:  # pragma: no cover
    from oracles import brute_force_chain, tiny_moves_chain

#: every test runs on each backend (numba, torch) through the ``pgm`` name
pytestmark = pytest.mark.usefixtures("backend")

INF = math.inf


def instance(seed, S=5, Y=7, K=2, B=3, T=5, trans="shared", missing=0.2, scale=3.0):
    """A random chain with sparse evidence: K - 1 allowed states per symbol plus an empty slot."""
    gen = torch.Generator().manual_seed(seed)
    log_init = torch.randn(S, dtype=torch.float64, generator=gen)
    n = B if trans == "batched" else 1
    P = torch.rand(n, S, S, dtype=torch.float64, generator=gen)
    P = P * (torch.rand(n, S, S, generator=gen) < 0.6)
    P[..., 0] += 0.05  # every state can move to state 0
    log_trans = P.log() if trans == "batched" else P.log()[0]
    if trans == "sparse":
        log_trans = pgm.RowSparse.from_dense(log_trans, fill=-INF)
    index = torch.stack([torch.randperm(S, generator=gen)[:K] for _ in range(Y)])
    values = torch.randn(Y, K, dtype=torch.float64, generator=gen) * scale
    values[:, -1] = -INF if K > 1 else values[:, -1]
    symbols = torch.randint(0, Y, (B, T), generator=gen)
    symbols[torch.rand(B, T, generator=gen) < missing] = -1
    lengths = torch.randint(1, T + 1, (B,), generator=gen)
    lengths[0] = T
    return log_init, log_trans, SparseEvidence(index, values, symbols, S), lengths


def dense_counts(counts):
    return counts.to_dense() if isinstance(counts, pgm.RowSparse) else counts


def possible(seed, **kw):
    """The first instance from ``seed`` on whose data are possible, and its brute force."""
    for s in range(seed, seed + 200):
        log_init, log_trans, ev, lengths = instance(s, **kw)
        dense_trans = log_trans.to_dense(fill=-INF) if isinstance(log_trans, pgm.RowSparse) \
            else log_trans
        try:
            return (log_init, log_trans, ev, lengths), brute_force_chain(
                log_init, dense_trans, ev.dense(), lengths)
        except ValueError:
            continue
    raise AssertionError("no possible instance")


@pytest.mark.parametrize("trans", ["shared", "batched", "sparse"])
@pytest.mark.parametrize("kw", [dict(), dict(missing=0.0), dict(missing=1.0), dict(K=1),
                                dict(K=4, Y=3)], ids=["some-missing", "none-missing",
                                                      "all-missing", "one-state", "wide"])
@pytest.mark.parametrize("seed", range(3))
def test_counts_and_log_likelihood_match_brute_force(trans, kw, seed):
    (log_init, log_trans, ev, lengths), bf = possible(seed * 1000, trans=trans, **kw)
    got = pgm.expected_counts(log_init, log_trans, ev, lengths)
    torch.testing.assert_close(got.log_likelihood, torch.as_tensor(bf.log_likelihood),
                               rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(dense_counts(got.transition_counts),
                               torch.as_tensor(bf.transition_counts), rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(got.initial_counts, torch.as_tensor(bf.initial_counts),
                               rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(pgm.log_likelihood(log_init, log_trans, ev, lengths),
                               got.log_likelihood, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("trans", ["shared", "sparse"])
def test_long_chains_match_the_dense_engine(trans):
    log_init, log_trans, ev, lengths = instance(7, S=30, Y=40, K=4, B=4, T=400, trans=trans,
                                                missing=0.1, scale=1.0)
    # every state may move to state 0 and every symbol allows a state: nothing is impossible
    # unless a symbol's states are unreachable; the dense engine decides either way
    try:
        ref = pgm.forward_backward(log_init, log_trans, ev.dense(), lengths)
    except pgm.ImpossibleData as exc:
        with pytest.raises(pgm.ImpossibleData, match=str(exc)[:40]):
            pgm.expected_counts(log_init, log_trans, ev, lengths)
        return
    got = pgm.expected_counts(log_init, log_trans, ev, lengths)
    torch.testing.assert_close(got.log_likelihood, ref.log_likelihood, rtol=1e-10, atol=0)
    torch.testing.assert_close(dense_counts(got.transition_counts),
                               dense_counts(ref.transition_counts), rtol=1e-9, atol=1e-10)


def test_huge_dynamic_range_is_redone_in_log_space():
    """Evidence ~1000 nats apart underflows the scaled pass; those trajectories fall back."""
    checked = 0
    for seed in range(20):
        log_init, log_trans, ev, lengths = instance(seed, K=3, scale=900.0)
        try:
            ref = pgm.forward_backward(log_init, log_trans, ev.dense(), lengths)
        except pgm.ImpossibleData:
            continue
        got = pgm.expected_counts(log_init, log_trans, ev, lengths)
        torch.testing.assert_close(got.log_likelihood, ref.log_likelihood, rtol=1e-12, atol=0)
        torch.testing.assert_close(got.transition_counts, ref.transition_counts, rtol=1e-9,
                                   atol=1e-12)
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("gap", [355.0, 368.0])
def test_overflowing_pairwise_weights_are_redone_in_log_space(gap):
    """The sparse pass checks its pairwise weights before it adds a trajectory's counts: at
    gap 368 they leave float64 (the counts were inf before)."""
    log_init, log_trans, log_obs = tiny_moves_chain(gap)
    allowed = torch.isfinite(log_obs)
    patterns, symbols = torch.unique(allowed.flatten(0, 1), dim=0, return_inverse=True)
    index = torch.stack([torch.cat([p.nonzero()[:, 0], p.nonzero()[:1, 0].repeat(3)])[:3]
                         for p in patterns])
    values = torch.stack([torch.where(torch.arange(3) < p.sum(), 0.0, -INF) for p in patterns])
    ev = SparseEvidence(index, values.double(), symbols.reshape(3, 4), 3)
    assert torch.equal(ev.dense(), log_obs)
    got = pgm.expected_counts(log_init, log_trans, ev)
    bf = brute_force_chain(log_init, log_trans, log_obs)
    torch.testing.assert_close(got.transition_counts, torch.as_tensor(bf.transition_counts),
                               rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(got.log_likelihood, torch.as_tensor(bf.log_likelihood),
                               rtol=1e-9, atol=0)


def test_impossible_data_name_the_same_trajectory_and_step():
    S = 3
    log_trans = torch.tensor([[0.0, 0.0, -INF], [-INF, 0.0, 0.0], [-INF, -INF, 0.0]],
                             dtype=torch.float64).log_softmax(-1)
    index = torch.tensor([[0], [1], [2]])
    symbols = torch.tensor([[0, 1, 2, 2], [2, 2, 0, -1]])  # 2 -> 0 is impossible at step 2
    ev = SparseEvidence(index, torch.zeros(3, 1, dtype=torch.float64), symbols, S)
    log_init = torch.zeros(S, dtype=torch.float64)
    with pytest.raises(pgm.ImpossibleData, match="trajectory 1 has zero probability at time "
                                                 "step 2"):
        pgm.expected_counts(log_init, log_trans, ev)
    ll = pgm.log_likelihood(log_init, log_trans, ev, impossible="-inf")
    assert math.isfinite(float(ll[0])) and ll[1] == -INF


def test_viterbi_and_sampling_take_sparse_evidence():
    (log_init, log_trans, ev, lengths), _ = possible(5)
    dense = ev.dense()
    for got, want in zip(pgm.viterbi(log_init, log_trans, ev, lengths),
                         pgm.viterbi(log_init, log_trans, dense, lengths), strict=True):
        assert torch.equal(got, want)
    draws = [pgm.sample_paths(log_init, log_trans, x, lengths, num_samples=5,
                              generator=torch.Generator().manual_seed(0)) for x in (ev, dense)]
    assert torch.equal(*draws)


def test_dense_log_obs_gives_the_forward_backward_counts():
    (log_init, log_trans, ev, lengths), _ = possible(3)
    post = pgm.forward_backward(log_init, log_trans, ev.dense(), lengths)
    got = pgm.expected_counts(log_init, log_trans, ev.dense(), lengths)
    assert torch.equal(got.log_likelihood, post.log_likelihood)
    assert torch.equal(got.transition_counts, post.transition_counts)


@pytest.mark.parametrize("make", [
    lambda env: models.NeighborNoise(env, 0.8), lambda env: models.NeighborNoise(env, 1.0),
    lambda env: models.ExactObservation(env),
    lambda env: models.TabularObservation(torch.eye(env.n_states)[torch.arange(env.n_states)
                                                                   .roll(1)])],
    ids=["neighbor-noise", "noise-free", "exact", "tabular-permutation"])
def test_symbol_tables_expand_to_the_observation_log_likelihood(make):
    env = models.GridWorld(6, 7, walls=[(2, 3), (4, 1)])
    obs = make(env)
    model = models.PolicyRecognition(env, obs)
    demos = model.simulate(torch.zeros(env.n_states, dtype=torch.long), 3, 9, seed=1)
    ev = model.sparse_evidence(demos)
    assert ev is not None
    assert torch.equal(ev.dense(), model.observation_log_likelihood(demos))
    generic = models.observations.ObservationModel._build_symbol_table(obs, env.n_states)
    assert torch.equal(SparseEvidence(*generic, ev.symbols, env.n_states).dense(), ev.dense())


def test_no_sparse_evidence_when_it_does_not_pay():
    env = models.GridWorld(2, 3)  # S = 6: a NeighborNoise symbol allows up to 4 > 6 // 8 states
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    demos = model.simulate(torch.zeros(6, dtype=torch.long), 2, 4, seed=0)
    assert model.sparse_evidence(demos) is None
    gauss = models.PolicyRecognition(env, models.GaussianObservation(env, 0.5))
    assert gauss.sparse_evidence(gauss.simulate(torch.zeros(6, dtype=torch.long), 1, 3,
                                                seed=0)) is None


class DenseOnly(models.PolicyRecognition):
    """The Figure 3.1 model without sparse evidence: every engine call on dense log_obs."""

    def sparse_chain_evidence(self, demos):
        return None


def test_em_with_sparse_evidence_equals_em_on_dense_evidence():
    env = models.GridWorld(4, 5, slip=0.1)
    model = models.PolicyRecognition(env, models.ExactObservation(env))
    truth = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(0))
    demos = model.simulate(truth, 4, 12, seed=2)
    assert model.sparse_evidence(demos) is not None
    policy = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(1))
    sparse = inference.expected_counts(model, demos, policy)
    dense = inference.expected_counts(DenseOnly(env, model.observation), demos, policy)
    assert sparse.log_likelihood == pytest.approx(dense.log_likelihood, rel=1e-12)
    torch.testing.assert_close(sparse.transition_counts, dense.transition_counts, rtol=1e-10,
                               atol=1e-12)


@pytest.mark.parametrize("args, match", [
    ((torch.zeros(2, 1), torch.zeros(2, 1), torch.zeros(1, 2, dtype=torch.long), 3), "integer"),
    ((torch.zeros(2, 1, dtype=torch.long), torch.zeros(2, 2), torch.zeros(1, 2, dtype=torch.long),
      3), "one shape"),
    ((torch.tensor([[3]]), torch.zeros(1, 1), torch.zeros(1, 2, dtype=torch.long), 3),
     "outside 0..2"),
    ((torch.zeros(1, 1, dtype=torch.long), torch.zeros(1, 1), torch.tensor([[0, 1]]), 3),
     "trajectory 0, time step 1"),
    ((torch.zeros(1, 1, dtype=torch.long), torch.tensor([[math.nan]]),
      torch.zeros(1, 2, dtype=torch.long), 3), "finite or -inf"),
])
def test_bad_sparse_evidence_is_a_model_error(args, match):
    with pytest.raises(ModelError, match=match):
        SparseEvidence(*args)


def test_sparse_evidence_e_step_matches_trace_enum():
    """The E-step EM runs on sparse evidence equals the TraceEnum path's (gradients of the
    tilted Pyro log-likelihood) on the same model."""
    env = models.GridWorld(6, 7, slip=0.1, walls=[(2, 3)])
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.7))
    policy = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(3))
    demos = model.simulate(policy, 2, 6, seed=4)
    assert model.sparse_evidence(demos) is not None  # 42 states: <= 5 per symbol pays
    chain = inference.expected_counts(model, demos, policy, engine="chain")
    enum = inference.expected_counts(model, demos, policy, engine="enum")
    assert chain.log_likelihood == pytest.approx(enum.log_likelihood, rel=1e-9)
    torch.testing.assert_close(chain.transition_counts, enum.transition_counts, rtol=1e-9,
                               atol=1e-10)
    torch.testing.assert_close(chain.initial_counts, enum.initial_counts, rtol=1e-9,
                               atol=1e-10)
    ll = model.log_likelihood(demos, policy)  # sparse evidence too
    assert float(ll.sum()) == pytest.approx(enum.log_likelihood, rel=1e-9)


def test_float32_evidence_stays_float32_with_a_float64_log_likelihood():
    (log_init, log_trans, ev, lengths), _ = possible(11, S=6, Y=8, K=3, T=5)
    ev32 = SparseEvidence(ev.index, ev.values.float(), ev.symbols, ev.n_states)
    got = pgm.expected_counts(log_init.float(), log_trans.float(), ev32, lengths)
    ref = pgm.expected_counts(log_init, log_trans, ev, lengths)
    assert got.log_likelihood.dtype == torch.float64
    assert got.transition_counts.dtype == torch.float32
    torch.testing.assert_close(got.log_likelihood, ref.log_likelihood, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(got.transition_counts.double(), ref.transition_counts,
                               rtol=1e-5, atol=1e-6)


def test_candidate_policies_score_the_same_on_sparse_and_dense_evidence():
    """policy_log_likelihoods (EM's polishing) on sparse evidence: one compiled pass
    per policy, equal to the batched dense path; an impossible policy scores -inf."""
    env = models.GridWorld(4, 5, walls=[(1, 1)])
    model = models.PolicyRecognition(env, models.ExactObservation(env))
    truth = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(5))
    demos = model.simulate(truth, 3, 7, seed=6)
    policies = torch.stack([truth] + [torch.randint(0, 4, (env.n_states,), generator=g)
                                      for g in [torch.Generator().manual_seed(k)
                                                for k in range(4)]])
    sparse = policy_log_likelihoods(model, demos, policies)
    dense = policy_log_likelihoods(DenseOnly(env, model.observation), demos, policies)
    assert math.isfinite(float(sparse[0]))
    assert (sparse[1:] == -INF).any()  # exact observations: most random policies are impossible
    finite = torch.isfinite(dense)
    assert torch.equal(torch.isfinite(sparse), finite)
    torch.testing.assert_close(sparse[finite], dense[finite], rtol=1e-12, atol=1e-9)


def test_em_polishes_on_sparse_evidence():
    """Polishing is priced by the sparse pass (K S a step, not S^2), so it runs on a 10x10
    grid with 20 x 50 steps; it never lowers the objective."""
    env = models.GridWorld(10, 10, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    truth = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(0))
    demos = model.simulate(truth, 20, 50, seed=0)
    plain = inference.em(model, demos, polish=False)
    polished = inference.em(model, demos)
    assert polished.log_posterior >= plain.log_posterior
    assert polished.log_likelihood == pytest.approx(
        float(model.log_likelihood(demos, polished.policy).sum()), rel=1e-12)

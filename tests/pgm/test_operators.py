"""Transition operators and backends: :class:`pgm.TimeVarying` against brute-force enumeration,
the parallel-scan backend against the sequential ones (structural zeros, lengths < T), the
backend registry's errors and the evidence / transition choices.

Tolerances: every quantity here is a sum of at most S^T <= 3^5 path weights or T <= 40
normalised steps in float64, so round-off is below ~1e3 eps ~ 2e-13; we allow 1e-10.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import brute_force_chain, random_chain

import pgm
from pgm import ModelError, TimeVarying

TOL = 1e-10


def _time_varying(seed: int, B: int, T: int, S: int, batched: bool, zeros: bool):
    """Random potentials with one (S, S) matrix per move (rows normalised, ~30% exact zeros
    off a witness path that keeps every trajectory possible)."""
    rng = np.random.default_rng(seed)
    lead = (B,) if batched else ()
    p = rng.random((*lead, T - 1, S, S))
    witness = rng.integers(0, S, size=(B, T))
    if zeros:
        p[rng.random(p.shape) < 0.3] = 0.0
        for b in range(B):
            for t in range(T - 1):
                p[(b,) * batched + (t, witness[b, t], witness[b, t + 1])] = 0.5
    p = p / p.sum(-1, keepdims=True).clip(min=1e-300)
    with np.errstate(divide="ignore"):
        log_trans = torch.tensor(np.log(p))
    log_obs = torch.tensor(rng.normal(0.0, 1.5, size=(B, T, S)))
    log_init = torch.tensor(np.log(rng.dirichlet(np.ones(S))))
    lengths = torch.tensor(rng.integers(1, T + 1, size=B))
    return log_init, log_trans, log_obs, lengths


def _enumerate(log_init, log_trans, log_obs, lengths):
    """Brute force over every path: log p(y) (B,), marginals (B, T, S), per-move counts
    (T - 1, S, S), the best path (B, T) and its log joint (B,)."""
    B, T, S = log_obs.shape
    moves = log_trans.numpy() if log_trans.dim() == 4 else \
        np.broadcast_to(log_trans.numpy(), (B, *log_trans.shape))
    ll, marg = np.zeros(B), np.zeros((B, T, S))
    counts = np.zeros((T - 1, S, S))
    best, best_lj = np.full((B, T), -1), np.zeros(B)
    for b in range(B):
        L = int(lengths[b])
        paths = np.array(list(itertools.product(range(S), repeat=L)))
        lw = log_init.numpy()[paths[:, 0]] + log_obs.numpy()[b, 0, paths[:, 0]]
        for t in range(L - 1):
            lw = lw + moves[b, t, paths[:, t], paths[:, t + 1]] + \
                log_obs.numpy()[b, t + 1, paths[:, t + 1]]
        top = lw.max()
        w = np.exp(lw - top)
        ll[b] = top + np.log(w.sum())
        w = w / w.sum()
        for t in range(L):
            marg[b, t] = np.bincount(paths[:, t], weights=w, minlength=S)
        for t in range(L - 1):
            np.add.at(counts[t], (paths[:, t], paths[:, t + 1]), w)
        best[b, :L], best_lj[b] = paths[np.argmax(lw)], top
    return ll, marg, counts, best, best_lj


@pytest.mark.parametrize("backend", ["torch", "scan", "auto"])
@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_time_varying_matches_brute_force(backend, batched, seed):
    log_init, log_trans, log_obs, lengths = _time_varying(seed, 3, 5, 3, batched, zeros=True)
    ll, marg, counts, best, best_lj = _enumerate(log_init, log_trans, log_obs, lengths)
    op = TimeVarying(log_trans)
    post = pgm.forward_backward(log_init, op, log_obs, lengths, backend=backend)
    np.testing.assert_allclose(post.log_likelihood.numpy(), ll, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(post.state_marginals.numpy(), marg, atol=TOL)
    np.testing.assert_allclose(post.transition_counts.numpy()[:4], counts, atol=TOL)
    got = pgm.log_likelihood(log_init, op, log_obs, lengths, backend=backend)
    np.testing.assert_allclose(got.numpy(), ll, rtol=TOL, atol=TOL)
    n = pgm.expected_counts(log_init, op, log_obs, lengths, backend=backend)
    np.testing.assert_allclose(n.transition_counts.numpy(), post.transition_counts.numpy(),
                               atol=TOL)
    paths, log_joint = pgm.viterbi(log_init, op, log_obs, lengths, backend=backend)
    np.testing.assert_array_equal(paths.numpy(), best)
    np.testing.assert_allclose(log_joint.numpy(), best_lj, rtol=TOL, atol=TOL)


def test_time_varying_samples_follow_the_posterior():
    """The empirical pair frequencies of 4000 sampled paths match the exact per-move counts
    (binomial standard error <= 0.5 / sqrt(4000) ~ 0.008; we allow 5 of them)."""
    log_init, log_trans, log_obs, _ = _time_varying(7, 1, 4, 2, False, zeros=False)
    op = TimeVarying(log_trans)
    exact = pgm.forward_backward(log_init, op, log_obs).transition_counts
    paths = pgm.sample_paths(log_init, op, log_obs, num_samples=4000,
                             generator=torch.Generator().manual_seed(0))[:, 0]
    freq = torch.zeros(3, 2, 2, dtype=torch.float64)
    for t in range(3):
        freq[t].index_put_((paths[:, t], paths[:, t + 1]), torch.ones(4000).double(),
                           accumulate=True)
    assert torch.allclose(freq / 4000, exact, atol=0.04)


def test_constant_time_varying_equals_dense():
    log_init, log_trans, log_obs, lengths = random_chain(np.random.default_rng(3), 4, 6, 4,
                                                        sparse=True)
    dense = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    moves = TimeVarying(log_trans.expand(6, 4, 4))
    varying = pgm.forward_backward(log_init, moves, log_obs, lengths)
    assert torch.allclose(varying.log_likelihood, dense.log_likelihood, rtol=TOL, atol=TOL)
    assert torch.allclose(varying.state_marginals, dense.state_marginals, atol=TOL)
    assert torch.allclose(varying.transition_counts.sum(0), dense.transition_counts, atol=TOL)


def test_numba_rejects_time_varying_and_auto_falls_back():
    log_init, log_trans, log_obs, _ = _time_varying(0, 2, 4, 3, False, zeros=False)
    with pytest.raises(ModelError, match="numba.*TimeVarying"):
        pgm.log_likelihood(log_init, TimeVarying(log_trans), log_obs, backend="numba")
    with pytest.raises(ModelError, match="T' >= T - 1"):
        pgm.log_likelihood(log_init, TimeVarying(log_trans[:1]), log_obs)
    with pytest.raises(ModelError, match="backend must be"):
        pgm.log_likelihood(log_init, log_trans[0], log_obs, backend="gpu")


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_scan_agrees_with_sequential_on_structural_zeros(seed, batched):
    rng = np.random.default_rng(seed)
    args = random_chain(rng, 5, 8, 4, sparse=True, batched_trans=batched, missing=0.1)
    ref = pgm.forward_backward(*args, backend="torch")
    got = pgm.forward_backward(*args, backend="scan")
    for x in (got.log_likelihood, got.state_marginals, got.transition_counts):
        assert not torch.isnan(x).any()
    assert torch.allclose(got.log_likelihood, ref.log_likelihood, rtol=TOL, atol=TOL)
    assert torch.allclose(got.state_marginals, ref.state_marginals, atol=TOL)
    assert torch.allclose(got.transition_counts, ref.transition_counts, atol=TOL)
    brute = brute_force_chain(*args)
    np.testing.assert_allclose(got.log_likelihood.numpy(), brute.log_likelihood, rtol=TOL)


def test_scan_on_row_sparse_and_long_chains():
    """Row-sparse transitions (densified for the scan) and T = 300 (9 scan levels)."""
    args = random_chain(np.random.default_rng(11), 3, 300, 5, sparse=True)
    sparse = pgm.RowSparse.from_dense(args[1], fill=float("-inf"))
    ref = pgm.forward_backward(args[0], sparse, *args[2:], backend="numba")
    got = pgm.forward_backward(args[0], sparse, *args[2:], backend="scan")
    assert torch.allclose(got.log_likelihood, ref.log_likelihood, rtol=1e-9)
    assert torch.allclose(got.state_marginals, ref.state_marginals, atol=1e-9)
    assert torch.allclose(got.transition_counts.values, ref.transition_counts.values, atol=1e-8)


def test_scan_hands_impossible_data_to_the_log_space_path():
    log_init = torch.log(torch.tensor([1.0, 0.0], dtype=torch.float64))
    log_trans = torch.log(torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64))
    log_obs = torch.log(torch.tensor([[[1.0, 1.0], [0.0, 1.0]]], dtype=torch.float64))
    with pytest.raises(pgm.ImpossibleData, match="time step 1"):
        pgm.log_likelihood(log_init, log_trans, log_obs, backend="scan")
    got = pgm.log_likelihood(log_init, log_trans, log_obs, impossible="-inf", backend="scan")
    assert torch.isneginf(got).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), T=st.integers(1, 9), S=st.integers(1, 4))
def test_backends_agree(seed, T, S):
    """Every backend gives the same posterior on random chains with zeros and padding."""
    args = random_chain(np.random.default_rng(seed), 3, T, S, sparse=True)
    ref = pgm.forward_backward(*args, backend="torch")
    for name in ("numba", "scan"):
        got = pgm.forward_backward(*args, backend=name)
        assert torch.allclose(got.log_likelihood, ref.log_likelihood, rtol=TOL, atol=TOL)
        assert torch.allclose(got.state_marginals, ref.state_marginals, atol=TOL)
        assert torch.allclose(got.transition_counts, ref.transition_counts, atol=TOL)


def test_choose_transitions_and_evidence():
    assert pgm.choose_transitions(256, 32) == "row_sparse"
    assert pgm.choose_transitions(256, 33) == "dense"
    assert pgm.choose_transitions(255, 1) == "dense"
    symbols = torch.tensor([[0, 1, -1]])
    seen = []

    def table(k):
        seen.append(k)
        return (torch.tensor([[0], [2]]), torch.zeros(2, 1, dtype=torch.float64)) if k >= 1 \
            else None

    ev = pgm.choose_evidence(16, table, symbols)
    assert isinstance(ev, pgm.SparseEvidence) and seen == [2] and ev.shape == (1, 3, 16)
    dense = torch.zeros(1, 3, 16)
    assert pgm.choose_evidence(16, lambda k: None, symbols, dense=lambda: dense) is dense
    assert pgm.choose_evidence(16, lambda k: None, symbols) is None


def test_kernel_warm_up_runs():
    """scripts/setup.sh calls it: every kernel on valid tiny inputs (float32 and float64)."""
    import pgm.kernels

    assert pgm.kernels.warm_up() is None


@pytest.mark.parametrize("backend", ["torch", "scan"])
def test_time_varying_through_the_log_space_fallback(backend):
    """A move potential 800 nats below its matrix's maximum and evidence 900 nats apart send
    trajectories to the log-space path; it must still match brute force."""
    log_init, log_trans, log_obs, lengths = _time_varying(1, 3, 5, 3, True, zeros=True)
    log_trans, log_obs = log_trans.clone(), log_obs.clone()
    log_trans[0, 1, 0, 1] = -800.0
    log_obs[1, 2] = torch.tensor([-900.0, 0.0, -950.0])
    ll, marg, counts, _, _ = _enumerate(log_init, log_trans, log_obs, lengths)
    post = pgm.forward_backward(log_init, TimeVarying(log_trans), log_obs, lengths,
                                backend=backend)
    np.testing.assert_allclose(post.log_likelihood.numpy(), ll, rtol=TOL)
    np.testing.assert_allclose(post.state_marginals.numpy(), marg, atol=TOL)
    np.testing.assert_allclose(post.transition_counts.numpy()[:4], counts, atol=TOL)

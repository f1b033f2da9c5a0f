"""The compiled one-pass helpers for dense evidence (pgm.kernels.dense) against torch's loops and
brute force: the backward pass that keeps only the statistics (counts, initial counts, gamma
written over alpha), the fused shifted exponential and the range check of the evidence."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import pgm
from pgm import kernels
from pgm.potentials import _shifted_exp

try:
    from tests.oracles import brute_force_chain, random_chain, tiny_moves_chain
except ImportError:  # tests/ on sys.path
    from oracles import brute_force_chain, random_chain, tiny_moves_chain

RTOL, ATOL = 1e-12, 1e-12


def _dense(counts):
    return counts.to_dense() if isinstance(counts, pgm.RowSparse) else counts


def _agree(log_init, log_trans, log_obs, lengths, rtol=RTOL, atol=ATOL):
    """numba's forward_backward and expected_counts against torch's forward_backward."""
    ref = pgm.forward_backward(log_init, log_trans, log_obs, lengths, backend="torch")
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths, backend="numba")
    counts = pgm.expected_counts(log_init, log_trans, log_obs, lengths, backend="numba")
    for got in (post, counts):
        np.testing.assert_allclose(got.log_likelihood, ref.log_likelihood, rtol=rtol)
        np.testing.assert_allclose(_dense(got.transition_counts), _dense(ref.transition_counts),
                                   rtol=rtol, atol=atol)
        np.testing.assert_allclose(got.initial_counts, ref.initial_counts, rtol=rtol, atol=atol)
    np.testing.assert_allclose(post.state_marginals, ref.state_marginals, rtol=rtol, atol=atol)
    return post


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("form", ["shared", "batched", "row-sparse"])
def test_one_pass_statistics_equal_torch_loops(seed, form):
    """Structural zeros, -inf evidence, missing rows, garbage padding past mixed lengths."""
    rng = np.random.default_rng(seed)
    log_init, log_trans, log_obs, lengths = random_chain(
        rng, 4, 9, 5, batched_trans=form == "batched", sparse=True, missing=0.2)
    if form == "row-sparse":
        log_trans = pgm.RowSparse.from_dense(log_trans, fill=-np.inf)
    _agree(log_init, log_trans, log_obs, lengths)


@pytest.mark.parametrize("neg_inf_obs", [0.0, 0.9])
def test_long_chains_take_both_pair_paths(neg_inf_obs):
    """Dense evidence keeps every state alive (the pairs go through BLAS in blocks of 256 rows,
    with a remainder); -inf evidence leaves few (the row-by-row outer products)."""
    rng = np.random.default_rng(7)
    log_init, log_trans, log_obs, lengths = random_chain(
        rng, 3, 700, 12, neg_inf_obs=neg_inf_obs, mixed_lengths=False)
    lengths = torch.tensor([700, 433, 300])
    post = _agree(log_init, log_trans, log_obs, lengths, rtol=1e-10, atol=1e-10)
    alive = float((post.state_marginals[:, :300] > 0).double().mean())
    assert (alive > 0.9) if neg_inf_obs == 0.0 else (alive < 0.5)


def test_float32_statistics_match_float64():
    rng = np.random.default_rng(3)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 3, 40, 6, sparse=True)
    ref = pgm.expected_counts(log_init, log_trans, log_obs, lengths)
    got = pgm.expected_counts(log_init.float(), log_trans.float(), log_obs.float(), lengths)
    assert got.transition_counts.dtype == torch.float32
    np.testing.assert_allclose(got.transition_counts.double(), ref.transition_counts,
                               rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(got.log_likelihood, ref.log_likelihood, rtol=1e-5)


@pytest.mark.parametrize("gap", [353.8, 355.0, 368.0])
def test_counts_of_overflowing_weights_are_redone_after_gamma_overwrote_alpha(gap):
    """At gap 353.8 trajectories 0 and 2 have weights ~1e307, beyond finfo.max / (B T S), and
    go to log space while trajectory 1 is rerun on a fresh forward pass (the first pass wrote
    gamma over its alpha); at 355 and 368 the moves underflow and all go to log space."""
    log_init, log_trans, log_obs = tiny_moves_chain(gap)
    bf = brute_force_chain(log_init, log_trans, log_obs)
    for got in (pgm.expected_counts(log_init, log_trans, log_obs),
                pgm.forward_backward(log_init, log_trans, log_obs)):
        np.testing.assert_allclose(got.transition_counts, bf.transition_counts, rtol=1e-9,
                                   atol=1e-11)
        np.testing.assert_allclose(got.initial_counts, bf.initial_counts, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(got.log_likelihood, bf.log_likelihood, rtol=1e-9)


@pytest.mark.parametrize("ruled_out", [0.0, 0.95])
def test_shifted_exp_equals_torch_with_ones_past_the_lengths(ruled_out):
    """Both ways: mostly finite evidence (torch's exp) and mostly -inf (entry by entry)."""
    rng = np.random.default_rng(0)
    x = torch.as_tensor(rng.normal(size=(3, 5, 4)) * 50)
    x[torch.as_tensor(rng.random((3, 5, 4)) < ruled_out)] = -torch.inf
    x[0, 1] = -torch.inf  # an impossible step: shift 0, zeros
    x[1, 2, 1:] = -torch.inf
    lengths = torch.tensor([5, 3, 1])
    emis, shift = kernels.shifted_exp(x, lengths, kernels.step_maxima(x, 1e300))
    mask = torch.arange(5) < lengths[:, None]
    ref, ref_shift = _shifted_exp(torch.where(mask[..., None], x, 0.0), (-1,))
    np.testing.assert_allclose(emis, ref, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(shift, ref_shift[..., 0])
    assert bool((emis[2, 1:] == 1).all()) and bool((emis[0, 1] == 0).all())


@pytest.mark.parametrize("bad, ok", [(float("nan"), False), (float("inf"), False),
                                     (-float("inf"), True), (1e300, False), (-1e3, True)])
def test_the_maxima_pass_accepts_only_minus_inf_and_bounded_entries(bad, ok):
    x = torch.zeros(2, 3, 4, dtype=torch.float64)
    x[1, 2, 3] = bad
    assert (kernels.step_maxima(x, 1e10) is not None) is ok


def test_bad_evidence_is_still_located():
    log_obs = torch.zeros(2, 3, 4, dtype=torch.float64)
    log_obs[1, 2, 0] = float("nan")
    with pytest.raises(pgm.ModelError, match=r"NaN or \+inf at index \(1, 2, 0\)"):
        pgm.expected_counts(torch.zeros(4), torch.zeros(4, 4), log_obs)

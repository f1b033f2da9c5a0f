"""Robustness of :mod:`pgm` and of :func:`inference.em`'s argument checks: malformed arguments
raise :class:`pgm.ModelError` saying what and where, extreme potentials give normalised
posteriors or a ModelError, never a non-finite result."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import inference
import pgm
import pgm.logspace
import pgm.potentials
from inference.em import expected_counts
from models import Demonstrations, ExactObservation, GridWorld, NeighborNoise, PolicyRecognition
from pgm import ImpossibleData, ModelError, RowSparse
from pgm.checks import as_int64, integer

try:  # tests/ is a rootdir package in some layouts, a plain directory on sys.path in others
    from tests.oracles import brute_force_chain, random_chain
except ImportError:  # pragma: no cover
    from oracles import brute_force_chain, random_chain

#: every test runs on each backend (numba, torch) through the ``pgm`` name
pytestmark = pytest.mark.usefixtures("backend")

F64 = torch.float64
INF = math.inf
Z2 = torch.zeros(2, dtype=F64)
Z22 = torch.zeros(2, 2, dtype=F64)
OBS = torch.zeros(1, 3, 2, dtype=F64)


# --------------------------------------------------------------------------- pgm.checks
@pytest.mark.parametrize("value", [True, np.bool_(False), 2.0, "3", None, [1], 2**70, 0])
def test_integer_rejects_non_integers_and_out_of_range(value):
    with pytest.raises(ModelError, match=r"count must be an integer >= 1, got"):
        integer(value, "count", low=1)


def test_integer_accepts_int_like_scalars():
    assert integer(np.int64(3), "n", 0, 5) == 3
    assert integer(torch.tensor(4), "n") == 4
    assert integer(np.array(5), "n", high=5) == 5
    with pytest.raises(ModelError, match=r"outside int64"):
        integer(-(2**64), "n")


def test_as_int64_names_the_first_bad_entry():
    with pytest.raises(ModelError, match=r"x\[1\] \(row 1\) must be an integer, got None"):
        as_int64([1, None], "x", axes=("row",))
    with pytest.raises(ModelError, match=r"x\[0, 1\] must be an integer in 0..3, got 7"):
        as_int64(np.array([[0, 7]], dtype=np.uint64), "x", 0, 3)
    with pytest.raises(ModelError, match=r"x must hold integers, got a torch.bool tensor"):
        as_int64(torch.ones(2, dtype=torch.bool), "x")
    assert as_int64(np.array([1, 2], dtype=np.int32), "x").dtype == torch.int64
    assert as_int64([], "x").shape == (0,)


# --------------------------------------------------------------------------- lengths
@pytest.mark.parametrize("entry, shown", [("3", "'3' (str)"), (None, "None (NoneType)"),
                                          (2**70, "1180591620717411303424 (outside int64)"),
                                          (True, "True (bool)"), (2.0, "2.0 (float)"),
                                          (4, "4")])
@pytest.mark.parametrize("fn", ["forward_backward", "log_likelihood", "viterbi",
                                "sample_paths"])
def test_bad_length_entries_are_named(fn, entry, shown):
    with pytest.raises(ModelError) as info:
        getattr(pgm, fn)(Z2, Z22, torch.zeros(2, 3, 2, dtype=F64), [2, entry])
    message = str(info.value)
    assert f"lengths[1] (trajectory 1) must be an integer in 1..3, got {shown}" in message
    assert "T = 3" in message


def test_lengths_accept_integer_arrays_of_any_width():
    for lengths in ([2, 3], np.array([2, 3], dtype=np.uint8), (np.int64(2), 3),
                    torch.tensor([2, 3], dtype=torch.int32)):
        post = pgm.forward_backward(Z2, Z22, torch.zeros(2, 3, 2, dtype=F64), lengths)
        assert post.state_marginals[0, 2].sum() == 0 and post.state_marginals[1, 2].sum() == 1


def test_lengths_wrong_count_says_shape():
    with pytest.raises(ModelError, match=r"lengths must have shape \(2,\)"):
        pgm.forward_backward(Z2, Z22, torch.zeros(2, 3, 2, dtype=F64), [1, 2, 3])


# --------------------------------------------------------------------------- sample_paths
@pytest.mark.parametrize("bad", [True, False, 2.0, None, 0])
def test_sample_paths_rejects_bool_and_non_int_num_samples(bad):
    with pytest.raises(ModelError, match="num_samples must be an integer >= 1"):
        pgm.sample_paths(Z2, Z22, OBS, num_samples=bad)


def test_sample_paths_accepts_numpy_int_num_samples():
    assert pgm.sample_paths(Z2, Z22, OBS, num_samples=np.int64(3)).shape == (3, 1, 3)


@pytest.mark.parametrize("bad", ["x", 5, np.random.default_rng(0)])
def test_sample_paths_rejects_non_generators(bad):
    with pytest.raises(ModelError, match="generator must be a torch.Generator or None"):
        pgm.sample_paths(Z2, Z22, OBS, generator=bad)


# --------------------------------------------------------------------------- dtypes
@pytest.mark.parametrize("where", ["log_init", "log_trans", "log_obs"])
@pytest.mark.parametrize("container", ["tensor", "numpy"])
def test_complex_potentials_are_refused(where, container):
    args = {"log_init": Z2, "log_trans": Z22, "log_obs": OBS}
    value = args[where].to(torch.complex128) + 1j
    args[where] = value if container == "tensor" else value.numpy()
    for fn in (pgm.forward_backward, pgm.log_likelihood, pgm.viterbi, pgm.sample_paths):
        with pytest.raises(ModelError, match=where):
            fn(**args)


# --------------------------------------------------------------------------- magnitudes
@pytest.mark.parametrize("value", [1e308, -1e308, 1.7e308, -1.7e308])
@pytest.mark.parametrize("where", ["log_init", "log_trans", "log_obs"])
def test_potentials_whose_sums_overflow_are_refused(where, value):
    args = {"log_init": Z2.clone(), "log_trans": Z22.clone(), "log_obs": OBS.clone()}
    args[where].view(-1)[1] = value
    for fn in (pgm.forward_backward, pgm.log_likelihood, pgm.viterbi, pgm.sample_paths):
        with pytest.raises(ModelError, match=rf"{where} at index \(.*\) is .*finfo"):
            fn(**args)


def test_magnitude_bound_scales_with_the_padded_length():
    bound = torch.finfo(F64).max / 8
    for T in (1, 2):
        obs = torch.zeros(1, T, 2, dtype=F64)
        obs[0, 0, 0] = -0.6 * bound  # within max / (8 T) for T = 1 only
        if T == 1:
            assert torch.isfinite(pgm.forward_backward(Z2, Z22, obs).log_likelihood).all()
        else:
            with pytest.raises(ModelError, match=r"T = 2 steps"):
                pgm.forward_backward(Z2, Z22, obs)
    small = torch.zeros(1, 3, 2, dtype=torch.float32)
    small[0, 1, 1] = 2e37  # > float32 max / 24
    with pytest.raises(ModelError, match="float32"):
        pgm.log_likelihood(Z2, Z22, small)


def test_minus_1e300_acts_as_a_zero_probability():
    obs = torch.zeros(1, 5, 2, dtype=F64)
    obs[0, :, 1] = -1e300
    post = pgm.forward_backward(Z2, torch.full((2, 2), -1e300, dtype=F64), obs)
    assert torch.isfinite(post.log_likelihood).all()
    torch.testing.assert_close(post.state_marginals[0, :, 0], torch.ones(5, dtype=F64))


def _check_normalised(post, lengths):
    g = post.state_marginals.double()
    T = g.shape[1]
    valid = torch.arange(T) < lengths[:, None]
    assert torch.isfinite(g).all() and (g >= 0).all()
    torch.testing.assert_close(g.sum(-1)[valid], torch.ones(int(valid.sum()), dtype=F64))
    assert (g.sum(-1)[~valid] == 0).all()
    counts = post.transition_counts
    counts = (counts.to_dense() if isinstance(counts, RowSparse) else counts).double()
    assert torch.isfinite(counts).all() and (counts >= 0).all()
    assert math.isclose(float(counts.sum()), float((lengths - 1).sum()), abs_tol=1e-9)
    assert torch.isfinite(post.log_likelihood).all()


@pytest.mark.parametrize("scale, dtype", [(1e300, F64), (1e15, F64), (1e11, F64),
                                          (1e8, torch.float32)])
@pytest.mark.parametrize("sparse", [False, True], ids=["dense", "sparse"])
def test_potentials_beyond_the_resolution_give_distributions(scale, dtype, sparse):
    """Beyond the dtype's resolution of O(1) differences the log-space marginals are still
    distributions: each step's (pairwise) marginals are normalised on their own."""
    rng = np.random.default_rng(0)
    log_trans = torch.as_tensor(rng.uniform(-1, 1, (3, 3)) * scale, dtype=dtype)
    log_obs = torch.as_tensor(rng.uniform(-1, 1, (2, 4, 3)) * scale, dtype=dtype)
    log_trans[2, 2] = log_obs[0, 1, 1] = scale  # ties of huge potentials
    lengths = torch.tensor([4, 2])
    trans = RowSparse.from_dense(log_trans, fill=-INF) if sparse else log_trans
    _check_normalised(pgm.forward_backward(torch.zeros(3, dtype=dtype), trans, log_obs, lengths),
                      lengths)


def test_padded_steps_with_huge_transition_potentials_give_finite_counts():
    """A log_trans entry > ~709 overflowed exp() on padded steps of the log-space fallback,
    and inf * 0 made NaN counts; the short trajectory's counts are those it has alone."""
    log_init = torch.tensor([0.0, -700.0], dtype=F64)
    log_trans = torch.tensor([[720.0, 0.0], [0.0, 0.0]], dtype=F64)
    log_obs = torch.tensor([[[-700.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
                            [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]], dtype=F64)
    lengths = torch.tensor([2, 3])
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    _check_normalised(post, lengths)
    exact = brute_force_chain(log_init, log_trans, log_obs, lengths)
    np.testing.assert_allclose(post.transition_counts.numpy(), exact.transition_counts,
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(post.state_marginals.numpy(), exact.state_marginals,
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_log_space_posterior_matches_brute_force(seed):
    """The renormalised log-space engine on random chains with padding and -inf entries."""
    rng = np.random.default_rng(seed)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 3, 5, 3)
    chain = pgm.potentials.prepare(log_init, log_trans, log_obs, lengths)
    post = pgm.logspace.log_posterior(chain)
    exact = brute_force_chain(log_init, log_trans, log_obs, lengths)
    np.testing.assert_allclose(post.log_likelihood.numpy(), exact.log_likelihood, rtol=1e-9)
    np.testing.assert_allclose(post.state_marginals.numpy(), exact.state_marginals, atol=1e-10)
    np.testing.assert_allclose(post.transition_counts.numpy(), exact.transition_counts,
                               atol=1e-10)
    np.testing.assert_allclose(post.initial_counts.numpy(), exact.initial_counts, atol=1e-10)


# --------------------------------------------------------------------------- RowSparse
def test_row_sparse_converts_array_likes():
    m = RowSparse([[0, 1], [1, 1]], [[0.5, 0.5], [1.0, 0.0]])
    assert m.index.dtype == torch.int64 and m.values.dtype == F64
    torch.testing.assert_close(m.to_dense(), torch.tensor([[0.5, 0.5], [0.0, 1.0]], dtype=F64))
    n = RowSparse(np.array([[0]], dtype=np.int32), np.zeros((1, 1)))
    assert n.index.dtype == torch.int64
    assert RowSparse(torch.tensor([[0]], dtype=torch.int32), torch.zeros(1, 1)).index.dtype \
        == torch.int64


@pytest.mark.parametrize("index, values, match", [
    ([[0.5]], [[0.0]], r"RowSparse index\[0, 0\] \(row 0, slot 0\) must be an integer"),
    ([["a"]], [[0.0]], r"must be an integer, got 'a'"),
    ([[0]], [["x"]], r"RowSparse values could not be converted"),
    ([[0]], torch.zeros(1, 1, dtype=torch.complex64), r"RowSparse values must be real"),
    ([[0]], [[1j]], r"RowSparse values could not be converted"),
])
def test_row_sparse_rejects_bad_array_likes(index, values, match):
    with pytest.raises(ModelError, match=match):
        RowSparse(index, values)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_row_sparse_products_in_half_precision(dtype):
    """torch's sparse CPU kernels lack float16 / bfloat16: the products run in float32."""
    rng = np.random.default_rng(1)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 2, 4, 3, neg_inf_obs=0.0)
    dense = torch.as_tensor(log_trans)
    sparse = RowSparse.from_dense(dense, fill=-INF)
    obs = torch.as_tensor(log_obs).to(dtype)
    a = pgm.forward_backward(log_init, sparse, obs, lengths)
    b = pgm.forward_backward(log_init, dense, obs, lengths)
    assert a.state_marginals.dtype == dtype
    torch.testing.assert_close(a.state_marginals.float(), b.state_marginals.float(),
                               atol=3e-2, rtol=0)
    torch.testing.assert_close(a.log_likelihood, b.log_likelihood, atol=3e-2, rtol=1e-2)


# --------------------------------------------------------------------------- inference.em
def _tiny():
    env = GridWorld(1, 3)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    return model, Demonstrations([[0, 1, 2]])


@pytest.mark.parametrize("seed", ["a", 1.5, 2**70, 2**63, -1, True, np.float64(2.0)])
def test_em_rejects_bad_seeds(seed):
    model, demos = _tiny()
    with pytest.raises(ModelError, match=r"seed must be an integer in 0..9223372036854775807"):
        inference.em(model, demos, seed=seed)


def test_em_accepts_numpy_and_largest_seeds():
    model, demos = _tiny()
    for seed in (np.int64(3), 2**63 - 1):
        result = inference.em(model, demos, seed=seed, n_restarts=2, soft_iter=2, max_iter=2)
        assert result.seed == seed


@pytest.mark.parametrize("init", ["abc", [None, 0, 0], [[1.0], [0.5, 0.5]]])
def test_em_names_init_when_it_is_not_a_policy(init):
    model, demos = _tiny()
    with pytest.raises(ModelError, match=r"^init must be None, an \(S,\) policy or an \(S, A\)"):
        inference.em(model, demos, init=init)


def test_em_enum_engine_raises_impossible_data_like_the_chain_engine():
    env = GridWorld(1, 3)
    model = PolicyRecognition(env, ExactObservation(env))
    demos = Demonstrations([[0, 1], [0, 2]])
    messages = []
    for engine in ("chain", "enum"):
        with pytest.raises(ImpossibleData, match=r"trajectory 1 .*time step 1") as info:
            inference.em(model, demos, max_iter=3, engine=engine)
        messages.append(str(info.value))
    assert messages[0] == messages[1]


def test_enum_underflow_is_not_reported_as_impossible_data(monkeypatch):
    """Should TraceEnum give -inf where the chain engine finds the data possible, the error
    says so instead of claiming the data impossible."""
    model, demos = _tiny()
    monkeypatch.setattr(pgm.enum, "log_likelihood",
                        lambda *args, **kwargs: torch.tensor(-INF, dtype=F64))
    with pytest.raises(ModelError, match="underflowed") as info:
        expected_counts(model, demos, torch.tensor([1, 1, 1]), "enum")
    assert not isinstance(info.value, ImpossibleData)

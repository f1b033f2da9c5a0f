"""Tests of the functional chain engine :mod:`pgm.chain`.

Oracles: published reference values (Wikipedia's umbrella and rainy/sunny examples), brute-force
enumeration of every path (``tests/oracles.py``), hmmlearn's ``CategoricalHMM`` and a plain
differentiable log-space forward pass (gradient identities).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import pgm
from pgm import ModelError

try:  # tests/ is a rootdir package in some layouts, a plain directory on sys.path in others
    from tests.oracles import (
        brute_force_chain,
        path_log_weight,
        random_chain,
        tiny_moves_chain,
        torch_log_forward,
    )
except ImportError:  # pragma: no cover
    from oracles import (
        brute_force_chain,
        path_log_weight,
        random_chain,
        tiny_moves_chain,
        torch_log_forward,
    )

#: every test runs on each backend (numba, torch, scan) through the ``pgm`` name
pytestmark = pytest.mark.usefixtures("any_backend")

F64 = torch.float64
INF = math.inf
RTOL = 1e-9
ATOL = 1e-11


def t64(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64), dtype=F64)


def close(actual, expected, *, rtol=RTOL, atol=ATOL, msg=""):
    actual = actual.detach().cpu().numpy() if hasattr(actual, "detach") else np.asarray(actual)
    np.testing.assert_allclose(actual, np.asarray(expected), rtol=rtol, atol=atol, err_msg=msg)


def valid_mask(lengths, T):
    return torch.arange(T)[None, :] < torch.as_tensor(lengths)[:, None]


# --------------------------------------------------------------------------- reference values


UMBRELLA = dict(
    log_init=t64([0.5, 0.5]).log(),
    log_trans=t64([[0.7, 0.3], [0.3, 0.7]]).log(),
    log_obs=t64([[[0.9, 0.2], [0.9, 0.2], [0.1, 0.8], [0.9, 0.2], [0.9, 0.2]]]).log(),
)


def rainy_sunny():
    emission = np.array([[0.1, 0.4, 0.5], [0.6, 0.3, 0.1]])
    y = [0, 1, 2]
    return dict(log_init=t64([0.6, 0.4]).log(), log_trans=t64([[0.7, 0.3], [0.4, 0.6]]).log(),
                log_obs=t64(emission[:, y].T[None]).log())


def test_umbrella_reference_values():
    post = pgm.forward_backward(**UMBRELLA)
    close(post.log_likelihood, [-3.372502044], rtol=0, atol=1e-9)
    close(pgm.log_likelihood(**UMBRELLA), [-3.372502044], rtol=0, atol=1e-9)
    close(post.state_marginals[0, 0], [0.8673, 0.1327], rtol=0, atol=5e-5)
    close(post.initial_counts, [0.8673, 0.1327], rtol=0, atol=5e-5)
    paths, log_joint = pgm.viterbi(**UMBRELLA)
    assert paths.tolist() == [[0, 0, 1, 0, 0]]
    close(log_joint, [-4.459028], rtol=0, atol=1e-6)


def test_rainy_sunny_reference_values():
    kw = rainy_sunny()
    post = pgm.forward_backward(**kw)
    close(post.log_likelihood, [-3.3928721329], rtol=0, atol=1e-9)
    paths, log_joint = pgm.viterbi(**kw)
    assert paths.tolist() == [[1, 0, 0]]
    close(log_joint, [-4.3095199439], rtol=0, atol=1e-9)


def test_outputs_are_float64_with_documented_shapes():
    log_init, log_trans, log_obs, lengths = random_chain(np.random.default_rng(0), 3, 4, 2)
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    assert post.log_likelihood.shape == (3,) and post.log_likelihood.dtype == F64
    assert post.state_marginals.shape == (3, 4, 2) and post.state_marginals.dtype == F64
    assert post.transition_counts.shape == (2, 2) and post.initial_counts.shape == (2,)
    paths, log_joint = pgm.viterbi(log_init, log_trans, log_obs, lengths)
    assert paths.shape == (3, 4) and paths.dtype == torch.int64 and log_joint.dtype == F64
    samples = pgm.sample_paths(log_init, log_trans, log_obs, lengths, num_samples=5)
    assert samples.shape == (5, 3, 4) and samples.dtype == torch.int64


def test_accepts_numpy_and_lists():
    kw = {k: v.numpy() for k, v in UMBRELLA.items()}
    close(pgm.log_likelihood(**kw), [-3.372502044], rtol=0, atol=1e-9)
    kw = {k: v.tolist() for k, v in UMBRELLA.items()}
    close(pgm.log_likelihood(**kw, lengths=[5]), [-3.372502044], rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- brute force


CONFIGS = {
    "shared": dict(),
    "batched_trans": dict(batched_trans=True),
    "sparse": dict(sparse=True),
    "sparse_batched": dict(sparse=True, batched_trans=True, batched_init=True),
    "batched_init": dict(batched_init=True),
    "missing": dict(missing=0.4, sparse=True),
    "full_length": dict(mixed_lengths=False, neg_inf_obs=0.0),
    "many_neg_inf": dict(neg_inf_obs=0.5, sparse=True, batched_trans=True),
}


def _dims(rng):
    S = int(rng.integers(1, 4))
    T = int(rng.integers(1, {1: 8, 2: 8, 3: 6}[S]))
    B = int(rng.integers(1, 5))
    return B, T, S


def _unnormalise(rng, log_init, log_trans, log_obs):
    """Potentials off by constants: per-matrix, per-(trajectory, step) offsets of up to +-500."""
    log_init = log_init + float(rng.uniform(-3, 3))
    log_trans = log_trans + float(rng.uniform(-3, 3))
    B, T, _ = log_obs.shape
    log_obs = log_obs + t64(rng.choice([-500.0, 0.0, 500.0], size=(B, T, 1))
                            + rng.uniform(-1, 1, size=(B, T, 1)))
    return log_init, log_trans, log_obs


def compare_with_brute_force(log_init, log_trans, log_obs, lengths, msg=""):
    ref = brute_force_chain(log_init, log_trans, log_obs, lengths)
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    close(post.log_likelihood, ref.log_likelihood, msg=msg + " log_likelihood")
    close(pgm.log_likelihood(log_init, log_trans, log_obs, lengths), ref.log_likelihood,
          msg=msg + " log_likelihood()")
    close(post.state_marginals, ref.state_marginals, msg=msg + " marginals")
    close(post.transition_counts, ref.transition_counts, msg=msg + " transition_counts")
    close(post.initial_counts, ref.initial_counts, msg=msg + " initial_counts")
    paths, log_joint = pgm.viterbi(log_init, log_trans, log_obs, lengths)
    close(log_joint, ref.viterbi_log_joint, msg=msg + " viterbi log_joint")
    T = log_obs.shape[1]
    assert torch.equal(paths < 0, ~valid_mask(lengths, T)), msg + " viterbi padding"
    for b in range(log_obs.shape[0]):
        # the returned path attains the maximum even among ties
        w = path_log_weight(log_init, log_trans, log_obs, lengths, b, paths[b].tolist())
        close(w, ref.viterbi_log_joint[b], msg=f"{msg} viterbi path weight b={b}")
        if ref.viterbi_unique[b]:
            assert paths[b].tolist() == ref.viterbi_paths[b].tolist(), f"{msg} viterbi b={b}"


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("unnormalised", [False, True], ids=["normalised", "unnormalised"])
def test_engine_matches_brute_force(name, unnormalised):
    for seed in range(25):
        rng = np.random.default_rng([seed, len(name), int(unnormalised)])
        B, T, S = _dims(rng)
        log_init, log_trans, log_obs, lengths = random_chain(rng, B, T, S, **CONFIGS[name])
        if unnormalised:
            log_init, log_trans, log_obs = _unnormalise(rng, log_init, log_trans, log_obs)
        compare_with_brute_force(log_init, log_trans, log_obs, lengths,
                                 msg=f"{name} seed={seed} B,T,S={B, T, S}")


def test_lengths_default_to_T_and_padding_is_ignored():
    rng = np.random.default_rng(5)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 3, 5, 3, mixed_lengths=False)
    a = pgm.forward_backward(log_init, log_trans, log_obs)
    b = pgm.forward_backward(log_init, log_trans, log_obs, torch.full((3,), 5))
    assert torch.equal(a.log_likelihood, b.log_likelihood)
    # cut trajectory 1 to length 2: padding filled with -inf must be ignored
    padded = log_obs.clone()
    padded[1, 2:] = -INF
    lengths = torch.tensor([5, 2, 5])
    post = pgm.forward_backward(log_init, log_trans, padded, lengths)
    short = pgm.forward_backward(log_init, log_trans, log_obs[1:2, :2])
    close(post.log_likelihood[1], short.log_likelihood[0])
    close(post.state_marginals[1, :2], short.state_marginals[0])
    assert torch.all(post.state_marginals[1, 2:] == 0)
    close(post.log_likelihood[[0, 2]], a.log_likelihood[[0, 2]])


# --------------------------------------------------------------------------- sampling


def _sample_instance(seed, **kw):
    rng = np.random.default_rng(seed)
    return random_chain(rng, 3, 4, 3, **kw)


def _chi_square_ok(counts: dict, probs: dict, n: int) -> tuple[bool, str]:
    """Pearson chi-square goodness of fit, merging bins with expected count < 5."""
    assert set(counts) <= set(probs), "sampled a path of zero posterior probability"
    obs, exp, rest_o, rest_e = [], [], 0.0, 0.0
    for path, p in probs.items():
        e = n * p
        if e < 5:
            rest_o, rest_e = rest_o + counts.get(path, 0), rest_e + e
        else:
            obs.append(counts.get(path, 0))
            exp.append(e)
    if rest_e > 0:
        obs.append(rest_o)
        exp.append(rest_e)
    obs, exp = np.array(obs, dtype=float), np.array(exp)
    stat = float(((obs - exp) ** 2 / exp).sum())
    df = max(len(exp) - 1, 1)
    # very loose upper quantile (about 5 standard deviations above the mean)
    limit = df + 5 * math.sqrt(2 * df) + 5
    return stat < limit, f"chi2 = {stat:.1f} with df = {df} (limit {limit:.1f})"


@pytest.mark.parametrize("kw", [dict(), dict(sparse=True, batched_trans=True, batched_init=True),
                                dict(missing=0.5, neg_inf_obs=0.4)],
                         ids=["dense", "sparse_batched", "missing"])
def test_sample_frequencies_match_exact_path_distribution(kw):
    log_init, log_trans, log_obs, lengths = _sample_instance(11, **kw)
    ref = brute_force_chain(log_init, log_trans, log_obs, lengths)
    n = 20000
    gen = torch.Generator().manual_seed(1234)
    samples = pgm.sample_paths(log_init, log_trans, log_obs, lengths, num_samples=n,
                               generator=gen)
    assert samples.shape == (n, 3, 4)
    mask = valid_mask(lengths, 4)
    assert torch.all(samples[:, ~mask] == -1)
    assert torch.all((samples[:, mask] >= 0) & (samples[:, mask] < 3))
    for b in range(3):
        L = int(lengths[b])
        uniq, cnt = torch.unique(samples[:, b, :L], dim=0, return_counts=True)
        counts = {tuple(u.tolist()): int(c) for u, c in zip(uniq, cnt, strict=True)}
        ok, why = _chi_square_ok(counts, ref.path_probs[b], n)
        assert ok, f"trajectory {b}: {why}"
        tv = 0.5 * sum(abs(counts.get(p, 0) / n - q) for p, q in ref.path_probs[b].items())
        assert tv < 0.03, f"trajectory {b}: total variation {tv:.4f}"
        # per-step marginal frequencies against the exact marginals
        freq = torch.nn.functional.one_hot(samples[:, b, :L], 3).double().mean(0)
        close(freq, ref.state_marginals[b, :L], rtol=0, atol=0.02)


def test_sampling_is_reproducible_with_a_seeded_generator():
    log_init, log_trans, log_obs, lengths = _sample_instance(3, sparse=True)

    def draw(seed):
        return pgm.sample_paths(log_init, log_trans, log_obs, lengths, num_samples=200,
                                generator=torch.Generator().manual_seed(seed))

    assert torch.equal(draw(7), draw(7))
    assert not torch.equal(draw(7), draw(8))
    one = pgm.sample_paths(log_init, log_trans, log_obs, lengths)  # default num_samples=1
    assert one.shape == (1, 3, 4)


def test_sample_paths_rejects_bad_num_samples():
    for bad in (0, -1, 2.0, "3"):
        with pytest.raises(ModelError, match="num_samples"):
            pgm.sample_paths(**UMBRELLA, num_samples=bad)


# --------------------------------------------------------------------------- hmmlearn


def _hmmlearn_instance(rng, S, K, lengths):
    startprob = rng.dirichlet(np.ones(S))
    transmat = rng.dirichlet(np.ones(S), size=S)
    emission = rng.dirichlet(np.ones(K), size=S)
    ys = [rng.integers(0, K, size=L) for L in lengths]
    return startprob, transmat, emission, ys


@pytest.mark.parametrize("implementation", ["log", "scaling"])
@pytest.mark.parametrize("seed", range(4))
def test_matches_hmmlearn(seed, implementation):
    hmm = pytest.importorskip("hmmlearn.hmm")
    rng = np.random.default_rng([seed, 77])
    S, K = int(rng.integers(2, 5)), int(rng.integers(2, 6))
    lengths = [int(x) for x in rng.integers(1, 40, size=5)] + [1]
    startprob, transmat, emission, ys = _hmmlearn_instance(rng, S, K, lengths)

    model = hmm.CategoricalHMM(n_components=S, n_features=K, init_params="", params="",
                               implementation=implementation)
    model.startprob_, model.transmat_, model.emissionprob_ = startprob, transmat, emission
    X = np.concatenate(ys)[:, None]

    B, T = len(lengths), max(lengths)
    log_obs = np.zeros((B, T, S))
    for b, y in enumerate(ys):
        log_obs[b, : len(y)] = np.log(emission[:, y].T)
    args = (t64(np.log(startprob)), t64(np.log(transmat)), t64(log_obs), torch.tensor(lengths))

    post = pgm.forward_backward(*args)
    close(post.log_likelihood.sum(), model.score(X, lengths))
    for b, y in enumerate(ys):
        close(post.log_likelihood[b], model.score(y[:, None]))
    logprob, posteriors = model.score_samples(X, lengths)
    close(post.log_likelihood.sum(), logprob)
    mask = valid_mask(lengths, T)
    close(post.state_marginals[mask], posteriors, atol=1e-10)
    close(post.state_marginals[mask], model.predict_proba(X, lengths), atol=1e-10)

    paths, log_joint = pgm.viterbi(*args)
    vit_logprob, vit_path = model.decode(X, lengths, algorithm="viterbi")
    close(log_joint.sum(), vit_logprob)
    # exact ties happen (the same factors in another order), so where the paths differ both
    # must attain the maximum
    starts = np.cumsum([0] + lengths)
    for b, L in enumerate(lengths):
        ours, theirs = paths[b, :L].tolist(), vit_path[starts[b]:starts[b + 1]].tolist()
        close(path_log_weight(*args, b, ours), log_joint[b])
        if ours != theirs:
            close(path_log_weight(*args, b, theirs), log_joint[b])


def test_long_chain_against_hmmlearn():
    """T = 100000, S = 4: no underflow, log-likelihood equals hmmlearn's, marginals normalised."""
    hmm = pytest.importorskip("hmmlearn.hmm")
    rng = np.random.default_rng(2024)
    S, K, T = 4, 5, 100_000
    startprob, transmat, emission, (y,) = _hmmlearn_instance(rng, S, K, [T])
    model = hmm.CategoricalHMM(n_components=S, n_features=K, init_params="", params="",
                               implementation="scaling")
    model.startprob_, model.transmat_, model.emissionprob_ = startprob, transmat, emission
    ref_loglik, ref_post = model.score_samples(y[:, None])

    log_obs = t64(np.log(emission[:, y].T)[None])
    post = pgm.forward_backward(t64(np.log(startprob)), t64(np.log(transmat)), log_obs)
    assert ref_loglik < -1e4  # far below float64's exp range: scaling is needed
    close(post.log_likelihood, [ref_loglik])
    close(post.state_marginals.sum(-1), np.ones((1, T)), rtol=0, atol=1e-12)
    close(post.state_marginals[0], ref_post, rtol=0, atol=1e-8)
    close(post.transition_counts.sum(), T - 1, rtol=1e-12)


# --------------------------------------------------------------------------- properties


@st.composite
def chains(draw, max_states=3):
    seed = draw(st.integers(0, 2**32 - 1))
    S = draw(st.integers(1, max_states))
    T = draw(st.integers(1, 7))
    B = draw(st.integers(1, 4))
    kw = dict(batched_trans=draw(st.booleans()), sparse=draw(st.booleans()),
              batched_init=draw(st.booleans()), missing=draw(st.sampled_from([0.0, 0.3])))
    return random_chain(np.random.default_rng(seed), B, T, S, **kw)


@settings(max_examples=50, deadline=None)
@given(chains())
def test_marginal_and_count_consistency(chain):
    log_init, log_trans, log_obs, lengths = chain
    B, T, S = log_obs.shape
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    gamma = post.state_marginals
    mask = valid_mask(lengths, T)
    assert torch.all(gamma >= 0)
    close(gamma.sum(-1)[mask], np.ones(int(mask.sum())), rtol=0, atol=1e-12)
    assert torch.all(gamma[~mask] == 0)
    close(post.transition_counts.sum(), float((lengths - 1).sum()), rtol=0, atol=1e-10)
    assert torch.all(post.transition_counts >= 0)
    before = valid_mask(lengths - 1, T)  # t < L - 1: steps with a successor
    close(post.transition_counts.sum(1), (gamma * before[..., None]).sum((0, 1)), atol=1e-12)
    close(post.transition_counts.sum(0), gamma[:, 1:].sum((0, 1)), atol=1e-12)
    close(post.initial_counts.sum(), B, rtol=0, atol=1e-12)
    close(post.initial_counts, gamma[:, 0].sum(0), rtol=0, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(chains(), st.booleans())
def test_gradient_identities(chain, unnormalised):
    """d log p / d log_trans = transition counts, d / d log_init = initial counts,
    d / d log_obs = marginals, with autograd through a plain log-space forward pass."""
    log_init, log_trans, log_obs, lengths = chain
    if unnormalised:
        rng = np.random.default_rng(int(lengths.sum()))
        log_init, log_trans, log_obs = _unnormalise(rng, log_init, log_trans, log_obs)
        # and make rows of the transition potentials unnormalised too
        log_trans = log_trans + t64(rng.uniform(-2, 2, size=log_trans.shape[:-1] + (1,)))
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    li, lt, lo = (x.clone().requires_grad_(True) for x in (log_init, log_trans, log_obs))
    ref = torch_log_forward(li, lt, lo, lengths)
    close(post.log_likelihood, ref.detach())
    g_init, g_trans, g_obs = torch.autograd.grad(ref.sum(), (li, lt, lo), allow_unused=True,
                                                 materialize_grads=True)  # T = 1: no trans
    if g_trans.dim() == 3:
        g_trans = g_trans.sum(0)
    if g_init.dim() == 2:
        g_init = g_init.sum(0)
    close(post.transition_counts, g_trans, atol=1e-10)
    close(post.initial_counts, g_init, atol=1e-10)
    close(post.state_marginals, g_obs, atol=1e-10)


def test_gradient_identity_by_finite_differences():
    """Central differences of pgm.log_likelihood in unnormalised log_trans potentials."""
    rng = np.random.default_rng(9)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 3, 5, 3, neg_inf_obs=0.0)
    log_trans = log_trans + t64(rng.normal(size=(3, 3)))
    counts = pgm.forward_backward(log_init, log_trans, log_obs, lengths).transition_counts
    h = 1e-5
    fd = torch.zeros(3, 3, dtype=F64)
    for i in range(3):
        for j in range(3):
            up, down = log_trans.clone(), log_trans.clone()
            up[i, j] += h
            down[i, j] -= h
            fd[i, j] = (pgm.log_likelihood(log_init, up, log_obs, lengths).sum()
                        - pgm.log_likelihood(log_init, down, log_obs, lengths).sum()) / (2 * h)
    close(counts, fd, rtol=1e-6, atol=1e-8)


@settings(max_examples=50, deadline=None)
@given(chains(), st.integers(0, 3), st.integers(0, 6), st.floats(-300, 300))
def test_log_likelihood_shifts_with_a_per_step_constant(chain, b, t, c):
    log_init, log_trans, log_obs, lengths = chain
    B, T, _ = log_obs.shape
    b, t = b % B, t % T
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    shifted = log_obs.clone()
    shifted[b, t] += c
    moved = pgm.forward_backward(log_init, log_trans, shifted, lengths)
    expected = post.log_likelihood.clone()
    if t < int(lengths[b]):
        expected[b] += c
    close(moved.log_likelihood, expected, rtol=1e-12, atol=1e-9)
    close(moved.state_marginals, post.state_marginals, rtol=1e-9, atol=1e-12)
    close(moved.transition_counts, post.transition_counts, rtol=1e-9, atol=1e-12)
    assert torch.equal(pgm.viterbi(log_init, log_trans, shifted, lengths)[0],
                       pgm.viterbi(log_init, log_trans, log_obs, lengths)[0])


# --------------------------------------------------------------------------- edge cases


def test_single_step_has_no_transitions():
    rng = np.random.default_rng(1)
    log_init, log_trans, log_obs, lengths = random_chain(rng, 4, 1, 3, sparse=True)
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    assert torch.all(post.transition_counts == 0)
    joint = log_init + log_obs[:, 0]
    close(post.log_likelihood, torch.logsumexp(joint, -1))
    close(post.state_marginals[:, 0], torch.softmax(joint, -1))
    paths, log_joint = pgm.viterbi(log_init, log_trans, log_obs, lengths)
    assert paths[:, 0].tolist() == joint.argmax(-1).tolist()
    close(log_joint, joint.max(-1).values)


def test_all_missing_trajectory_gives_the_prior_predictive():
    rng = np.random.default_rng(4)
    log_init, log_trans, log_obs, _ = random_chain(rng, 2, 6, 3, sparse=True, batched_init=True)
    log_obs[1] = 0.0  # trajectory 1: nothing observed
    lengths = torch.tensor([6, 5])
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    close(post.log_likelihood[1], 0.0, atol=1e-12)
    p = log_init[1].exp()
    P = log_trans.exp()
    for t in range(5):
        close(post.state_marginals[1, t], p, atol=1e-12)
        p = p @ P
    assert torch.all(post.state_marginals[1, 5] == 0)
    ref = brute_force_chain(log_init, log_trans, log_obs, lengths)
    close(post.transition_counts, ref.transition_counts)


def test_single_state():
    B, T = 3, 6
    log_obs = t64(np.random.default_rng(2).normal(size=(B, T, 1)))
    lengths = torch.tensor([6, 1, 3])
    log_init, log_trans = t64([-0.3]), t64([[-0.7]])  # unnormalised potentials
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    mask = valid_mask(lengths, T)
    expected = (-0.3 + (log_obs[..., 0] * mask).sum(-1) - 0.7 * (lengths - 1).double())
    close(post.log_likelihood, expected)
    close(post.state_marginals[..., 0], mask.double())
    close(post.transition_counts, [[float((lengths - 1).sum())]])
    close(post.initial_counts, [float(B)])
    paths, log_joint = pgm.viterbi(log_init, log_trans, log_obs, lengths)
    assert torch.equal(paths, torch.where(mask, 0, -1))
    close(log_joint, expected)
    samples = pgm.sample_paths(log_init, log_trans, log_obs, lengths, num_samples=4)
    assert torch.equal(samples, torch.where(mask, 0, -1).expand(4, B, T))


def test_deterministic_permutation_transitions():
    S, T = 4, 7
    perm = [2, 0, 3, 1]
    log_trans = torch.full((S, S), -INF, dtype=F64)
    log_trans[range(S), perm] = 0.0
    log_obs = t64(np.random.default_rng(3).normal(size=(2, T, S)))
    lengths = torch.tensor([7, 4])
    # known start: every posterior quantity is the one deterministic path
    log_init = t64([-INF, 0.0, -INF, -INF])
    path = [1]
    for _ in range(T - 1):
        path.append(perm[path[-1]])
    post = pgm.forward_backward(log_init, log_trans, log_obs, lengths)
    for b, L in enumerate(lengths.tolist()):
        close(post.state_marginals[b, :L], torch.eye(S, dtype=F64)[path[:L]])
        close(post.log_likelihood[b], log_obs[b, range(L), path[:L]].sum())
    paths, _ = pgm.viterbi(log_init, log_trans, log_obs, lengths)
    assert paths[0].tolist() == path and paths[1].tolist() == path[:4] + [-1] * 3
    samples = pgm.sample_paths(log_init, log_trans, log_obs, lengths, num_samples=50)
    assert torch.equal(samples, paths.expand(50, 2, T))
    # uncertain start: four possible paths, compare with brute force
    compare_with_brute_force(t64([0.1, 0.2, 0.3, 0.4]).log(), log_trans, log_obs, lengths)


def _impossible_batch():
    """Trajectory 1 is impossible at time step 2 (0-based); trajectory 2 only in its padding."""
    log_init = t64([0.5, 0.5]).log()
    log_trans = t64([[0.0, -INF], [-INF, 0.0]])  # stay where you are
    log_obs = torch.zeros(3, 4, 2, dtype=F64)
    log_obs[1, 0] = t64([0.0, -INF])  # state 0 ...
    log_obs[1, 2] = t64([-INF, 0.0])  # ... cannot become state 1
    log_obs[1, 3] = t64([0.0, -INF])
    log_obs[2, 0] = t64([0.0, -INF])
    log_obs[2, 2:] = -INF  # past trajectory 2's length: ignored
    lengths = torch.tensor([4, 4, 2])
    return log_init, log_trans, log_obs, lengths


@pytest.mark.parametrize("fn", ["forward_backward", "log_likelihood", "viterbi", "sample_paths"])
def test_impossible_sequence_names_trajectory_and_step(fn):
    args = _impossible_batch()
    with pytest.raises(ModelError, match=r"trajectory 1 .*time step 2\b"):
        getattr(pgm, fn)(*args)
    # without trajectory 1 the batch is fine
    keep = [0, 2]
    ok = (args[0], args[1], args[2][keep], args[3][keep])
    getattr(pgm, fn)(*ok)


def test_impossible_first_step_and_value_error_subclass():
    log_init = t64([0.0, -INF])
    log_obs = t64([[[0.0, 0.0]], [[-INF, 0.0]]])
    with pytest.raises(ValueError, match=r"trajectory 1 .*time step 0\b"):
        pgm.log_likelihood(log_init, t64([[0.5, 0.5], [0.5, 0.5]]).log(), log_obs)
    assert issubclass(ModelError, ValueError)


BAD_SHAPES = {
    "obs_2d": (t64([0.0, 0.0]), torch.zeros(2, 2, dtype=F64), torch.zeros(4, 2, dtype=F64)),
    "obs_4d": (t64([0.0, 0.0]), torch.zeros(2, 2, dtype=F64), torch.zeros(1, 4, 2, 1)),
    "empty": (t64([0.0, 0.0]), torch.zeros(2, 2, dtype=F64), torch.zeros(1, 0, 2)),
    "init_len": (t64([0.0, 0.0, 0.0]), torch.zeros(2, 2, dtype=F64), torch.zeros(3, 4, 2)),
    "init_batch": (torch.zeros(2, 2), torch.zeros(2, 2, dtype=F64), torch.zeros(3, 4, 2)),
    "trans_square": (t64([0.0, 0.0]), torch.zeros(2, 3, dtype=F64), torch.zeros(3, 4, 2)),
    "trans_batch": (t64([0.0, 0.0]), torch.zeros(2, 2, 2, dtype=F64), torch.zeros(3, 4, 2)),
}


@pytest.mark.parametrize("case", sorted(BAD_SHAPES))
@pytest.mark.parametrize("fn", ["forward_backward", "viterbi", "sample_paths"])
def test_bad_shapes_raise_model_error(case, fn):
    with pytest.raises(ModelError):
        getattr(pgm, fn)(*BAD_SHAPES[case])


@pytest.mark.parametrize("lengths", [[4, 4], [4, 4, 4, 4], [0, 4, 4], [4, 5, 4], [4.0, 4.0, 4.0],
                                     [[4, 4, 4]]])
def test_bad_lengths_raise_model_error(lengths):
    with pytest.raises(ModelError, match="lengths"):
        pgm.forward_backward(t64([0.0, 0.0]), torch.zeros(2, 2, dtype=F64),
                             torch.zeros(3, 4, 2, dtype=F64), torch.tensor(lengths))


@pytest.mark.parametrize("where", ["log_init", "log_trans", "log_obs"])
@pytest.mark.parametrize("value", [math.nan, INF], ids=["nan", "inf"])
@pytest.mark.parametrize("fn", ["forward_backward", "log_likelihood", "viterbi", "sample_paths"])
def test_nan_and_plus_inf_raise_model_error(where, value, fn):
    kw = {k: v.clone() for k, v in UMBRELLA.items()}
    kw[where].view(-1)[1] = value
    with pytest.raises(ModelError, match=where):
        getattr(pgm, fn)(**kw)


# --------------------------------------------------------------------------- known limitation


def _rare_forced_state(gap):
    """p(s_1 = 1) = exp(-gap) and then step 2 forces state 1 under sticky transitions.

    log p(y) = -gap exactly and every posterior marginal puts mass one on state 1; a log-space
    engine gets this for any gap, a scaled probability-space one must keep exp(-gap) > 0.
    """
    log_init = t64([0.0, -gap])
    log_trans = t64([[0.0, -INF], [-INF, 0.0]])
    log_obs = t64([[[0.0, 0.0], [-INF, 0.0]]])
    return log_init, log_trans, log_obs


def test_rare_forced_state_moderate_gap():
    post = pgm.forward_backward(*_rare_forced_state(700.0))
    close(post.log_likelihood, [-700.0])
    close(post.state_marginals, [[[0.0, 1.0], [0.0, 1.0]]])


def test_rare_forced_state_gap_720_marginals():
    post = pgm.forward_backward(*_rare_forced_state(720.0))
    close(post.log_likelihood, [-720.0])
    close(post.state_marginals, [[[0.0, 1.0], [0.0, 1.0]]])
    close(post.transition_counts, [[0.0, 0.0], [0.0, 1.0]])
    close(pgm.log_likelihood(*_rare_forced_state(720.0)), [-720.0])


def test_rare_forced_state_gap_800_is_possible():
    args = _rare_forced_state(800.0)
    _, log_joint = pgm.viterbi(*args)
    close(log_joint, [-800.0])  # passes: the sequence is possible
    close(pgm.log_likelihood(*args), [-800.0])
    post = pgm.forward_backward(*args)
    close(post.state_marginals, [[[0.0, 1.0], [0.0, 1.0]]])
    samples = pgm.sample_paths(*args, num_samples=5, generator=torch.Generator().manual_seed(0))
    assert (samples == 1).all()


@pytest.mark.parametrize("gap", [355.0, 368.0])
def test_overflowing_pairwise_weights_are_redone_in_log_space(gap):
    """Normalisers ~e^-gap are safe, but the scaled weight of a move of probability e^-2 gap is
    ~1 / (c_t c_t+1): 1e308 (inf once multiplied out) at 355, beyond float64 at 368 (found by
    the fuzzer as inf / NaN counts)."""
    log_init, log_trans, log_obs = tiny_moves_chain(gap)
    post = pgm.forward_backward(log_init, log_trans, log_obs)
    bf = brute_force_chain(log_init, log_trans, log_obs)
    np.testing.assert_allclose(post.transition_counts.numpy(), bf.transition_counts,
                               rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(post.state_marginals.numpy(), bf.state_marginals, rtol=RTOL,
                               atol=ATOL)
    np.testing.assert_allclose(post.log_likelihood.numpy(), bf.log_likelihood, rtol=RTOL)


def test_log_space_fallback_mixes_with_fast_rows():
    """One trajectory needs the log-space fallback, the other does not: both stay exact."""
    log_init, log_trans, log_obs = _rare_forced_state(800.0)
    easy = t64([[[0.0, -1.0], [-2.0, 0.0]]])
    post = pgm.forward_backward(log_init, log_trans, torch.cat([easy, log_obs]))
    alone = pgm.forward_backward(log_init, log_trans, easy)
    close(post.log_likelihood, [float(alone.log_likelihood[0]), -800.0])
    close(post.transition_counts, alone.transition_counts + t64([[0.0, 0.0], [0.0, 1.0]]))

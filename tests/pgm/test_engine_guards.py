"""Engine guards and accuracy fixes (issue 9 item 11, issue 10 items 8-9): inputs that require
grad, sample counts too large to hold, float64 accumulation of Viterbi scores and of the sparse
evidence pass's log normalisers."""

from __future__ import annotations

import math

import pytest
import torch

import pgm
from pgm.paths import MAX_SAMPLED_ENTRIES

pytestmark = pytest.mark.usefixtures("torch_single_thread")  # long loops of small torch ops


def _chain(B=2, T=6, S=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    log_init = torch.rand(S, generator=g, dtype=torch.float64).log_softmax(0)
    log_trans = torch.rand(S, S, generator=g, dtype=torch.float64).log_softmax(1)
    log_obs = torch.randn(B, T, S, generator=g, dtype=torch.float64)
    return log_init, log_trans, log_obs


def test_inputs_that_require_grad_give_gradients_equal_to_the_marginals():
    log_init, log_trans, log_obs = _chain()
    x = log_obs.clone().requires_grad_()
    ll = pgm.log_likelihood(log_init, log_trans, x)
    (grad,) = torch.autograd.grad(ll.sum(), x)
    post = pgm.forward_backward(log_init, log_trans, log_obs)  # compiled loops, no grad
    assert torch.allclose(grad, post.state_marginals, rtol=0, atol=1e-12)
    assert torch.allclose(pgm.forward_backward(log_init, log_trans, x).log_likelihood,
                          post.log_likelihood, rtol=1e-13, atol=0)


def test_sample_paths_refuses_more_entries_than_it_may_hold():
    log_init, log_trans, log_obs = _chain()
    with pytest.raises(pgm.ModelError, match="draw them in batches"):
        pgm.sample_paths(log_init, log_trans, log_obs, num_samples=MAX_SAMPLED_ENTRIES // 12 + 1)
    assert pgm.sample_paths(log_init, log_trans, log_obs, num_samples=3).shape == (3, 2, 6)


def test_viterbi_scores_accumulate_in_float64_for_float32_inputs():
    log_init, log_trans, log_obs = _chain(B=1, T=20000, S=4, seed=1)
    _, exact = pgm.viterbi(log_init, log_trans, log_obs)
    paths, low = pgm.viterbi(log_init.float(), log_trans.float(), log_obs.float())
    assert low.dtype == torch.float64
    # the float32 inputs' own rounding bounds the gap (~6e-8 relative per term), not T steps
    # of float32 sums (which drift by ~1e-4 relative at this length)
    assert abs(float(low - exact)) / abs(float(exact)) < 2e-7


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_viterbi_and_the_likelihood_agree_when_huge_potentials_cancel_along_every_path(backend):
    """Evidence of +1e300 at one step and -1e300 at the next cancels on every path. Summing the
    path potentials in float64 loses the small terms (the shifts of the other steps round away
    against 1e300), so log p(y) and max_s log p(s, y) are each known only to that resolution;
    their difference, log p(best path | y), is not, and must be exact: Viterbi had summed the
    huge terms with the small ones in another order than the likelihood and returned a log
    joint above it (0 against -2 on a one-state chain: the fuzzer found it). Reference: every
    path's log potential without the cancelling pair, summed by math.fsum."""
    import itertools

    log_init = torch.tensor([-0.3, -1.4], dtype=torch.float64)
    log_trans = torch.tensor([[-0.2, -1.7], [-2.3, -0.1]], dtype=torch.float64)
    log_obs = torch.tensor([[[-0.5, -1.0], [1e300, 1e300], [-1e300, -1e300], [-0.7, -0.2]]],
                           dtype=torch.float64)
    scores = {}
    for path in itertools.product(range(2), repeat=4):
        terms = [float(log_init[path[0]]), float(log_obs[0, 0, path[0]]),
                 float(log_obs[0, 3, path[3]])]
        terms += [float(log_trans[i, j]) for i, j in zip(path[:-1], path[1:], strict=True)]
        scores[path] = math.fsum(terms)
    best = max(scores, key=scores.get)
    top = scores[best]
    exact = top + math.log(sum(math.exp(v - top) for v in scores.values()))
    paths, log_joint = pgm.viterbi(log_init, log_trans, log_obs, backend=backend)
    ll = pgm.log_likelihood(log_init, log_trans, log_obs, backend=backend)
    assert tuple(paths[0].tolist()) == best
    assert float(log_joint) <= float(ll)
    assert math.isclose(float(log_joint - ll), top - exact, rel_tol=1e-12)


def test_sparse_evidence_log_likelihood_is_summed_without_drift():
    """20,000 steps through the compiled sparse-evidence pass against a reference: the same
    scaled recursion in NumPy float64 with the per-step log normalisers summed by math.fsum."""
    import numpy as np

    S, T = 5, 20000
    g = torch.Generator().manual_seed(3)
    trans = torch.rand(S, S, generator=g, dtype=torch.float64)
    trans /= trans.sum(1, keepdim=True)
    index = torch.tensor([[0, 1], [2, 3], [4, 0]])
    values = torch.rand(3, 2, generator=g, dtype=torch.float64).log()
    symbols = torch.randint(0, 3, (1, T), generator=g)
    evidence = pgm.SparseEvidence(index, values, symbols, S)
    log_init = torch.full((S,), -math.log(S), dtype=torch.float64)
    got = float(pgm.log_likelihood(log_init, trans.log(), evidence, backend="numba"))
    like = np.zeros((3, S))
    for y in range(3):
        like[y, index[y].numpy()] = values[y].exp().numpy()
    P, a, logs = trans.numpy(), np.full(S, 1 / S), []
    for t, y in enumerate(symbols[0].tolist()):
        a = (a @ P if t else a) * like[y]
        c = a.sum()
        logs.append(math.log(c))
        a = a / c
    exact = math.fsum(logs)
    assert abs(got - exact) <= 1e-11, (got, exact)  # a plain running sum: 5e-11 off

"""Tests of inference.brute_force: the exact posterior over every deterministic policy."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from oracles import brute_force_chain

import inference
from inference import brute_force
from models import (
    Demonstrations,
    Environment,
    ExactObservation,
    GridWorld,
    NeighborNoise,
    PolicyRecognition,
    TabularObservation,
    priors,
)
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

F64 = torch.float64


def grid_problem(seed: int = 0, n: int = 4, length: int = 6):
    env = GridWorld(2, 2, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    expert = torch.tensor([1, 1, 3, 0])  # down, down, right, up
    return model, model.simulate(expert, n, length, seed=seed), expert


def unreachable_problem():
    """Three states; the initial distribution and every action keep the agent in {0, 1}, so
    state 2 is never visited and the data say nothing about pi[2]."""
    T = torch.tensor([
        [[0.7, 0.3, 0.0], [0.4, 0.6, 0.0], [0.2, 0.3, 0.5]],
        [[0.1, 0.9, 0.0], [0.8, 0.2, 0.0], [0.6, 0.2, 0.2]],
    ], dtype=F64)
    env = Environment(T)
    obs = TabularObservation([[0.8, 0.1, 0.1], [0.15, 0.7, 0.15], [0.3, 0.3, 0.4]])
    model = PolicyRecognition(env, obs, torch.tensor([0.5, 0.5, 0.0], dtype=F64))
    return model, model.simulate(torch.tensor([1, 0, 1]), 5, 8, seed=3)


# ------------------------------------------------------------------------------- the table


def test_policies_are_all_assignments_in_lexicographic_order():
    model, demos, _ = grid_problem()
    bf = brute_force(model, demos)
    expected = torch.tensor(list(itertools.product(range(4), repeat=4)))
    assert torch.equal(bf.policies, expected)
    assert bf.policies.dtype == torch.long
    n = len(expected)
    for name in ("log_likelihood", "log_prior", "log_posterior"):
        value = getattr(bf, name)
        assert value.shape == (n,) and value.dtype == F64, name


def independent_log_likelihoods(model, demos, policies) -> np.ndarray:
    """(N,) log p(y | pi) by enumerating every state path (tests/oracles.py) on potentials built
    here in numpy from the environment's and sensor's tables, not by the engine."""
    T = model.env.transitions.numpy()
    O = model.observation.probs.numpy()  # (S, Y)
    y = demos.padded().numpy()
    with np.errstate(divide="ignore"):
        log_obs = np.where((y < 0)[..., None], 0.0, np.log(O[:, np.clip(y, 0, None)]).transpose(
            1, 2, 0))
        log_init = np.log(model.initial.numpy())
        out = []
        for pi in policies.numpy():
            log_trans = np.log(T[pi, np.arange(len(pi))])
            out.append(brute_force_chain(log_init, log_trans, log_obs, demos.lengths.numpy())
                       .log_likelihood.sum())
    return np.array(out)


def test_log_likelihoods_match_an_independent_enumeration():
    model, demos, _ = grid_problem(n=2, length=4)
    demos.observations[1][2] = -1  # a missing observation
    bf = brute_force(model, demos)
    rows = torch.tensor(list(range(0, 256, 17)) + [255])
    expected = independent_log_likelihoods(model, demos, bf.policies[rows])
    np.testing.assert_allclose(bf.log_likelihood[rows].numpy(), expected, rtol=1e-12)


def test_posterior_matches_an_independent_computation():
    """The normalised posterior and the action marginals, from the independent likelihoods."""
    model, demos, _ = grid_problem(n=2, length=4)
    prior = priors.Categorical([0.1, 0.2, 0.3, 0.4])
    bf = brute_force(model, demos, prior)
    pol = bf.policies.numpy()
    log_prior = np.log(np.array([0.1, 0.2, 0.3, 0.4]))[pol].sum(-1)
    joint = independent_log_likelihoods(model, demos, bf.policies) + log_prior
    evidence = np.logaddexp.reduce(joint)
    post = np.exp(joint - evidence)
    assert bf.log_evidence == pytest.approx(evidence, rel=1e-12)
    np.testing.assert_allclose(bf.log_posterior.exp().numpy(), post, rtol=1e-10, atol=1e-15)
    marginals = np.stack([np.bincount(pol[:, s], weights=post, minlength=4) for s in range(4)])
    np.testing.assert_allclose(bf.action_marginals.numpy(), marginals, rtol=1e-10, atol=1e-15)
    assert torch.equal(bf.map_policy, bf.policies[int(np.argmax(joint))])


@pytest.mark.parametrize("prior", [None, priors.Uniform(),
                                   priors.Categorical([0.1, 0.2, 0.3, 0.4])],
                         ids=["default", "uniform", "categorical"])
def test_posterior_and_prior_are_normalised(prior):
    model, demos, _ = grid_problem()
    bf = brute_force(model, demos, prior)
    assert float(torch.logsumexp(bf.log_posterior, 0)) == pytest.approx(0.0, abs=1e-12)
    assert float(torch.logsumexp(bf.log_prior, 0)) == pytest.approx(0.0, abs=1e-12)
    torch.testing.assert_close(bf.action_marginals.sum(-1), torch.ones(4, dtype=F64),
                               rtol=0, atol=1e-12)


def test_log_prior_values():
    model, demos, _ = grid_problem()
    uniform = brute_force(model, demos)
    torch.testing.assert_close(uniform.log_prior, torch.full((256,), -4 * math.log(4),
                                                             dtype=F64))
    probs = torch.tensor(np.random.default_rng(0).dirichlet(np.ones(4), size=4), dtype=F64)
    cat = brute_force(model, demos, priors.Categorical(probs))
    expected = probs.log()[torch.arange(4), cat.policies].sum(-1)
    torch.testing.assert_close(cat.log_prior, expected, rtol=1e-12, atol=1e-12)
    # the likelihoods do not depend on the prior
    assert torch.equal(cat.log_likelihood, uniform.log_likelihood)


def test_batch_size_does_not_matter():
    model, demos, _ = grid_problem()
    a = brute_force(model, demos, batch=512)
    b = brute_force(model, demos, batch=7)
    torch.testing.assert_close(a.log_likelihood, b.log_likelihood, rtol=1e-12, atol=1e-12)
    assert torch.equal(a.map_policy, b.map_policy)


def test_informative_data_recover_the_expert():
    model, demos, expert = grid_problem(seed=1, n=30, length=10)
    bf = brute_force(model, demos)
    assert torch.equal(bf.map_policy, expert)
    assert (bf.action_marginals[torch.arange(4), expert] > 0.9).all()


# ------------------------------------------------------------------------------- unvisited states


def test_unreachable_state_keeps_the_prior():
    model, demos = unreachable_problem()
    uniform = brute_force(model, demos)
    # ML cannot say anything about the unreachable state: its marginal is exactly the prior
    torch.testing.assert_close(uniform.action_marginals[2], torch.full((2,), 0.5, dtype=F64),
                               rtol=0, atol=1e-12)
    # ... while the reachable states are learned
    assert uniform.action_marginals[:2].max(-1).values.min() > 0.6
    # policies differing only at state 2 have the same likelihood
    ll = uniform.log_likelihood.reshape(2, 2, 2)
    torch.testing.assert_close(ll[..., 0], ll[..., 1], rtol=1e-12, atol=1e-12)
    # with a prior, the unreachable state's marginal is the prior's row
    probs = torch.tensor([[0.5, 0.5], [0.5, 0.5], [0.9, 0.1]], dtype=F64)
    cat = brute_force(model, demos, priors.Categorical(probs))
    torch.testing.assert_close(cat.action_marginals[2], probs[2], rtol=0, atol=1e-12)
    assert int(cat.map_policy[2]) == 0
    # EM can only match the maximum likelihood, whatever it does at state 2
    fit = inference.em(model, demos, n_restarts=3, seed=0, soft_iter=20)
    assert fit.log_likelihood == pytest.approx(float(uniform.log_likelihood.max()), rel=1e-9)


# ------------------------------------------------------------------------------- priors


def test_categorical_prior_shifts_the_map():
    model, demos, _ = grid_problem(seed=2, n=2, length=3)  # weak data
    ml = brute_force(model, demos)
    # a strong preference for a different action at every state
    other = (ml.map_policy + 1) % 4
    probs = torch.full((4, 4), 0.01 / 3, dtype=F64)
    probs[torch.arange(4), other] = 0.99
    mapped = brute_force(model, demos, priors.Categorical(probs))
    assert not torch.equal(mapped.map_policy, ml.map_policy)
    joint = ml.log_likelihood + probs.log()[torch.arange(4), ml.policies].sum(-1)
    assert torch.equal(mapped.map_policy, ml.policies[int(joint.argmax())])
    # the prior moves posterior mass toward its favourite actions
    gain = mapped.action_marginals[torch.arange(4), other] - \
        ml.action_marginals[torch.arange(4), other]
    assert (gain > 0).all()


def test_per_state_and_shared_categorical_priors_agree():
    model, demos, _ = grid_problem()
    shared = brute_force(model, demos, priors.Categorical([0.1, 0.2, 0.3, 0.4]))
    per_state = brute_force(model, demos, priors.Categorical([[0.1, 0.2, 0.3, 0.4]] * 4))
    torch.testing.assert_close(shared.log_posterior, per_state.log_posterior, rtol=1e-12,
                               atol=1e-12)


# ------------------------------------------------------------------------------- impossible data


def test_impossible_policies_get_zero_posterior():
    env = GridWorld(1, 3)  # 0 - 1 - 2 in a row, no slip: up/down stay, left/right move
    model = PolicyRecognition(env, ExactObservation(env))
    demos = Demonstrations([[0, 1, 2], [1, 2]])
    bf = brute_force(model, demos)
    possible = (bf.policies[:, 0] == 3) & (bf.policies[:, 1] == 3)  # right at 0 and 1
    assert torch.isneginf(bf.log_likelihood[~possible]).all()
    assert torch.isfinite(bf.log_likelihood[possible]).all()
    assert float(bf.log_posterior.exp()[~possible].sum()) == 0.0
    torch.testing.assert_close(bf.log_likelihood[possible],
                               torch.full((int(possible.sum()),), 2 * math.log(1 / 3),
                                          dtype=F64))
    assert bf.map_policy[:2].tolist() == [3, 3]
    torch.testing.assert_close(bf.action_marginals[2], torch.full((4,), 0.25, dtype=F64))


def test_data_impossible_under_every_policy():
    env = GridWorld(1, 3)
    model = PolicyRecognition(env, ExactObservation(env))
    with pytest.raises(ModelError):
        brute_force(model, Demonstrations([[0, 2]]))  # no single move goes two cells


# ------------------------------------------------------------------------------- limits


def test_too_many_policies():
    env = GridWorld(3, 3)  # 4^9 = 262144 policies
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    demos = Demonstrations([[0, 1]])
    with pytest.raises(ModelError, match="max_policies"):
        brute_force(model, demos)
    small, small_demos, _ = grid_problem()
    with pytest.raises(ModelError, match="256"):
        brute_force(small, small_demos, max_policies=255)
    assert len(brute_force(small, small_demos, max_policies=256).policies) == 256


def test_bad_demonstrations():
    model, _, _ = grid_problem()
    with pytest.raises(ModelError, match=r"trajectory 0\b.*time step 1\b"):
        brute_force(model, Demonstrations([[0, 9]]))
    with pytest.raises(ModelError):
        brute_force(model, Demonstrations([np.zeros((2, 2))]))


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_policies=math.inf), "max_policies"), (dict(max_policies="x"), "max_policies"),
    (dict(max_policies=10**12), "max_policies"), (dict(batch=0), "batch"),
    (dict(batch=-5), "batch"), (dict(prior="x"), "prior"),
])
def test_bad_arguments_are_refused_before_any_work(kwargs, match):
    """Issue 10 item 8: max_policies=inf enumerated until memory ran out."""
    model, demos, _ = grid_problem()
    with pytest.raises(ModelError, match=match):
        brute_force(model, demos, **kwargs)

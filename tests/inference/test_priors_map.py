"""Priors and MAP-EM: brute-force optima (grid worlds and random problems with structural zeros),
monotone posteriors, Potts solvers, user priors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import inference
import models
from models.priors import Boltzmann, Categorical, GoalDirected, Potts, Prior, Uniform, argmax_keep
from models.random import random_problem
from pgm import ModelError


def tiny_problem(seed: int, n_traj: int = 2, length: int = 6):
    """A 2x3 grid world with neighbour noise and a simulated goal-seeking expert."""
    env = models.GridWorld(2, 3, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    expert = torch.tensor([3, 3, 1, 3, 3, 0])
    return env, model, model.simulate(expert, n_traj, length, seed=seed)


def map_value(model, demos, prior) -> float:
    """max over all policies of log p(y | pi) + log p(pi), with the prior as EM sees it."""
    bf = inference.brute_force(model, demos, prior)
    return float((bf.log_likelihood + prior.log_prob_many(bf.policies, model.n_actions)).max())


def priors_for(env):
    return {
        "uniform": Uniform(),
        "categorical": Categorical([0.1, 0.2, 0.3, 0.4]),
        "potts-expansion": Potts(env.neighbors, 1.0),
        "potts-icm": Potts(env.neighbors, 1.0, solver="icm"),
        "potts-bp": Potts(env.neighbors, 1.0, solver="bp"),
        "goal": GoalDirected(env, 5, beta=2.0),
        "goals": GoalDirected(env, [0, 2, 5], beta=2.0),
    }


@pytest.mark.parametrize("name", ["uniform", "categorical", "potts-expansion", "potts-bp",
                                  "goal", "goals"])
@pytest.mark.parametrize("seed", [0, 9, 10])
def test_map_em_reaches_the_brute_force_optimum(name, seed):
    env, model, demos = tiny_problem(seed)
    prior = priors_for(env)[name]
    fit = inference.em(model, demos, prior, seed=seed)  # the defaults: one restart
    best = map_value(model, demos, prior)
    assert fit.log_posterior == pytest.approx(best, rel=1e-9, abs=1e-9)
    assert fit.log_posterior == pytest.approx(
        fit.log_likelihood + prior.log_prob(fit.policy, model.n_actions), rel=1e-12)


def hard_priors(model):
    """Every prior family on a random environment without a grid: chain-graph edges."""
    S, A = model.n_states, model.n_actions
    edges = torch.tensor([[s, s + 1] for s in range(S - 1)])
    rng = np.random.default_rng(S * 10 + A)
    return {"uniform": Uniform(), "categorical": Categorical(rng.dirichlet(np.ones(A))),
            "potts": Potts(edges, 1.0), "regions": models.priors.Regions(edges, 2, beta=0.5),
            "goals": GoalDirected(model.env, [0, S - 1], beta=2.0)}


@pytest.mark.parametrize("name", ["uniform", "categorical", "potts", "regions", "goals"])
@pytest.mark.parametrize("seed", [3, 17, 29, 84])
def test_map_em_with_its_defaults_reaches_the_map_on_hard_problems(name, seed):
    """Structural zeros in the transitions, zero emissions, missing observations (issue 9
    item 3: the README's claim holds with the defaults)."""
    problem = random_problem(seed)
    model, demos = problem.model, problem.demos
    prior = hard_priors(model)[name]
    best = map_value(model, demos, prior)
    fit = inference.em(model, demos, prior)
    assert fit.log_posterior == pytest.approx(best, rel=1e-9, abs=1e-9)


def test_map_policy_of_brute_force_is_the_em_policy_when_unique():
    env, model, demos = tiny_problem(0, n_traj=4, length=8)
    prior = Potts(env.neighbors, 2.0)
    bf = inference.brute_force(model, demos, prior)
    top2 = bf.log_posterior.topk(2).values
    assert top2[0] - top2[1] > 1e-6  # a unique MAP on this instance
    fit = inference.em(model, demos, prior)
    assert torch.equal(fit.policy, bf.map_policy)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), name=st.sampled_from(
    ["uniform", "categorical", "potts-expansion", "potts-icm", "goals"]))
def test_log_posterior_never_decreases(seed, name):
    env, model, demos = tiny_problem(seed, n_traj=2, length=5)
    prior = priors_for(env)[name]
    g = torch.Generator().manual_seed(seed)
    init = torch.randint(0, model.n_actions, (model.n_states,), generator=g)
    fit = inference.em(model, demos, prior, init=init, max_iter=30)  # repaired if impossible
    history = torch.tensor(fit.history)
    assert (history[1:] - history[:-1] >= -1e-9 * history.abs()[1:].clamp(min=1)).all()


def test_potts_beta_zero_equals_uniform():
    env, model, demos = tiny_problem(3, n_traj=3)
    a = inference.em(model, demos, Uniform(), n_restarts=3, seed=1)
    b = inference.em(model, demos, Potts(env.neighbors, 0.0), n_restarts=3, seed=1)
    assert torch.equal(a.policy, b.policy)
    assert a.log_likelihood == pytest.approx(b.log_likelihood, rel=1e-12)
    # both priors are normalised (DESIGN convention 8): Potts(0) is Uniform, -S log A each
    assert a.log_posterior == pytest.approx(b.log_posterior, rel=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_stronger_potts_solvers_never_below_icm_from_the_same_start(seed):
    g = torch.Generator().manual_seed(seed)
    env = models.GridWorld(5, 5)
    Q = torch.randn(env.n_states, 4, generator=g, dtype=torch.float64) * 3
    start = torch.randint(0, 4, (env.n_states,), generator=g)

    def score(prior, policy):
        return float(Q.gather(-1, policy[:, None]).sum()) + prior.log_prob(policy, 4)

    icm = Potts(env.neighbors, 1.5, solver="icm")
    icm_score = score(icm, icm.m_step(Q, start))
    assert icm_score >= score(icm, start) - 1e-9
    for solver in ("expansion", "bp"):
        prior = Potts(env.neighbors, 1.5, solver=solver)
        assert score(prior, prior.m_step(Q, start)) >= icm_score - 1e-9


def test_potts_prefers_smooth_policies_off_the_data():
    """Unvisited states inherit their neighbours' action under a Potts prior."""
    env = models.GridWorld(1, 6)
    initial = torch.zeros(env.n_states, dtype=torch.float64)
    initial[0] = 1.0
    model = models.PolicyRecognition(env, models.ExactObservation(env), initial)
    right = torch.full((6,), 3)
    demos = models.Demonstrations([torch.tensor([0, 1, 2])])  # states 0, 1 leave; 2..5 do not
    ml = inference.brute_force(model, demos)
    assert torch.allclose(ml.action_marginals[3:], torch.full((3, 4), 0.25, dtype=torch.float64))
    fit = inference.em(model, demos, Potts(env.neighbors, 2.0), n_restarts=4, seed=0)
    assert torch.equal(fit.policy, right)


def test_from_coords_builds_a_distance_weighted_graph():
    env = models.GridWorld(3, 3)
    prior = Potts.from_coords(env.coords, 1.0, radius=1.0)
    edges = {tuple(e) for e in prior.edges.tolist()}
    assert edges == {tuple(e) for e in env.neighbors.tolist()}
    assert torch.allclose(prior.weights, torch.full_like(prior.weights, math.exp(-0.5)))
    diagonal = Potts.from_coords(env.coords, 1.0, radius=1.5)
    assert len(diagonal.edges) == len(env.neighbors) + 8


def test_goal_directed_prior_is_boltzmann_in_optimal_values():
    env = models.GridWorld(3, 3)
    prior = GoalDirected(env, 8, beta=3.0, gamma=1.0)
    greedy = prior.log_tables[0].argmax(-1)
    # towards the bottom-right corner: down or right everywhere but the goal
    assert all(int(greedy[s]) in (1, 3) for s in range(8))
    probs = prior.log_tables[0].exp()
    assert torch.allclose(probs.sum(-1), torch.ones(9, dtype=torch.float64))
    assert torch.allclose(probs[8], torch.full((4,), 0.25, dtype=torch.float64))


def test_goal_posterior_names_the_goal_a_policy_serves():
    env = models.GridWorld(3, 3)
    prior = GoalDirected(env, [0, 2, 6, 8], beta=2.0)
    towards_8 = GoalDirected(env, 8, beta=5.0).log_tables[0].argmax(-1)
    posterior = prior.hypothesis_posterior(towards_8)
    assert int(posterior.argmax()) == 3 and float(posterior[3]) > 0.9
    assert float(posterior.sum()) == pytest.approx(1.0)


def test_boltzmann_mixture_m_step_is_monotone():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(3, 5, 3, generator=g, dtype=torch.float64)
    prior = Boltzmann(q, beta=2.0)
    def f(Q, p):
        return float(Q.gather(-1, p[:, None]).sum()) + prior.log_prob(p, 3)

    for _ in range(20):
        Q = torch.randn(5, 3, generator=g, dtype=torch.float64)
        start = torch.randint(0, 3, (5,), generator=g)
        assert f(Q, prior.m_step(Q, start)) >= f(Q, start) - 1e-12


def test_a_user_prior_in_a_few_lines():
    """A prior written by a user (prefer action 0 at even states) works without inference/."""

    class EvenStatesLikeAction0(Prior):
        def log_prob(self, policy, n_actions):
            even = policy[::2]
            return float(((even == 0).double() * 2.0).sum())

        def m_step(self, Q, current=None):
            bonus = torch.zeros_like(Q)
            bonus[::2, 0] = 2.0
            return argmax_keep(Q + bonus, current)

    env, model, demos = tiny_problem(5)
    prior = EvenStatesLikeAction0()
    fit = inference.em(model, demos, prior, n_restarts=6, seed=0)
    assert fit.log_posterior == pytest.approx(map_value(model, demos, prior), rel=1e-9)


def test_argmax_keep_breaks_ties_deterministically():
    scores = torch.tensor([[1.0, 1.0, 0.0], [0.0, 2.0, 2.0 + 1e-13], [-math.inf] * 3],
                          dtype=torch.float64)
    assert argmax_keep(scores, None).tolist() == [0, 1, 0]
    assert argmax_keep(scores, torch.tensor([1, 2, 2])).tolist() == [1, 2, 2]


@pytest.mark.parametrize("make", [
    lambda env: Potts(env.neighbors, -1.0),
    lambda env: Potts(env.neighbors, 1.0, solver="magic"),
    lambda env: Potts([[0, 1, 2]], 1.0),
    lambda env: Potts(env.neighbors, 1.0, weights=[1.0]),
    lambda env: Categorical([0.5, 0.6]),
    lambda env: GoalDirected(env, 99),
    lambda env: GoalDirected(env, []),
    lambda env: Boltzmann(torch.zeros(2, 3), beta=float("nan")),
])
def test_bad_prior_arguments_raise_model_error(make):
    with pytest.raises(ModelError):
        make(models.GridWorld(2, 3))


def test_prior_that_does_not_fit_the_model_raises_model_error():
    env, model, demos = tiny_problem(0)
    with pytest.raises(ModelError, match="the model has"):
        inference.em(model, demos, GoalDirected(models.GridWorld(3, 3), 8))
    with pytest.raises(ModelError, match="Categorical prior"):
        inference.em(model, demos, Categorical([0.5, 0.5]))


def test_dirichlet_map_keeps_tiny_counts():
    """Regression: pi ∝ (C + alpha) - 1 lost counts below 1e-16 at alpha = 1 (1 + 1e-20 - 1 = 0),
    so a positive count met a zero probability and EM's objective became -inf."""
    counts = torch.tensor([[1e-20, 1.8, 7.2]], dtype=torch.float64)
    table = models.priors.Dirichlet(1.0).m_step(counts)
    assert (table > 0).all()
    torch.testing.assert_close(table, counts / counts.sum(), rtol=1e-15, atol=0)

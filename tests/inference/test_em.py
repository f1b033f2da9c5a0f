"""Tests of inference.em: (MAP-)EM for deterministic policies.

Oracles: the EM monotonicity theorem (the objective never decreases), the fast engine's
log-likelihood of the returned policy, exhaustive enumeration of every policy
(:func:`inference.brute_force`) on tiny problems — easy ones with positive transitions and hard
ones (``models.random.random_problem``: structural zeros, zero emissions, missing observations)
—, and a grid-world expert whose policy EM must recover from informative data.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import RTOL, positive_problem, rel_close

import inference
from inference import em, expected_counts
from models import (
    Demonstrations,
    Environment,
    ExactObservation,
    GaussianObservation,
    GridWorld,
    NeighborNoise,
    PolicyRecognition,
    priors,
)
from models.random import random_problem as hard_problem
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

F64 = torch.float64


def assert_monotone(history: list[float]) -> None:
    for k in range(1, len(history)):
        assert history[k] >= history[k - 1] - RTOL * abs(history[k - 1]), (k, history)


# ------------------------------------------------------------------------------- properties


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), S=st.integers(2, 4), A=st.integers(2, 3),
       Y=st.integers(2, 3), B=st.integers(1, 4), T=st.integers(1, 7),
       learn_initial=st.booleans(), use_prior=st.booleans())
def test_em_never_decreases_and_reports_its_likelihood(seed, S, A, Y, B, T, learn_initial,
                                                      use_prior):
    model, demos, _ = positive_problem(seed, S, A, Y, B, T)
    prior = None
    if use_prior:
        rng = np.random.default_rng(seed + 1)
        prior = priors.Categorical(rng.dirichlet(np.ones(A), size=S))
    result = em(model, demos, prior, soft_iter=20, max_iter=30, seed=seed,
                learn_initial=learn_initial, n_restarts=2)
    assert result.policy.shape == (S,) and result.policy.dtype == torch.long
    assert ((result.policy >= 0) & (result.policy < A)).all()
    assert len(result.history) == result.n_iter >= 1
    assert_monotone(result.history)
    if not learn_initial:
        assert_monotone(result.soft_history)
    if learn_initial:
        assert result.initial.sum().item() == pytest.approx(1.0, abs=1e-12)
        assert (result.initial >= 0).all()
    ll = float(result.model.log_likelihood(demos, result.policy).sum())
    assert rel_close(result.log_likelihood, ll, 1e-12)
    log_prior = (prior or priors.Uniform()).log_prob(result.policy, A)
    assert rel_close(result.log_posterior, ll + log_prior, 1e-12)
    # the best restart is returned; its last objective is the best one it saw
    assert len(result.restarts) == 2
    if result.search == "em":
        assert result.log_posterior == max(result.restarts)
    else:  # enumeration beat every restart (it runs on these tiny problems)
        assert result.log_posterior > max(result.restarts)
    assert rel_close(max(result.history), result.log_posterior, 1e-12)


def test_em_with_learned_initial_history_is_monotone():
    model, demos, _ = positive_problem(3, 4, 3, 3, 6, 8)
    result = em(model, demos, learn_initial=True, soft_iter=30, n_restarts=3, seed=1)
    assert_monotone(result.soft_history)
    assert_monotone(result.history)


# ------------------------------------------------------------------------------- vs brute force


@pytest.mark.parametrize("seed", range(40))
def test_em_with_its_defaults_reaches_the_maximum_likelihood(seed):
    """Issue 9 item 2: on random tiny problems with structural zeros in the transitions, zero
    emissions and missing observations, EM with its defaults (one restart) attains the
    brute-force maximum of log p(y | pi). The maximiser need not be unique (unvisited states
    tie), so the values are compared, and the returned policy must be one of the maximisers.
    (200 instances: the slow test below and TESTING.md.)"""
    problem = hard_problem(seed)
    model, demos = problem.model, problem.demos
    bf = inference.brute_force(model, demos)
    best = float(bf.log_likelihood.max())
    result = em(model, demos)
    assert rel_close(result.log_likelihood, best), (result.log_likelihood, best)
    index = int((bf.policies == result.policy).all(-1).nonzero()[0, 0])
    assert rel_close(float(bf.log_likelihood[index]), best)


@pytest.mark.slow
def test_em_reaches_the_maximum_likelihood_on_200_hard_problems():
    """The run recorded in TESTING.md: no miss, worst gap 0."""
    gaps = []
    for seed in range(200):
        problem = hard_problem(seed)
        best = float(inference.brute_force(problem.model, problem.demos).log_likelihood.max())
        gaps.append(best - em(problem.model, problem.demos).log_likelihood)
    assert max(gaps) <= RTOL * 100, max(gaps)


@pytest.mark.parametrize("seed", [45, 66, 120, 165])
def test_local_search_escapes_single_state_fixed_points(seed):
    """On these instances hard EM with single-state polishing alone stopped below the
    maximum (by 0.32, 0.074, 0.13 and 0.42 nats before pair moves and repair existed); the
    local search (no enumeration) now reaches it."""
    problem = hard_problem(seed)
    best = float(inference.brute_force(problem.model, problem.demos).log_likelihood.max())
    result = em(problem.model, problem.demos, search="local")
    assert rel_close(result.log_likelihood, best)
    assert result.search == "em"


@pytest.mark.parametrize("seed", [33, 84])
def test_enumeration_finds_what_the_local_search_misses(seed):
    """Where even pair moves stop short (by 0.043 and 0.67 nats), search="auto" (the default)
    enumerates the 3^5 and 4^4 tables and returns the optimum."""
    problem = hard_problem(seed)
    best = float(inference.brute_force(problem.model, problem.demos).log_likelihood.max())
    local = em(problem.model, problem.demos, search="local")
    assert local.log_likelihood < best - 1e-3
    result = em(problem.model, problem.demos)
    assert rel_close(result.log_likelihood, best) and result.search == "exhaustive"
    assert_monotone(result.history)


def test_em_fits_data_whose_soft_argmax_is_impossible():
    """Issue 9 item 1: 64 of the 4096 policies explain these trajectories, but the argmax of the
    soft phase (state 0: [.337, .327, .337, 0]) and its fallback made them impossible, so EM
    raised ImpossibleData with 1, 5 and 20 restarts and 44 of 50 restarts ended at -inf."""
    env = GridWorld(2, 3, slip=0)
    model = PolicyRecognition(env, NeighborNoise(env, 0.5))
    demos = Demonstrations([[-1, -1, 2, 1, 2, 1, -1, -1, -1, 2, 4, 1, 1, 1], [-1, -1, 2, 1, 1],
                            [3, 0, 0, 0, 3, 1, 4, 3, 0, 1, 0], [0, 4, 2, 1]])
    bf = inference.brute_force(model, demos)
    assert int(torch.isfinite(bf.log_likelihood).sum()) == 64
    best = float(bf.log_likelihood.max())
    assert best == pytest.approx(-35.939, abs=1e-3)
    for n_restarts in (1, 5, 20, 50):
        result = em(model, demos, seed=0, n_restarts=n_restarts, search="local")
        assert rel_close(result.log_likelihood, best)
        assert all(math.isfinite(r) for r in result.restarts)  # no restart ends at -inf


def test_kicks_keep_deterministic_data_possible():
    """Issue 10 item 11: on slip-0 data, kicked restarts made the data impossible (8 of 10
    ended at -inf); now every restart is repaired to a possible table."""
    env = GridWorld(3, 3, slip=0.0)
    model = PolicyRecognition(env, ExactObservation(env))
    expert = goal_policy(env, (2, 2))
    demos = model.simulate(expert, 4, 6, seed=1)
    result = em(model, demos, n_restarts=10, seed=0)
    assert all(math.isfinite(r) for r in result.restarts), result.restarts
    assert result.log_likelihood == pytest.approx(float(model.log_likelihood(demos, expert)
                                                        .sum()), abs=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_map_em_is_bounded_by_and_stays_at_the_brute_force_map(seed):
    """MAP-EM never reports more than the brute-force maximum of log p(y | pi) + log p(pi), and
    the brute-force MAP policy is a fixed point of hard MAP-EM."""
    model, demos, _ = positive_problem(50 + seed, 3, 3, 3, 3, 6, peaked=True)
    rng = np.random.default_rng(seed)
    prior = priors.Categorical(rng.dirichlet(np.full(3, 0.5), size=3))
    bf = inference.brute_force(model, demos, prior)
    joint = bf.log_likelihood + bf.log_prior
    best = float(joint.max())
    result = em(model, demos, prior, n_restarts=4, seed=0, soft_iter=20)
    assert result.log_posterior <= best + RTOL * abs(best)
    index = int((bf.policies == result.policy).all(-1).nonzero()[0, 0])
    assert rel_close(result.log_posterior, float(joint[index]), 1e-12)
    assert rel_close(result.log_likelihood, float(bf.log_likelihood[index]), 1e-12)
    polished = em(model, demos, prior, init=bf.map_policy)
    assert rel_close(polished.log_posterior, best)


def goal_policy(env: GridWorld, goal: tuple[int, int]) -> torch.Tensor:
    """Move along the larger of the row / column offsets toward ``goal``; "up" at the goal."""
    up, down, left, right = range(4)
    out = []
    for s in range(env.n_states):
        r, c = env.cell_of(s)
        dr, dc = goal[0] - r, goal[1] - c
        if dr != 0 and abs(dr) >= abs(dc):
            out.append(down if dr > 0 else up)
        elif dc != 0:
            out.append(right if dc > 0 else left)
        else:
            out.append(up)
    return torch.tensor(out)


@pytest.mark.parametrize("seed", [0, 4])
def test_em_recovers_a_grid_world_expert(seed):
    env = GridWorld(5, 5, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.9))
    expert = goal_policy(env, (2, 2))
    demos = model.simulate(expert, 20, 30, seed=seed)
    result = em(model, demos)
    visited = demos.visited(env.n_states)
    assert visited.sum() >= 10
    assert inference.policy_accuracy(result.policy, expert, visited) >= 0.9
    # the fit explains the data at least as well as the expert does
    assert result.log_likelihood >= float(model.log_likelihood(demos, expert).sum()) - 1e-9


def test_em_on_gaussian_observations():
    env = GridWorld(3, 3, slip=0.1)
    model = PolicyRecognition(env, GaussianObservation(env, 0.3))
    expert = goal_policy(env, (1, 1))
    demos = model.simulate(expert, 20, 20, seed=1)
    result = em(model, demos)
    visited = demos.visited(env.n_states)
    assert inference.policy_accuracy(result.policy, expert, visited) >= 0.9
    assert result.log_likelihood >= float(model.log_likelihood(demos, expert).sum()) - 1e-9


# ------------------------------------------------------------------------------- engines


def small_grid_problem():
    env = GridWorld(2, 2, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    demos = model.simulate(torch.tensor([1, 2, 3, 0]), 3, 4, seed=5)
    demos.observations[0][1] = -1
    return model, Demonstrations(demos.observations[:2] + [demos.observations[2][:1]])


def test_enum_engine_gives_the_chain_result():
    model, demos = small_grid_problem()
    kw = dict(soft_iter=10, max_iter=5, seed=0)
    chain = em(model, demos, engine="chain", **kw)
    enum = em(model, demos, engine="enum", **kw)
    assert torch.equal(enum.policy, chain.policy)
    assert rel_close(enum.log_likelihood, chain.log_likelihood)
    assert len(enum.history) == len(chain.history)
    assert all(rel_close(a, b) for a, b in zip(enum.history, chain.history, strict=True))
    assert len(enum.soft_history) == len(chain.soft_history)
    assert all(rel_close(a, b) for a, b in zip(enum.soft_history, chain.soft_history,
                                               strict=True))


@pytest.mark.parametrize("policy", [torch.tensor([1, 2, 3, 0]),
                                    torch.full((4, 4), 0.25, dtype=F64)], ids=["det", "sto"])
def test_expected_counts_engines_agree(policy):
    model, demos = small_grid_problem()
    a = expected_counts(model, demos, policy, "chain")
    b = expected_counts(model, demos, policy, "enum")
    assert rel_close(a.log_likelihood, b.log_likelihood)
    torch.testing.assert_close(a.transition_counts, b.transition_counts, rtol=RTOL, atol=1e-11)
    torch.testing.assert_close(a.initial_counts, b.initial_counts, rtol=RTOL, atol=1e-11)
    with pytest.raises(ModelError, match="engine"):
        expected_counts(model, demos, policy, "fast")


def test_enum_engine_with_single_step_trajectories():
    """Regression: with no transition in the data the transition tilt is unused and autograd
    refused to differentiate it (RuntimeError)."""
    env = GridWorld(2, 2, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    demos = Demonstrations([[0], [1], [-1]])
    chain = em(model, demos, soft_iter=3, max_iter=3)
    enum = em(model, demos, soft_iter=3, max_iter=3, engine="enum")
    assert torch.equal(enum.policy, chain.policy)
    assert rel_close(enum.log_likelihood, chain.log_likelihood)


# ------------------------------------------------------------------------------- options


def test_learn_initial():
    env = GridWorld(3, 3, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.85))
    expert = goal_policy(env, (2, 2))
    start = torch.zeros(env.n_states, dtype=F64)
    start[0] = 1.0  # every demonstration starts in the top-left corner
    demos = model.with_initial(start).simulate(expert, 10, 8, seed=2)
    fixed = em(model, demos)
    learned = em(model, demos, learn_initial=True)
    assert learned.initial.shape == (env.n_states,)
    assert learned.initial.sum().item() == pytest.approx(1.0, abs=1e-12)
    assert (learned.initial >= 0).all()
    assert learned.log_likelihood >= fixed.log_likelihood - 1e-9
    assert learned.initial[0] > 0.5  # the learned start concentrates where the data start
    ll = float(model.with_initial(learned.initial).log_likelihood(demos, learned.policy).sum())
    assert rel_close(learned.log_likelihood, ll, 1e-12)
    assert torch.equal(fixed.initial, model.initial)


def test_init_policy_starts_hard_em():
    model, demos, policy = positive_problem(7, 3, 3, 3, 4, 6)
    result = em(model, demos, init=policy)
    assert result.soft_history == []
    assert_monotone(result.history)
    start = float(model.log_likelihood(demos, policy).sum()) - 3 * math.log(3)
    assert rel_close(result.history[0], start, 1e-12)
    # a fixed point stays put
    again = em(model, demos, init=result.policy)
    assert torch.equal(again.policy, result.policy)
    assert again.n_iter == 1 and again.converged


def test_init_table_starts_soft_em():
    model, demos, _ = positive_problem(8, 3, 2, 3, 4, 6)
    table = torch.tensor([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]], dtype=F64)
    result = em(model, demos, init=table, soft_iter=15)
    assert 1 <= len(result.soft_history) <= 15
    w_ll = float(model.log_likelihood(demos, table).sum())
    assert rel_close(result.soft_history[0], w_ll, 1e-12)


def test_seeds_make_restarts_reproducible():
    model, demos, _ = positive_problem(9, 4, 3, 3, 4, 6)
    a = em(model, demos, n_restarts=4, seed=3, soft_iter=15)
    b = em(model, demos, n_restarts=4, seed=3, soft_iter=15)
    c = em(model, demos, n_restarts=4, seed=4, soft_iter=15)
    assert a.restarts == b.restarts and torch.equal(a.policy, b.policy)
    assert a.history == b.history and a.seed == 3
    assert a.restarts[0] == c.restarts[0]  # restart 0 is the uniform start for any seed


def test_result_fields():
    model, demos, _ = positive_problem(10, 3, 2, 2, 3, 5)
    result = em(model, demos, n_restarts=3, seed=0, max_iter=50)
    assert isinstance(result.converged, bool) and result.converged
    assert result.n_iter == len(result.history) <= 50
    assert result.seconds > 0
    assert len(result.restarts) == 3


def test_tolerance_and_max_iter():
    model, demos, policy = positive_problem(11, 4, 3, 3, 5, 8)
    start = (policy + 1) % 3
    result = em(model, demos, init=start, max_iter=1, polish=False, search="local")
    assert result.n_iter == 1 and len(result.history) == 1
    # tol: the soft phase stops at the first gain below it
    full = em(model, demos, polish=False, search="local", soft_iter=50, tol=0.0)
    gains = [b - a for a, b in zip(full.soft_history, full.soft_history[1:], strict=False)]
    assert len(gains) >= 4 and gains[0] > gains[3] > 0
    tol = gains[3] * (1 + 1e-6)
    stop = next(i for i, g in enumerate(gains) if g < tol) + 2  # entries kept
    coarse = em(model, demos, polish=False, search="local", soft_iter=50, tol=tol)
    assert len(coarse.soft_history) == stop < len(full.soft_history)
    assert coarse.soft_history == full.soft_history[:stop]


# ------------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(max_iter=0), "max_iter"),
    (dict(max_iter=-3), "max_iter"),
    (dict(max_iter=2.5), "max_iter"),
    (dict(n_restarts=0), "n_restarts"),
    (dict(tol=-1.0), "tol"),
    (dict(engine="x"), "engine"),
    (dict(init=torch.tensor([0, 1])), r"\(3,\)"),
    (dict(init=torch.tensor([0, 1, 5])), "state 2"),
    (dict(init=torch.full((3, 3), 1 / 3, dtype=F64)), r"\(3, 2\)"),
    (dict(init=torch.tensor([[0.5, 0.5], [0.5, 0.5], [0.9, 0.9]], dtype=F64)), "state 2"),
    (dict(prior="uniform"), "prior"),
    (dict(learn_initial="no"), "learn_initial"),
    (dict(on_restart=5), "on_restart"),
    (dict(search="everything"), "search"),
], ids=lambda v: str(v)[:30])
def test_bad_arguments(kwargs, pattern):
    model, demos, _ = positive_problem(12, 3, 2, 2, 2, 4)
    with pytest.raises(ModelError, match=pattern):
        em(model, demos, **kwargs)


def test_bad_model_or_data():
    model, demos, _ = positive_problem(13, 3, 2, 2, 2, 4)
    with pytest.raises(ModelError):
        em("model", demos)
    with pytest.raises(ModelError):
        em(model, Demonstrations([np.zeros((3, 2))]))
    with pytest.raises(ModelError, match=r"trajectory 0\b.*time step 1\b"):
        em(model, Demonstrations([[0, 7, 1]]))


@pytest.mark.parametrize("soft_iter", [0, -1, 1.5, True, "3"])
def test_bad_soft_iter(soft_iter):
    """Regression: soft_iter was not validated (UnboundLocalError, TypeError)."""
    model, demos, _ = positive_problem(14, 3, 2, 2, 2, 4)
    with pytest.raises(ModelError, match="soft_iter"):
        em(model, demos, soft_iter=soft_iter)


def test_em_survives_an_impossible_soft_argmax():
    """Regression: the first hard policy (argmax of the soft table) made the data impossible,
    the first hard E-step raised and the whole fit failed although brute force finds a policy
    with finite likelihood."""
    # state 0: action 0 -> 1, action 1 -> 2, action 2 -> 1 or 2 with 1/2 each; 1 and 2 absorb.
    # Trajectories 0 -> 1 and 0 -> 2 are jointly possible only under action 2; the uniform soft
    # table is a fixed point of soft EM and its argmax (lowest tied action, 0) forbids 0 -> 2.
    T = torch.zeros(3, 3, 3, dtype=F64)
    T[0, 0, 1] = T[1, 0, 2] = 1.0
    T[2, 0, 1] = T[2, 0, 2] = 0.5
    T[:, 1, 1] = T[:, 2, 2] = 1.0
    env = Environment(T)
    model = PolicyRecognition(env, ExactObservation(env), torch.tensor([1.0, 0.0, 0.0]))
    demos = Demonstrations([[0, 1], [0, 2]])
    bf = inference.brute_force(model, demos)
    assert int(bf.map_policy[0]) == 2
    best = float(bf.log_likelihood.max())
    assert best == pytest.approx(2 * math.log(0.5))
    result = em(model, demos, n_restarts=3, seed=0)
    assert rel_close(result.log_likelihood, best)


def test_em_fails_cleanly_when_no_deterministic_policy_explains_the_data():
    # state 0: action 0 -> 1, action 1 -> 2; seeing both 0 -> 1 and 0 -> 2 rules out every
    # deterministic policy (a stochastic one explains the data, so the soft phase runs)
    T = torch.zeros(2, 3, 3, dtype=F64)
    T[0, 0, 1] = T[1, 0, 2] = 1.0
    T[:, 1, 1] = T[:, 2, 2] = 1.0
    env = Environment(T)
    model = PolicyRecognition(env, ExactObservation(env), torch.tensor([1.0, 0.0, 0.0]))
    demos = Demonstrations([[0, 1], [0, 2]])
    with pytest.raises(ModelError):
        inference.brute_force(model, demos)
    with pytest.raises(ModelError, match="impossible"):
        em(model, demos, n_restarts=2, seed=0, soft_iter=5)


def test_progress_counts_restarts_not_a_guessed_number_of_e_steps(capsys):
    """Issue 9 item 13: the bar showed 41 minutes to go, then stopped at 52 of 450 E-steps; it
    now counts restarts (the work that is known) and reports the E-steps run so far."""
    model, demos, _ = positive_problem(2, 3, 2, 2, 3, 5)
    em(model, demos, n_restarts=3, seed=0, progress=True)
    err = capsys.readouterr().err
    assert "3/3" in err and "restart" in err and "E-steps" in err
    assert "/450" not in err

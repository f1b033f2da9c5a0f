"""Tests of models.priors.Regions and RegionsCRP: clustered policies with latent regions.

Oracles: exhaustive enumeration of every region labeling z and region-action vector c (the
profile prior ``max_{z, c} log p(pi, z, c)`` and the exact joint M-step), the generalised-EM
requirement (``m_step_joint`` never lowers ``F = sum_s Q[s, pi_s] + log p(pi, z, c)``), and
:func:`inference.brute_force` (MAP-EM must reach the brute-force MAP of
``log p(y | pi) + log_prob(pi)`` on tiny problems).
"""

from __future__ import annotations

import itertools
import math
from contextlib import contextmanager
from unittest import mock

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse import csr_array
from scipy.sparse.csgraph import connected_components

import inference
from models import GridWorld, NeighborNoise, PolicyRecognition, priors
from models.priors import Regions, RegionsCRP, RegionState
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

RTOL = 1e-9


def rel_close(a: float, b: float, rtol: float = RTOL) -> bool:
    if a == b:
        return True
    return abs(a - b) <= rtol * max(1.0, abs(a), abs(b))


@contextmanager
def heuristic_only():
    """Force the non-enumerating code paths (coordinate ascent) on any problem size."""
    with mock.patch.object(Regions, "max_enumeration", 0):
        yield


def F(prior, Q: torch.Tensor, policy, state) -> float:
    """The M-step objective sum_s Q[s, pi_s] + log p(pi, z, c)."""
    S, A = Q.shape
    return float(Q[torch.arange(S), torch.as_tensor(policy)].sum()) + \
        prior.log_joint(policy, state, A)


def joint_oracle(prior, pi, z, c, A: int) -> float:
    """log p(pi, z, c) from the formulas of the docstring, in plain Python."""
    eps = prior.epsilon
    value = 0.0
    for (i, j), w in zip(prior.edges.tolist(), prior.weights.tolist(), strict=True):
        value += prior.beta * w * (z[i] == z[j])
    if isinstance(prior, RegionsCRP):
        S = len(pi)
        sizes = [list(z).count(k) for k in set(z)]
        value += len(sizes) * math.log(prior.alpha) + sum(math.lgamma(n) for n in sizes)
        value += math.lgamma(prior.alpha) - math.lgamma(prior.alpha + S)
    for s, a in enumerate(pi):
        p = (1 - eps) * (a == c[z[s]]) + eps / A
        value += math.log(p) if p > 0 else -math.inf
    return value


def all_states(prior, S: int, A: int):
    """Every (z, c) of a tiny problem."""
    K = prior._n_labels(S)
    for z in itertools.product(range(K), repeat=S):
        for c in itertools.product(range(A), repeat=K):
            yield z, c


def components_per_region(labels: np.ndarray, edges: np.ndarray) -> dict[int, int]:
    S = len(labels)
    out = {}
    for k in np.unique(labels):
        inside = (labels[edges[:, 0]] == k) & (labels[edges[:, 1]] == k)
        e = edges[inside]
        graph = csr_array((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(S, S))
        _, comp = connected_components(graph, directed=False)
        out[int(k)] = len(np.unique(comp[labels == k]))
    return out


PATH4 = [[0, 1], [1, 2], [2, 3]]
GRID22 = [[0, 1], [0, 2], [1, 3], [2, 3]]
TRIANGLE_PLUS = [[0, 1], [1, 2], [0, 2]]  # state 3 isolated


# ------------------------------------------------------------------------------- the profile


@pytest.mark.parametrize("edges, S", [(PATH4, 4), (GRID22, 4), (TRIANGLE_PLUS, 4), (PATH4, 5)])
@pytest.mark.parametrize("K, eps, A", [(1, 0.1, 3), (2, 0.0, 2), (2, 0.2, 3), (3, 0.05, 2)])
def test_profile_log_prob_is_the_max_over_z_and_c(edges, S, K, eps, A):
    prior = Regions(edges, K, beta=0.7, epsilon=eps, weights=np.linspace(0.5, 1.5, len(edges)))
    rng = np.random.default_rng(S * 100 + K * 10 + A)
    policies = torch.as_tensor(rng.integers(0, A, size=(6, S)))
    states = list(all_states(prior, S, A))
    many = prior.log_prob_many(policies, A)
    for n, pi in enumerate(policies.tolist()):
        best = max(joint_oracle(prior, pi, z, c, A) for z, c in states)
        assert rel_close(prior.log_prob(torch.tensor(pi), A), best)
        assert rel_close(float(many[n]), best)
        state = prior.start(torch.tensor(pi), A)
        assert isinstance(state, RegionState)
        assert state.labels.shape == (S,) and state.actions.shape == (K,)
        assert rel_close(prior.log_joint(torch.tensor(pi), state, A), best)
        assert rel_close(prior.log_joint(torch.tensor(pi), state, A),
                         joint_oracle(prior, pi, state.labels.tolist(), state.actions.tolist(),
                                      A))
        with heuristic_only():  # coordinate ascent: a lower bound, exact here in practice
            fresh = Regions(edges, K, beta=0.7, epsilon=eps,
                            weights=np.linspace(0.5, 1.5, len(edges)))
            heuristic = fresh.log_prob(torch.tensor(pi), A)
        assert heuristic <= best + 1e-12 or rel_close(heuristic, best)


@pytest.mark.parametrize("edges", [PATH4[:2], GRID22[:3]])
@pytest.mark.parametrize("alpha, eps, max_regions", [(1.0, 0.1, None), (0.3, 0.0, 2),
                                                     (4.0, 0.3, None)])
def test_crp_profile_log_prob_is_the_max_over_z_and_c(edges, alpha, eps, max_regions):
    S, A = 1 + max(max(e) for e in edges), 2
    prior = RegionsCRP(edges, alpha=alpha, beta=0.8, epsilon=eps, max_regions=max_regions)
    states = list(all_states(prior, S, A))
    for pi in itertools.product(range(A), repeat=S):
        best = max(joint_oracle(prior, pi, z, c, A) for z, c in states)
        assert rel_close(prior.log_prob(torch.tensor(pi), A), best)
        state = prior.start(torch.tensor(pi), A)
        assert rel_close(prior.log_joint(torch.tensor(pi), state, A), best)


def test_crp_is_invariant_to_relabelling():
    prior = RegionsCRP(GRID22, alpha=0.5, beta=1.0, epsilon=0.1)
    pi = torch.tensor([0, 1, 0, 1])
    a = prior.log_joint(pi, (torch.tensor([0, 1, 0, 1]), torch.tensor([0, 1, 0, 0])), 2)
    b = prior.log_joint(pi, (torch.tensor([3, 2, 3, 2]), torch.tensor([0, 0, 1, 0])), 2)
    assert rel_close(a, b)


def test_heuristic_start_on_a_larger_grid_finds_the_quadrants():
    env = GridWorld(6, 6)
    r, c = env.coords[:, 0], env.coords[:, 1]
    pi = torch.where(r < 3, torch.where(c < 3, 3, 1), torch.where(c >= 3, 2, 0)).long()
    for prior in (Regions(env.neighbors, 4, beta=1.0), RegionsCRP(env.neighbors, alpha=1.0)):
        state = prior.start(pi, 4)
        labels = state.labels.numpy()
        # each quadrant is one region with the quadrant's action
        assert state.n_used == 4
        assert torch.equal(state.actions[state.labels], pi)
        assert set(components_per_region(labels, env.neighbors.numpy()).values()) == {1}
        assert rel_close(prior.log_prob(pi, 4), prior.log_joint(pi, state, 4))


# ------------------------------------------------------------------------------- the M-step


def random_instance(data, S, A):
    pairs = [(i, j) for i in range(S) for j in range(i + 1, S)]
    chosen = data.draw(st.lists(st.sampled_from(pairs), max_size=8, unique=True)
                       if pairs else st.just([]), label="edges")
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31 - 1), label="rng"))
    Q = rng.normal(size=(S, A)) * data.draw(st.sampled_from([0.3, 3.0]), label="scale")
    Q[rng.random((S, A)) < 0.25] = -math.inf
    return chosen, torch.as_tensor(Q), rng


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), S=st.integers(1, 7), A=st.integers(1, 4), K=st.integers(1, 3),
       eps=st.sampled_from([0.0, 0.05, 0.5]), beta=st.sampled_from([0.0, 0.4, 2.5]),
       crp=st.booleans(), exact=st.booleans(), solver=st.sampled_from(["expansion", "icm", "bp"]))
def test_m_step_joint_never_decreases_F(data, S, A, K, eps, beta, crp, exact, solver):
    edges, Q, rng = random_instance(data, S, A)
    with (mock.patch.object(Regions, "max_enumeration",
                            Regions.max_enumeration if exact else 0)):
        if crp:
            prior = RegionsCRP(edges, alpha=float(rng.choice([0.2, 2.0])), beta=beta,
                               epsilon=eps, max_regions=int(rng.choice([K, S])), solver=solver)
        else:
            prior = Regions(edges, K, beta=beta, epsilon=eps, solver=solver)
        Kl = prior._n_labels(S)
        current = torch.as_tensor(rng.integers(0, A, S))
        state = RegionState(torch.as_tensor(rng.integers(0, Kl, S)),
                            torch.as_tensor(rng.integers(0, A, Kl)))
        before = F(prior, Q, current, state)
        policy, new_state = prior.m_step_joint(Q, current, state)
        after = F(prior, Q, policy, new_state)
        assert policy.shape == (S,) and policy.dtype == torch.int64
        assert new_state.labels.shape == (S,) and new_state.actions.shape == (Kl,)
        if math.isfinite(before):
            assert after >= before - RTOL * (1 + abs(before)), (before, after)
        # from its own output the M-step stays put or improves
        again = F(prior, Q, *prior.m_step_joint(Q, policy, new_state))
        if math.isfinite(after):
            assert again >= after - RTOL * (1 + abs(after))
        # no current policy: a valid result not worse than from the random state
        policy0, state0 = prior.m_step_joint(Q)
        assert policy0.shape == (S,)
        F0 = F(prior, Q, policy0, state0)
        if exact and math.isfinite(after):
            assert F0 >= after - RTOL * (1 + abs(after))
        # the stateless m_step starts from start(current)
        start = F(prior, Q, current, prior.start(current, A))
        stateless = F(prior, Q, prior.m_step(Q, current), None)
        if math.isfinite(start):
            assert stateless >= start - RTOL * (1 + abs(start))


@pytest.mark.parametrize("crp", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_exact_m_step_is_the_global_maximum(seed, crp):
    rng = np.random.default_rng(seed)
    S, A = 4, 2
    Q = torch.as_tensor(rng.normal(size=(S, A)) * 2)
    Q[0, 1] = -math.inf
    prior = (RegionsCRP(GRID22, alpha=0.7, beta=0.5, epsilon=0.1, max_regions=2) if crp else
             Regions(GRID22, 2, beta=0.5, epsilon=0.1))
    best = max(F(prior, Q, torch.tensor(pi), (torch.tensor(z), torch.tensor(c)))
               for pi in itertools.product(range(A), repeat=S)
               for z, c in all_states(prior, S, A))
    policy, state = prior.m_step_joint(Q)
    assert rel_close(F(prior, Q, policy, state), best)
    policy, state = prior.m_step_joint(Q, torch.tensor([0, 1, 1, 0]))
    assert rel_close(F(prior, Q, policy, state), best)


def test_crp_m_step_opens_and_closes_regions():
    env = GridWorld(4, 6)
    c = env.coords[:, 1]
    strong = torch.where(c[:, None] < 3, torch.tensor([[0.0, -20, -20, -20]]),
                         torch.tensor([[-20.0, -20, -20, 0]])).double()
    with heuristic_only():
        prior = RegionsCRP(env.neighbors, alpha=1.0, beta=1.0, epsilon=0.05)
        # starting from one region, the data make it open a second one
        one = RegionState(torch.zeros(24, dtype=torch.long), torch.zeros(24, dtype=torch.long))
        policy, state = prior.m_step_joint(strong, torch.zeros(24, dtype=torch.long), one)
        assert state.n_used == 2
        assert torch.equal(policy, torch.where(c < 3, 0, 3))
        # flat data: the CRP and the coupling close every region but one
        flat = torch.zeros(24, 4, dtype=torch.float64)
        many = RegionState(torch.arange(24), torch.arange(24) % 4)
        policy, state = prior.m_step_joint(flat, torch.arange(24) % 4, many)
        assert state.n_used == 1
        assert len(torch.unique(policy)) == 1


def test_open_step_lets_regions_use_a_new_action():
    env = GridWorld(3, 6)
    c = env.coords[:, 1]
    Q = torch.where(c[:, None] < 3, torch.tensor([[0.0, -9, -9, -9]]),
                    torch.tensor([[-9.0, -9, 0, -9]])).double()
    with heuristic_only():
        prior = Regions(env.neighbors, 3, beta=1.0, epsilon=0.05)
        start = RegionState(torch.zeros(18, dtype=torch.long), torch.zeros(3, dtype=torch.long))
        policy, state = prior.m_step_joint(Q, torch.zeros(18, dtype=torch.long), start)
    assert torch.equal(policy, torch.where(c < 3, 0, 2))
    assert torch.equal(state.actions[state.labels], policy)


# ------------------------------------------------------------------------------- epsilon


def test_epsilon_zero_makes_the_policy_piecewise_constant():
    env = GridWorld(3, 4)
    rng = np.random.default_rng(0)
    Q = torch.as_tensor(rng.normal(size=(12, 4)) * 3)
    for K in (1, 2, 3):
        prior = Regions(env.neighbors, K, beta=0.5, epsilon=0.0)
        policy, state = prior.m_step_joint(Q)
        assert torch.equal(state.actions[state.labels], policy)
        assert len(torch.unique(policy)) <= K
        assert math.isfinite(prior.log_prob(policy, 4))
    # K = 1: the one action with the largest column sum
    policy, _ = Regions(env.neighbors, 1, epsilon=0.0).m_step_joint(Q)
    assert torch.equal(policy, torch.full((12,), int(Q.sum(0).argmax())))
    # more distinct actions than regions is impossible
    assert Regions(env.neighbors, 2, epsilon=0.0).log_prob(torch.arange(12) % 3, 4) == -math.inf


def test_epsilon_near_one_is_nearly_uniform():
    env = GridWorld(3, 3)
    rng = np.random.default_rng(1)
    Q = torch.as_tensor(rng.normal(size=(9, 4)) * 5)
    prior = Regions(env.neighbors, 2, beta=0.0, epsilon=1 - 1e-9)
    policy, _ = prior.m_step_joint(Q)
    assert torch.equal(policy, Q.argmax(-1))
    assert prior.log_prob(torch.zeros(9, dtype=torch.long), 4) == pytest.approx(
        prior.log_prob(torch.arange(9) % 4, 4), abs=1e-6)


# ------------------------------------------------------------------------------- EM


def tiny_problem(seed: int):
    env = GridWorld(2, 3, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    expert = torch.tensor([3, 3, 1, 3, 3, 0])  # a "right" region and a column that turns
    return env, model, model.simulate(expert, 3, 5, seed=seed)


TINY_PRIORS = pytest.mark.parametrize("make", [
    lambda env: Regions(env.neighbors, 2, beta=1.0, epsilon=0.1),
    lambda env: Regions(env.neighbors, 2, beta=0.5, epsilon=0.0),
    lambda env: Regions(env.neighbors, 3, beta=2.0, epsilon=0.3),
    lambda env: RegionsCRP(env.neighbors, alpha=0.5, beta=1.0, epsilon=0.1),
], ids=["K2", "K2-eps0", "K3", "CRP"])


@pytest.mark.parametrize("seed", [0, 1, 3])
@TINY_PRIORS
def test_map_em_reaches_the_brute_force_map(seed, make):
    """MAP-EM (joint over pi and the regions) attains the brute-force maximum of
    ``log p(y | pi) + log_prob(pi)`` (the profile prior). EM is local in pi: with 8 restarts,
    seed 2 stops 1.18 nats short at eps = 0 and seed 4 0.11 nats short at K = 2 (16 restarts
    reach the MAP, which is a fixed point, see the next test)."""
    env, model, demos = tiny_problem(seed)
    prior = make(env)
    bf = inference.brute_force(model, demos, prior)
    objective = bf.log_likelihood + prior.log_prob_many(bf.policies, env.n_actions)
    result = inference.em(model, demos, prior, n_restarts=8, seed=0)
    assert rel_close(result.log_posterior, float(objective.max())), \
        (result.log_posterior, float(objective.max()))
    # the reported value is the log-likelihood plus log p(pi, z, c) at the returned state
    assert isinstance(result.prior_state, RegionState)
    ll = float(model.log_likelihood(demos, result.policy).sum())
    assert rel_close(result.log_posterior,
                     ll + prior.log_joint(result.policy, result.prior_state, env.n_actions))
    history = result.history
    for k in range(1, len(history)):
        assert history[k] >= history[k - 1] - RTOL * abs(history[k - 1]), history


@pytest.mark.parametrize("seed", [2, 4])
@TINY_PRIORS
def test_the_brute_force_map_is_a_fixed_point_of_map_em(seed, make):
    env, model, demos = tiny_problem(seed)
    prior = make(env)
    bf = inference.brute_force(model, demos, prior)
    objective = bf.log_likelihood + prior.log_prob_many(bf.policies, env.n_actions)
    best = int(objective.argmax())
    result = inference.em(model, demos, prior, init=bf.policies[best])
    assert rel_close(result.log_posterior, float(objective[best]))


@pytest.mark.parametrize("eps", [0.1, 0.0])
def test_the_ascent_alone_reaches_the_brute_force_map_mostly(eps):
    """Without enumeration (start and M-step by coordinate ascent only) MAP-EM never beats the
    brute-force MAP and reaches it on most seeds."""
    reached = 0
    for seed in range(3):
        env, model, demos = tiny_problem(seed)
        exact = Regions(env.neighbors, 2, beta=0.5, epsilon=eps)
        bf = inference.brute_force(model, demos, exact)
        best = float((bf.log_likelihood + exact.log_prob_many(bf.policies, 4)).max())
        with heuristic_only():
            prior = Regions(env.neighbors, 2, beta=0.5, epsilon=eps)
            result = inference.em(model, demos, prior, n_restarts=8, seed=0, search="local")
        assert result.log_posterior <= best + RTOL * abs(best)
        reached += rel_close(result.log_posterior, best)
    assert reached >= 2


def test_em_history_is_non_decreasing_on_a_larger_grid_and_regions_are_contiguous():
    env = GridWorld(6, 6, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    r, c = env.coords[:, 0], env.coords[:, 1]
    expert = torch.where(c < 3, 1, torch.where(r < 3, 3, 0)).long()
    demos = model.simulate(expert, 10, 10, seed=0)
    prior = Regions(env.neighbors, 3, beta=3.0, epsilon=0.05)
    result = inference.em(model, demos, prior, n_restarts=2, seed=0)
    history = result.history
    for k in range(1, len(history)):
        assert history[k] >= history[k - 1] - RTOL * abs(history[k - 1]), history
    labels = result.prior_state.labels.numpy()
    assert set(components_per_region(labels, env.neighbors.numpy()).values()) == {1}
    assert len(np.unique(labels)) == 3
    assert inference.policy_accuracy(result.policy, expert) >= 0.9
    # EM from the expert stays monotone and keeps region-shaped policies
    from_expert = inference.em(model, demos, prior, init=expert)
    for k in range(1, len(from_expert.history)):
        assert from_expert.history[k] >= from_expert.history[k - 1] - \
            RTOL * abs(from_expert.history[k - 1])


# ------------------------------------------------------------------------------- API


def test_state_unpacks_and_from_coords_matches_the_grid():
    env = GridWorld(2, 3)
    prior = Regions.from_coords(env.coords, 2, radius=1.0, length_scale=1e6)
    got = {tuple(e) for e in prior.edges.tolist()}
    assert got == {tuple(sorted(e)) for e in env.neighbors.tolist()}
    assert torch.allclose(prior.weights, torch.ones(len(got), dtype=torch.float64))
    z, c = prior.start(torch.tensor([0, 0, 1, 0, 0, 1]), 4)
    assert z.dtype == c.dtype == torch.int64
    crp = RegionsCRP.from_coords(env.coords, alpha=2.0, radius=1.0)
    assert len(crp.edges) == len(got)
    assert "Regions(" in repr(prior) and "RegionsCRP(" in repr(crp)
    assert set(priors.__all__) >= {"Regions", "RegionsCRP", "RegionState"}
    # state None in log_joint means the profile
    pi = torch.tensor([0, 0, 1, 0, 0, 1])
    assert prior.log_joint(pi, None, 4) == prior.log_prob(pi, 4)


@pytest.mark.parametrize("build", [
    lambda: Regions(PATH4, 0),
    lambda: Regions(PATH4, 1.5),
    lambda: Regions(PATH4, True),
    lambda: Regions(PATH4, 2, beta=-1.0),
    lambda: Regions(PATH4, 2, beta=math.nan),
    lambda: Regions(PATH4, 2, epsilon=1.0),
    lambda: Regions(PATH4, 2, epsilon=-0.1),
    lambda: Regions(PATH4, 2, epsilon=math.nan),
    lambda: Regions(PATH4, 2, weights=[1.0, 2.0]),
    lambda: Regions(PATH4, 2, weights=[1.0, -2.0, 1.0]),
    lambda: Regions(PATH4, 2, solver="magic"),
    lambda: Regions([[0.0, 1.0]], 2),
    lambda: Regions([[0, 1, 2]], 2),
    lambda: Regions([[1, 1]], 2),
    lambda: Regions([[-1, 1]], 2),
    lambda: Regions(None, 2),
    lambda: RegionsCRP(PATH4, alpha=0.0),
    lambda: RegionsCRP(PATH4, alpha=math.inf),
    lambda: RegionsCRP(PATH4, max_regions=0),
    lambda: Regions.from_coords([[0.0, 0.0], [0.0, 1.0]], 2, radius=-1.0),
])
def test_bad_arguments_raise_model_error(build):
    with pytest.raises(ModelError):
        build()


def test_bad_calls_raise_model_error():
    prior = Regions(PATH4, 2)
    Q = torch.zeros(4, 3, dtype=torch.float64)
    calls = [
        lambda: prior.log_prob(torch.tensor([0, 1, 2]), 3),  # graph refers to state 3
        lambda: prior.log_prob(torch.tensor([0, 1, 2, 3]), 3),  # action 3 of 3
        lambda: prior.log_prob(torch.tensor([0.0, 1, 2, 0]), 3),
        lambda: prior.log_joint(torch.tensor([0, 1, 2, 0]), (torch.zeros(4, dtype=torch.long),
                                                             torch.zeros(3, dtype=torch.long)), 3),
        lambda: prior.log_joint(torch.tensor([0, 1, 2, 0]), (torch.full((4,), 2),
                                                             torch.zeros(2, dtype=torch.long)), 3),
        lambda: prior.log_joint(torch.tensor([0, 1, 2, 0]), "nope", 3),
        lambda: prior.m_step_joint(torch.full((4, 3), math.nan)),
        lambda: prior.m_step_joint(torch.full((4, 3), math.inf)),
        lambda: prior.m_step_joint(torch.zeros(3, 3)),  # too few states for the graph
        lambda: prior.m_step_joint(Q, torch.tensor([0, 1, 2])),
        lambda: prior.m_step_joint(Q, torch.tensor([0, 1, 2, 0]),
                                   (torch.zeros(4, dtype=torch.long), torch.zeros(5))),
        lambda: prior.log_prob_many(torch.zeros(0, 4, dtype=torch.long), 3),
    ]
    for call in calls:
        with pytest.raises(ModelError):
            call()


def test_rows_impossible_everywhere_do_not_crash():
    prior = Regions(PATH4, 2, epsilon=0.0)
    Q = torch.zeros(4, 2, dtype=torch.float64)
    Q[1] = -math.inf
    Q[2, 0] = -math.inf
    policy, state = prior.m_step_joint(Q)
    assert policy.shape == (4,)
    assert policy[2] == 1

"""Exercises of tutorial 08, EM (2x3 GridWorld, slip 0.2, NeighborNoise 0.7)."""

from __future__ import annotations

import itertools

import torch

import models

from . import close, exercise

ENV = models.GridWorld(2, 3, slip=0.2)
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, p_correct=0.7))
UP, DOWN, LEFT, RIGHT = range(4)
TRUTH = torch.tensor([RIGHT, RIGHT, DOWN, UP, LEFT, LEFT])
PI_OLD = torch.tensor([UP, UP, LEFT, RIGHT, DOWN, UP])
SMALL = MODEL.simulate(TRUTH, n_trajectories=2, length=5, seed=1)


def _verify_1(q_table) -> None:
    assert callable(q_table), "the answer is a function q_table(N, T)"
    walled = models.GridWorld(2, 3, walls=[(1, 1)], slip=0.0)
    model = models.PolicyRecognition(walled, models.NeighborNoise(walled, 0.8))
    policy = torch.tensor([RIGHT, DOWN, UP, RIGHT, UP])
    demos = model.simulate(policy, n_trajectories=3, length=6, seed=0)
    N = model.posterior(demos, policy).transition_counts
    got = torch.as_tensor(q_table(N, walled.transitions), dtype=torch.float64)
    expected = model.statistics(demos, policy).q
    assert got.shape == expected.shape, f"Q has shape (S, A) = {tuple(expected.shape)}"
    same = torch.isclose(got, expected, rtol=0, atol=1e-9) | (got == expected)
    assert bool(same.all()), f"Q differs from the E-step's table:\n{got}\nexpected\n{expected}"


def _solution_q_table(N, T):
    return torch.xlogy(N.unsqueeze(0), T).sum(-1).T


def _naive_q_table(N, T):
    return (N.unsqueeze(0) * T.log()).sum(-1).T  # 0 * -inf = nan


def _verify_2(soft_step) -> None:
    assert callable(soft_step), "the answer is a function soft_step(demos, w)"
    demos = MODEL.simulate(TRUTH, n_trajectories=4, length=8, seed=0)
    gen = torch.Generator().manual_seed(0)
    w = torch.rand(ENV.n_states, ENV.n_actions, generator=gen, dtype=torch.float64) + 0.2
    w = w / w.sum(-1, keepdim=True)
    for _ in range(3):
        got = torch.as_tensor(soft_step(demos, w), dtype=torch.float64)
        C = MODEL.statistics(demos, w).action_counts
        expected = C / C.sum(-1, keepdim=True)
        assert torch.allclose(got, expected, rtol=0, atol=1e-9), (
            "the soft M-step normalises the expected action counts "
            "C[s, a] = w[s, a] sum_j T[a, s, j] N[s, j] / T_w[s, j]")
        w = got


def _solution_soft_step(demos, w):
    T = ENV.transitions
    N = MODEL.posterior(demos, w).transition_counts
    T_w = torch.einsum("sa,asj->sj", w, T)
    ratio = torch.where(T_w > 0, N / T_w, torch.zeros_like(N))
    C = w * torch.einsum("asj,sj->sa", T, ratio)
    return C / C.sum(-1, keepdim=True)


def _forgets_the_prior_weight(demos, w):
    T = ENV.transitions
    N = MODEL.posterior(demos, w).transition_counts
    C = torch.einsum("asj,sj->sa", T, N)  # no w, no 1 / T_w
    return C / C.sum(-1, keepdim=True)


def _path_entropy() -> float:
    """H(p(s | y, pi_old)) summed over the trajectories, by enumerating every path."""
    S, T = ENV.n_states, ENV.transitions
    O, p1 = MODEL.observation.probs, MODEL.initial
    total = 0.0
    for y in SMALL.observations:
        paths = torch.tensor(list(itertools.product(range(S), repeat=len(y))))
        log_joint = (p1[paths[:, 0]].log() + O[paths, y].log().sum(-1)
                     + T[PI_OLD[paths[:, :-1]], paths[:, :-1], paths[:, 1:]].log().sum(-1))
        q = torch.softmax(log_joint, 0)
        total += float(-torch.xlogy(q, q).sum())
    return total


def _verify_3(answer) -> None:
    close(answer, _path_entropy(), 1e-8, "H(q) over the state paths of both trajectories")


def _solution_entropy() -> float:
    ll = float(MODEL.log_likelihood(SMALL, PI_OLD).sum())
    stats = MODEL.statistics(SMALL, PI_OLD)
    gamma = MODEL.posterior(SMALL, PI_OLD).state_marginals  # (B, T, S)
    log_e = MODEL.observation_log_likelihood(SMALL)  # (B, T, S)
    const = float(torch.where(gamma > 0, gamma * log_e, 0.0).sum()  # 0 log 0 = 0
                  + torch.xlogy(gamma[:, 0], MODEL.initial).sum())
    expected = const + float(stats.q[torch.arange(ENV.n_states), PI_OLD].sum())
    return ll - expected


check_exercise_1 = exercise("exercise 1 of tutorial 08", _verify_1,
                            lambda: _solution_q_table, lambda: _naive_q_table)
check_exercise_2 = exercise("exercise 2 of tutorial 08", _verify_2,
                            lambda: _solution_soft_step, lambda: _forgets_the_prior_weight)
check_exercise_3 = exercise("exercise 3 of tutorial 08", _verify_3, _solution_entropy,
                            lambda: float(MODEL.log_likelihood(SMALL, PI_OLD).sum()))

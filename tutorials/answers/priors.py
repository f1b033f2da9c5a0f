"""Exercises of tutorial 10, priors and MAP (8x8 GridWorld with a wall, goal-seeking expert)."""

from __future__ import annotations

import torch

import models
import pgm.mrf as mrf
from models.planning import goal_reward, shortest_path_policy, value_iteration
from models.priors import Categorical, GoalDirected

from . import close, exercise

WALLS = [(4, c) for c in range(2, 8)]
ENV = models.GridWorld(8, 8, walls=WALLS, slip=0.1)
TRUTH = shortest_path_policy(ENV, (7, 5))
GOALS = [ENV.state_of(7, 5), ENV.state_of(0, 7)]


def _verify_1(m_step) -> None:
    assert callable(m_step), "the answer is a function categorical_m_step(Q, log_p)"
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        Q = torch.randn(12, 4, generator=gen, dtype=torch.float64) * 3
        Q[:4] = 0.0  # states without evidence: the prior decides
        probs = torch.rand(4, generator=gen, dtype=torch.float64) + 0.05
        probs = probs / probs.sum()
        got = torch.as_tensor(m_step(Q, probs.log()))
        expected = Categorical(probs.tolist()).m_step(Q, torch.zeros(12, dtype=torch.long))
        assert torch.equal(got.long(), expected), (
            f"your M-step {got.tolist()}, the prior's {expected.tolist()}: "
            f"argmax_a Q[s, a] + log p(a), state by state")


def _energy_of_icm() -> float:
    grid = models.GridWorld(30, 30)
    g = torch.Generator().manual_seed(0)
    U = torch.randn(grid.n_states, 4, dtype=torch.float64, generator=g)
    w = torch.ones(len(grid.neighbors), dtype=torch.float64)
    labels = mrf.icm(U, grid.neighbors, w, 0.8)
    f_up = float(U.max(-1).values.sum()) + 0.8 * len(grid.neighbors)
    return f_up - mrf.potts_score(U, grid.neighbors, w, 0.8, labels)


def _verify_2(answer) -> None:
    close(answer, _energy_of_icm(), 1e-6, "E = F_up - F of ICM's labelling")


def _goal_posterior(beta: float = 3.0) -> float:
    logs = []
    for goal in GOALS:
        reward, terminal = goal_reward(ENV, goal)
        q = value_iteration(ENV, reward, terminal=terminal, gamma=0.95)
        log_p = torch.log_softmax(beta * q, -1)  # (S, A) p(pi_s = a | g)
        logs.append(log_p[torch.arange(ENV.n_states), TRUTH].sum())
    return float(torch.softmax(torch.stack(logs), 0)[0])


def _verify_3(answer) -> None:
    expected = float(GoalDirected(ENV, GOALS, beta=3.0).hypothesis_posterior(TRUTH)[0])
    close(answer, expected, 1e-9, "p(g = (7, 5) | pi) = p(g) prod_s p(pi_s | g) / sum over g")


check_exercise_1 = exercise("exercise 1 of tutorial 10", _verify_1,
                            lambda: lambda Q, log_p: (Q + log_p).argmax(-1),
                            lambda: lambda Q, log_p: Q.argmax(-1))
check_exercise_2 = exercise("exercise 2 of tutorial 10", _verify_2, _energy_of_icm,
                            lambda: -_energy_of_icm())
check_exercise_3 = exercise("exercise 3 of tutorial 10", _verify_3, _goal_posterior,
                            lambda: 0.5)

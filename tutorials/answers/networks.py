"""Exercises of tutorial 02, the Bayesian network (3x3 GridWorld, slip 0.1, NeighborNoise 0.6)."""

from __future__ import annotations

import math
import re

import pyro.poutine as poutine
import torch

import models
import pgm

from . import close, exercise

ENV = models.GridWorld(3, 3, slip=0.1)
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, p_correct=0.6))
UP, DOWN, LEFT, RIGHT = range(4)
PATROL = torch.tensor([RIGHT, RIGHT, DOWN, UP, UP, DOWN, UP, LEFT, LEFT])


# ---------------------------------------------------------------- 1: the size of the network
def _drawn_size(T: int) -> tuple[int, int]:
    demo = MODEL.simulate(PATROL, n_trajectories=1, length=T, seed=T)
    graph = pgm.render.network(MODEL.pyro_model, demo, PATROL, parameters={"π": "a_*"})
    nodes = re.findall(r"^\s*(\S+) \[label", graph.source, flags=re.M)
    return len(nodes), len(re.findall(r" -> ", graph.source))


def _verify_1(size) -> None:
    assert callable(size), "the answer is a function size(T) -> (nodes, edges)"
    for T in (2, 3, 5):
        got, drawn = tuple(int(v) for v in size(T)), _drawn_size(T)
        assert got == drawn, f"T = {T}: you say (nodes, edges) = {got}, the drawing has {drawn}"


# ---------------------------------------------------------------- 2: a stochastic policy
def _solution_log_joint(s, a, y, pi) -> float:
    T, O = ENV.transitions, MODEL.observation.probs
    s, a, y = torch.as_tensor(s), torch.as_tensor(a), torch.as_tensor(y)
    n = len(s)
    return float(MODEL.initial[s[0]].log() + O[s, y].log().sum()
                 + pi[s[:-1], a[:n - 1]].log().sum() + T[a[:n - 1], s[:-1], s[1:]].log().sum())


def _forgets_the_policy(s, a, y, pi) -> float:
    return _solution_log_joint(s, a, y, torch.ones_like(pi))


def _verify_2(log_joint) -> None:
    assert callable(log_joint), "the answer is a function log_joint(s, a, y, pi) -> float"
    gen = torch.Generator().manual_seed(0)
    pi = torch.rand(ENV.n_states, ENV.n_actions, generator=gen, dtype=torch.float64) + 0.1
    pi = pi / pi.sum(-1, keepdim=True)
    demos = MODEL.simulate(pi, n_trajectories=3, length=5, seed=1)
    for b in range(3):
        s, a, y = demos.states[b], demos.actions[b], demos.observations[b]
        one = demos[b:b + 1]
        data = {f"s_{t}": s[t] for t in range(len(s))}
        data |= {f"a_{t}": a[t] for t in range(len(s) - 1)}
        trace = poutine.trace(poutine.condition(MODEL.pyro_model, data=data)).get_trace(one, pi)
        close(log_joint(s, a, y, pi), float(trace.log_prob_sum()), 1e-9,
              f"log p(s, a, y | pi) of trajectory {b} (one factor per node: p1, p(y|s), "
              f"pi(a|s) and T for each step; the last action has no factor)")


# ---------------------------------------------------------------- 3: a likelihood by hand
Y_CELLS = [(0, 0), (0, 1)]


def _likelihood(with_initial: bool) -> float:
    y = [ENV.state_of(*c) for c in Y_CELLS]
    T, O = ENV.transitions, MODEL.observation.probs
    p1 = MODEL.initial if with_initial else torch.ones(ENV.n_states, dtype=torch.float64)
    return float(sum(p1[s1] * O[s1, y[0]] * T[PATROL[s1], s1, s2] * O[s2, y[1]]
                     for s1 in range(ENV.n_states) for s2 in range(ENV.n_states)))


def _verify_3(answer) -> None:
    y = torch.tensor([ENV.state_of(*c) for c in Y_CELLS])
    expected = math.exp(float(MODEL.log_likelihood(models.Demonstrations([y]), PATROL)[0]))
    close(answer, expected, 1e-12, "p(y_1 = (0,0), y_2 = (0,1) | patrol): sum over s_1 and s_2 "
                                   "of p1(s_1) p(y_1|s_1) T[pi(s_1), s_1, s_2] p(y_2|s_2)")


check_exercise_1 = exercise("exercise 1 of tutorial 02", _verify_1,
                            lambda: lambda T: (3 * T, 5 * T - 4), lambda: lambda T: (3 * T, 4 * T))
check_exercise_2 = exercise("exercise 2 of tutorial 02", _verify_2,
                            lambda: _solution_log_joint, lambda: _forgets_the_policy)
check_exercise_3 = exercise("exercise 3 of tutorial 02", _verify_3,
                            lambda: _likelihood(True), lambda: _likelihood(False))

"""Exercises of tutorial 06, numerics (3x3 patrol, NeighborNoise 0.6)."""

from __future__ import annotations

import math

import numpy as np
import torch

import models

from . import exercise

ENV = models.GridWorld(3, 3, slip=0.1)
PATROL = torch.tensor([3, 3, 1, 0, 0, 1, 0, 2, 2])
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, p_correct=0.6))
DEMO = MODEL.simulate(PATROL, n_trajectories=1, length=300, seed=0)


def _first_zero_float32() -> int:
    """The step at which the plain float32 forward recursion's sum first becomes 0."""
    y = DEMO.observations[0]
    P = MODEL.transition_matrix(PATROL).float()
    e = MODEL.observation.probs[:, y].T.float()
    alpha = MODEL.initial.float() * e[0]
    for t in range(1, len(y)):
        alpha = (alpha @ P) * e[t]
        if float(alpha.sum()) == 0.0:
            return t
    raise AssertionError("the float32 recursion did not underflow")


def _rate(n: int = 100) -> float:
    """log p(y_1..n) / n: the average log-likelihood per step of the first n steps."""
    prefix = models.Demonstrations([DEMO.observations[0][:n]])
    return float(MODEL.log_likelihood(prefix, PATROL)[0]) / n


def _verify_1(answer) -> None:
    observed = _first_zero_float32()
    assert abs(int(answer) - observed) <= 0.15 * observed, (
        f"the float32 recursion underflows at step {observed}; your prediction {answer} is off "
        f"by more than 15%: the smallest positive float32 is about 1.4e-45")


def _solution_1() -> int:
    return round(math.log(float(np.finfo(np.float32).smallest_subnormal)) / _rate())


def _verify_2(logsumexp) -> None:
    assert callable(logsumexp), "the answer is a function logsumexp(x) of a 1-D tensor"
    cases = [torch.tensor([1000.0, 1000.0]), torch.tensor([-1000.0, -1001.0]),
             torch.tensor([0.0, -math.inf]), torch.tensor([-math.inf, -math.inf]),
             torch.tensor([3.0, 1e-3, -50.0])]
    for x in cases:
        x = x.double()
        got, expected = float(logsumexp(x)), float(torch.logsumexp(x, 0))
        ok = got == expected or abs(got - expected) <= 1e-12 * max(1.0, abs(expected))
        assert ok, f"logsumexp({x.tolist()}) = {got}, expected {expected}"


def _solution_logsumexp(x):
    m = x.max()
    if m == -math.inf:
        return m
    return m + (x - m).exp().sum().log()


def _naive_logsumexp(x):
    return x.exp().sum().log()


def _verify_3(answer) -> None:
    y = DEMO.observations[0]
    prefix = [float(MODEL.log_likelihood(models.Demonstrations([y[:n]]), PATROL)[0])
              for n in (5, 6)]
    expected = prefix[1] - prefix[0]
    assert abs(float(answer) - expected) < 1e-9, (
        f"log p(y_6 | y_1..5) = {expected:.6f}, not {float(answer):.6f}: it is the log of the "
        f"sixth normaliser of the scaled forward recursion")


def _normaliser(t: int) -> float:
    y = DEMO.observations[0]
    P, e = MODEL.transition_matrix(PATROL), MODEL.observation.probs[:, y].T
    f = MODEL.initial * e[0]
    c = [f.sum()]
    f = f / c[0]
    for s in range(1, t + 1):
        f = (f @ P) * e[s]
        c.append(f.sum())
        f = f / c[-1]
    return float(c[t].log())


check_exercise_1 = exercise("exercise 1 of tutorial 06", _verify_1, _solution_1,
                            lambda: round(math.log(float(np.finfo(np.float64).tiny)) / _rate()))
check_exercise_2 = exercise("exercise 2 of tutorial 06", _verify_2,
                            lambda: _solution_logsumexp, lambda: _naive_logsumexp)
check_exercise_3 = exercise("exercise 3 of tutorial 06", _verify_3, lambda: _normaliser(5),
                            lambda: _normaliser(4))

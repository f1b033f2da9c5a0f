"""Small problems and tolerances shared by the tests (not tests themselves)."""

from __future__ import annotations

import numpy as np
import torch

from models import Environment, PolicyRecognition, TabularObservation

__all__ = ["RTOL", "positive_problem", "rel_close"]

RTOL = 1e-9


def rel_close(a: float, b: float, rtol: float = RTOL) -> bool:
    """|a - b| <= rtol * max(1, |a|, |b|)."""
    return abs(a - b) <= rtol * max(1.0, abs(a), abs(b))


def positive_problem(seed: int, S: int, A: int, Y: int, B: int, T: int, *,
                     peaked: bool = False, floor: float = 1e-3):
    """A random Environment with strictly positive transitions, a random TabularObservation and
    data simulated from a random deterministic policy (the easy case; models.random_problem
    draws the hard ones, with structural zeros and missing observations)."""
    rng = np.random.default_rng(seed)
    trans = rng.dirichlet(np.full(S, 0.5), size=(A, S))
    trans = np.maximum(trans, floor)
    trans /= trans.sum(-1, keepdims=True)
    env = Environment(trans)
    if peaked:
        table = 0.7 * np.eye(S) + 0.3 * rng.dirichlet(np.ones(S), size=S)
    else:
        table = rng.dirichlet(np.ones(Y), size=S)
    model = PolicyRecognition(env, TabularObservation(table))
    policy = torch.as_tensor(rng.integers(0, A, size=S))
    return model, model.simulate(policy, B, T, seed=seed), policy

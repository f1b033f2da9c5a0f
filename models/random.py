"""Random tiny policy-recognition problems: for exercises, property tests and studies.

:func:`random_problem` draws an environment whose transition rows have structural zeros, an
observation table with zero emissions, a random deterministic policy and data simulated from
it with missing observations: the hard cases (impossible moves, impossible-looking data,
missing steps) on problems small enough for :func:`inference.brute_force`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from pgm.checks import integer, real_number

from .demonstrations import Demonstrations
from .environments import Environment
from .observations import TabularObservation
from .recognition import PolicyRecognition

__all__ = ["RandomProblem", "random_problem", "random_rows"]


@dataclass(frozen=True)
class RandomProblem:
    """A drawn problem: the model, the policy that generated the data and the data."""

    model: PolicyRecognition
    policy: Tensor
    demos: Demonstrations


def random_rows(rng: np.random.Generator, shape: tuple[int, ...], zeros: float) -> np.ndarray:
    """Probability rows of ``shape`` (last axis summed to one) from Dirichlet(1), each entry
    zero with probability ``zeros`` (every row keeps at least one positive entry)."""
    p = rng.dirichlet(np.ones(shape[-1]), size=shape[:-1])
    mask = rng.random(shape) < zeros
    keep = rng.integers(shape[-1], size=shape[:-1])
    np.put_along_axis(mask, keep[..., None], False, axis=-1)
    p = np.where(mask, 0.0, p)
    return p / p.sum(-1, keepdims=True)


def random_problem(seed: int, *, n_states: int | None = None, n_actions: int | None = None,
                   n_trajectories: int | None = None, length: int | None = None,
                   zeros: float = 0.4, missing: float = 0.2) -> RandomProblem:
    """A random problem with structural zeros, zero emissions and missing observations.

    Sizes left as None are drawn: S in 2..5, A in 2..4 (at most 1024 policies), Y in 2..S+2
    symbols, 1-4 trajectories of 2-12 steps. Each transition and emission entry is zero with
    probability ``zeros``; each observation is missing (-1) with probability ``missing``.
    """
    seed = integer(seed, "seed", 0)
    zeros = real_number(zeros, "zeros", 0, 1, open_high=True)
    missing = real_number(missing, "missing", 0, 1)
    rng = np.random.default_rng(seed)
    S = n_states or int(rng.integers(2, 6))
    A = n_actions or int(rng.integers(2, 5 if S <= 5 else 4))
    Y = int(rng.integers(2, S + 3))
    B = n_trajectories or int(rng.integers(1, 5))
    T = length or int(rng.integers(2, 13))
    env = Environment(torch.as_tensor(random_rows(rng, (A, S, S), zeros)))
    observation = TabularObservation(torch.as_tensor(random_rows(rng, (S, Y), zeros)))
    model = PolicyRecognition(env, observation)
    policy = torch.as_tensor(rng.integers(A, size=S))
    demos = model.simulate(policy, B, T, seed=int(rng.integers(2**31)))
    drop = [torch.as_tensor(rng.random(len(y)) < missing) for y in demos.observations]
    observations = [torch.where(d, -1, y) for y, d in zip(demos.observations, drop, strict=True)]
    demos = Demonstrations(observations, demos.states, demos.actions, demos.meta)
    return RandomProblem(model, policy, demos)

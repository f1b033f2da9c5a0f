"""Fixtures of the estimator tests."""

from __future__ import annotations

import pytest
import torch

from models import GridWorld, NeighborNoise, PolicyRecognition


@pytest.fixture(scope="module")
def tiny_grid():
    """A 2x3 grid world (slip 0.1), neighbour noise 0.8 and a goal-seeking expert's data."""
    env = GridWorld(2, 3, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    expert = torch.tensor([3, 3, 1, 3, 3, 0])
    return env, model, model.simulate(expert, 2, 6, seed=0), expert

"""Argument validation of the model constructors and description readers: every malformed
input is a ModelError that names the argument; extreme but valid values give finite results."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from models import (
    Environment,
    ExactObservation,
    GaussianObservation,
    GridWorld,
    NeighborNoise,
    PolicyRecognition,
    environment_from_description,
    model_from_description,
    observation_from_description,
)
from models.environments import GRID_MAX_CELLS
from models.observations import SIGMA_MAX, SIGMA_MIN
from pgm.checks import real_number
from pgm.errors import ModelError

GRID = GridWorld(2, 3)


@pytest.mark.parametrize("value", ["0.5", None, [0.5], True, np.bool_(True), 1 + 0j,
                                   torch.tensor([0.5]), 10**400, math.nan, -math.inf])
def test_real_number_refuses_non_numbers(value):
    with pytest.raises(ModelError, match=r"beta must be a finite real number in \[0, 1\]"):
        real_number(value, "beta", 0, 1)


@pytest.mark.parametrize("value", [1, 0.25, np.float32(0.5), np.int64(1), np.array(0.75),
                                   torch.tensor(0.5, dtype=torch.float64)])
def test_real_number_accepts_real_scalars(value):
    out = real_number(value, "beta", 0, 1)
    assert type(out) is float and out == float(value)


def test_real_number_open_bounds():
    assert real_number(1e-300, "x", 0, 1, open_low=True) == 1e-300
    for value, kwargs in ((0.0, {"open_low": True}), (1.0, {"open_high": True})):
        with pytest.raises(ModelError, match=r"x must .* in [\[(]0, 1[\])].*Fix it"):
            real_number(value, "x", 0, 1, hint="Fix it.", **kwargs)


@pytest.mark.parametrize("p_correct", ["high", None, [0.8], True])
def test_neighbor_noise_p_correct_must_be_a_number(p_correct):
    with pytest.raises(ModelError, match="p_correct"):
        NeighborNoise(GRID, p_correct)


@pytest.mark.parametrize("sigma", ["x", None, [1.0], False, SIGMA_MIN / 10, SIGMA_MAX * 10])
def test_gaussian_sigma_must_be_a_number_in_range(sigma):
    with pytest.raises(ModelError, match="sigma"):
        GaussianObservation(GRID, sigma)


@pytest.mark.parametrize("sigma", [SIGMA_MIN, 1e-100, 1e200, SIGMA_MAX])
def test_gaussian_extreme_sigma_gives_finite_log_likelihoods(sigma):
    model = PolicyRecognition(GRID, GaussianObservation(GRID, sigma))
    policy = torch.ones(GRID.n_states, dtype=torch.long)  # down
    demos = model.simulate(policy, 2, 4, seed=0)
    assert torch.isfinite(torch.stack(demos.observations)).all()
    ll = model.log_likelihood(demos, policy)
    assert torch.isfinite(ll).all()
    # the Pyro program's observation sites agree with the fast engine's log-likelihoods
    obs = model.observation
    y = demos.observations[0]
    states = demos.states[0]
    site = obs.distribution(states).log_prob(y)
    assert torch.isfinite(site).all()
    table = obs.log_likelihood(y[None])[0]
    torch.testing.assert_close(site, table[torch.arange(len(states)), states])


def test_gaussian_log_likelihood_is_zero_for_missing_rows():
    obs = GaussianObservation(GRID, 1e250)
    y = torch.tensor([[[0.0, 1.0], [math.nan, math.nan]]], dtype=torch.float64)
    ll = obs.log_likelihood(y)
    assert torch.isfinite(ll).all() and (ll[0, 1] == 0).all()


@pytest.mark.parametrize("description, needle", [
    ("exact", "dict"), (None, "dict"), ({"kind": "tabular"}, "'probs'"),
    ({"kind": "neighbor_noise"}, "'p_correct'"), ({"kind": "gaussian"}, "'sigma'"),
    ({"kind": "neighbor_noise", "p_correct": "x"}, "p_correct"),
    ({"kind": "gaussian", "sigma": [1]}, "sigma"), ({"kind": 5}, "kind"),
])
def test_bad_observation_descriptions(description, needle):
    with pytest.raises(ModelError, match=needle):
        observation_from_description(description, GRID)


@pytest.mark.parametrize("walls", [[5], [[1, 2, 3]], "ab", 5, [[1, [2]]]])
def test_gridworld_description_with_bad_walls(walls):
    with pytest.raises(ModelError, match="walls"):
        environment_from_description({"kind": "gridworld", "height": 3, "width": 3,
                                      "walls": walls})


def test_gridworld_description_walls_as_json_lists():
    env = environment_from_description({"kind": "gridworld", "height": 2, "width": 2,
                                        "walls": [[0, 1]]})
    assert env.walls == ((0, 1),) and env.n_states == 3


def test_tabular_description_with_bad_action_names():
    with pytest.raises(ModelError, match="action_names"):
        environment_from_description({"kind": "tabular", "transitions": [[[1.0]]],
                                      "action_names": 5})


@pytest.mark.parametrize("description, needle", [
    ([1], "dict"), ({"observation": {"kind": "exact"}}, "'environment'"),
    ({"environment": GRID.describe()}, "'observation'"),
    ({"environment": GRID.describe(), "observation": "exact"}, "observation description"),
    ({"environment": {"kind": "gridworld", "height": 3, "width": 3, "walls": [5]},
      "observation": {"kind": "exact"}}, r"walls\[0\]"),
])
def test_bad_model_descriptions(description, needle):
    with pytest.raises(ModelError, match=needle):
        model_from_description(description)


@pytest.mark.parametrize("height, width", [(GRID_MAX_CELLS + 1, 1), (10**12, 10**12)])
def test_gridworld_size_limit(height, width):
    with pytest.raises(ModelError, match="GRID_MAX_CELLS"):
        GridWorld(height, width)


@pytest.mark.parametrize("successors, needle", [
    (5, "pair"), ((np.zeros((1, 1), dtype=np.int64),), "pair"), ("ab", "pair"),
    (("ab", [[[1.0]]]), "successor index"), (([[0], [0, 1]], [[[1.0]]]), "successor index"),
    (([[2**70]], [[[1.0]]]), "successor index"), (([[0.0]], [[[1.0]]]), "integer"),
    ((torch.zeros(1, 1, dtype=torch.complex64), [[[1.0]]]), "integer"),
    ((torch.tensor([[2**64 - 1]], dtype=torch.uint64), [[[1.0]]]), "outside"),
    (([[0]], "x"), "successor probs"), (([[0]], [[[1.0, 0.0]]]), "shape"),
])
def test_bad_successor_tables(successors, needle):
    with pytest.raises(ModelError, match=needle):
        Environment(successors=successors)


def test_successor_table_with_unsigned_index():
    env = Environment(successors=(np.array([[1], [0]], dtype=np.uint8), [[[1.0], [1.0]]]))
    index, _ = env.successor_table()
    assert index.dtype == torch.int64 and index.tolist() == [[1], [0]]


@pytest.mark.parametrize("observation", ["obs", None, GRID, ExactObservation])
def test_recognition_needs_an_observation_model(observation):
    with pytest.raises(ModelError, match="observation must be an ObservationModel"):
        PolicyRecognition(GRID, observation)


@pytest.mark.parametrize("env", ["grid", None, GRID.transitions])
def test_recognition_needs_an_environment(env):
    with pytest.raises(ModelError, match="env must be an Environment"):
        PolicyRecognition(env, ExactObservation(GRID))


def test_descriptions_round_trip_after_validation():
    for obs in (NeighborNoise(GRID, np.float64(0.7)), GaussianObservation(GRID, 1e-120)):
        model = PolicyRecognition(GRID, obs)
        again = model_from_description(model.describe())
        assert again.describe() == model.describe()


@pytest.mark.parametrize("neighbors, needle", [
    ([[0, math.inf]], "finite whole numbers"), ([[0, math.nan]], "finite whole numbers"),
    ([[0, 1e20]], "refers to state 100000000000000000000"),
    (np.array([[0, 2**64 - 1]], dtype=np.uint64), "refers to state 18446744073709551615"),
])
def test_bad_neighbor_indices_are_named_without_cast_warnings(neighbors, needle):
    transitions = np.full((1, 3, 3), 1 / 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ModelError, match=needle):
            Environment(transitions, neighbors=neighbors)

"""Robustness of policies, demonstrations, planning and priors: bad input is a ModelError that
says what is wrong and where; extreme but valid input gives finite results."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models import Demonstrations, GridWorld, action_probabilities, is_deterministic
from models.planning import goal_reward, value_iteration
from models.priors import Boltzmann, GoalDirected, Potts, Regions, RegionsCRP
from models.priors.base import MAX_LOG_PROB
from pgm.errors import ModelError

ENV = GridWorld(2, 3)


# ----------------------------------------------------------------------------- policies
@pytest.mark.parametrize("policy, needle", [
    ("abc", "strings"), (None, "None"), ([[1.0], [0.5, 0.5]], "rectangular"),
    ([2**70] * 6, "beyond int64"), (np.full(6, 2**64 - 1, dtype=np.uint64), "beyond int64"),
    (torch.zeros(6, dtype=torch.cfloat), "complex"), ([None] * 6, "Python objects"),
])
def test_bad_policy_names_what_it_holds(policy, needle):
    with pytest.raises(ModelError, match="policy") as info:
        action_probabilities(policy, 6, 4)
    assert needle in str(info.value)
    with pytest.raises(ModelError):
        is_deterministic(policy)


@pytest.mark.parametrize("dtype", [np.uint16, np.uint32, np.uint64, np.int8])
def test_numpy_integer_policies_of_any_width(dtype):
    probs = action_probabilities(np.array([0, 3, 1], dtype=dtype), 3, 4)
    assert probs.argmax(-1).tolist() == [0, 3, 1]
    assert is_deterministic(np.array([0, 3, 1], dtype=dtype))


def test_bfloat16_and_uint32_tensor_policies():
    assert action_probabilities(torch.tensor([1, 0], dtype=torch.bfloat16), 2, 2).tolist() == \
        [[0.0, 1.0], [1.0, 0.0]]
    assert action_probabilities(torch.tensor([1, 0], dtype=torch.uint32), 2, 2)[0, 1] == 1


def test_huge_integral_float_action_is_named_not_wrapped():
    with pytest.raises(ModelError, match=r"policy\[0\] = 1000000\d* is not an action"):
        action_probabilities(torch.tensor([1e30, 0.0], dtype=torch.float64), 2, 4)


# ----------------------------------------------------------------------------- demonstrations
@pytest.mark.parametrize("observations", [None, 5, 1.5])
def test_observations_must_be_iterable(observations):
    with pytest.raises(ModelError, match="observations must be a sequence"):
        Demonstrations(observations)


def test_scalar_trajectory_says_how_to_wrap_it():
    with pytest.raises(ModelError, match=r"trajectory 1: observations is the single number"):
        Demonstrations([[0, 1], np.int64(3)])
    with pytest.raises(ModelError, match="states must be a sequence"):
        Demonstrations([[0, 1]], states=5)
    assert Demonstrations([[0, 1]], states=torch.tensor([1, 0])).states[0].tolist() == [1, 0]


@pytest.mark.parametrize("meta", [[1, 2], "meta", 3])
def test_meta_must_be_a_dict(meta):
    with pytest.raises(ModelError, match="meta must be a dict"):
        Demonstrations([[0, 1]], meta=meta)


@pytest.mark.parametrize("header, needle", [
    ("[" * 100_000, "RecursionError"), ("1" * 5000, "ValueError"), ("[1, 2]", "JSON list"),
    ('"text"', "JSON str"), ("{bad", "JSONDecodeError"),
])
def test_corrupt_csv_metadata_names_file_and_line(tmp_path, header, needle):
    path = tmp_path / "d.csv"
    path.write_text(f"# pgm {header}\ntrajectory,time,observation\n0,0,1\n")
    with pytest.raises(ModelError, match="d.csv, line 1: corrupt metadata") as info:
        Demonstrations.load(path)
    assert needle in str(info.value)


def test_npz_metadata_that_is_not_an_object(tmp_path):
    path = tmp_path / "d.npz"
    np.savez(path, observations=np.array([0, 1]), lengths=np.array([2]), meta=np.array("[1]"))
    with pytest.raises(ModelError, match="d.npz: corrupt metadata"):
        Demonstrations.load(path)


def test_npz_with_an_encrypted_entry(tmp_path):
    path = tmp_path / "d.npz"
    Demonstrations([np.array([0, 1])]).save(path)
    blob = bytearray(path.read_bytes())
    blob[blob.index(b"PK\x01\x02") + 8] |= 1  # central directory: "encrypted"
    path.write_bytes(bytes(blob))
    with pytest.raises(ModelError, match="not a readable"):
        Demonstrations.load(path)


@pytest.mark.parametrize("arrays, needle", [
    ({"lengths": np.array(["a"])}, r"'lengths' array has dtype <U1"),
    ({"lengths": np.array([1.5, 0.5])}, r"'lengths' array has dtype float64"),
    ({"lengths": np.array([2 + 0j])}, r"'lengths' array has dtype complex128"),
    ({"lengths": np.array([2**62] * 4)}, r"lengths\[0\] must be an integer in 1..2"),
    ({"lengths": np.array([[2]])}, "disagree"),
    ({"observations": np.array(3), "lengths": np.array([1])}, "single value"),
])
def test_npz_with_corrupt_arrays(tmp_path, arrays, needle):
    path = tmp_path / "d.npz"
    np.savez(path, **{"observations": np.array([0, 1]), **arrays})
    with pytest.raises(ModelError, match=needle):
        Demonstrations.load(path)


@pytest.mark.parametrize("cell", ["inf", "1e30", "9" * 30, "0.5", "9" * 5000])
def test_csv_observation_that_is_no_int64_symbol(tmp_path, cell):
    path = tmp_path / "d.csv"
    path.write_text(f"trajectory,time,observation\n0,0,{cell}\n")
    with pytest.raises(ModelError, match=r"line 2, column 3 \(observation\): observation .* "
                                         r"is not an integer symbol"):
        Demonstrations.load(path)


def test_csv_round_trip_of_extreme_symbols_and_byte_order_mark(tmp_path):
    path = tmp_path / "d.csv"
    values = [2**62, 2**63 - 1, -(2**63), -1, 0]
    Demonstrations([np.array(values)]).save(path)
    assert Demonstrations.load(path).observations[0].tolist() == values
    path.write_text("\ufefftrajectory,time,observation\n0,0,3.0\n0,1,\n")
    assert Demonstrations.load(path).observations[0].tolist() == [3, -1]


@pytest.mark.parametrize("index, needle", [
    ("a", "must be an integer"), (1.5, "indexed by an int"), ([True], "bool"),
    ([0, 0.5], "must be an integer"),
])
def test_getitem_rejects_non_integer_indices(index, needle):
    with pytest.raises(ModelError, match=needle):
        Demonstrations([[0, 1], [1]])[index]


@pytest.mark.parametrize("states, where", [([[0, 1], [1, 5, 0]], "trajectory 1, step 1"),
                                           ([[-1, 0], [0, 0, 0]], "trajectory 0, step 0")])
def test_visited_names_trajectory_and_step_of_a_bad_state(states, where):
    demos = Demonstrations([[0, 1], [1, 0, 1]], states=states)
    with pytest.raises(ModelError, match=where):
        demos.visited(3)
    with pytest.raises(ModelError, match="n_states"):
        demos.visited("3")


# ----------------------------------------------------------------------------- planning
def test_goal_reward_accepts_integer_scalars_only():
    for goal in (np.int64(2), torch.tensor(2), 2):
        assert goal_reward(ENV, goal)[1].nonzero().tolist() == [[2]]
    for goal in (2.0, True, "2", None, 6, -1):
        with pytest.raises(ModelError, match="goal must be an integer in 0..5"):
            goal_reward(ENV, goal)
    with pytest.raises(ModelError, match="step_cost"):
        goal_reward(ENV, 0, step_cost="1")


@pytest.mark.parametrize("gamma", ["x", None, True, math.nan, 0.0, 1.5, [0.9]])
def test_value_iteration_gamma_must_be_a_discount(gamma):
    reward, terminal = goal_reward(ENV, 0)
    with pytest.raises(ModelError, match=r"gamma must be a finite real number in \(0, 1\]"):
        value_iteration(ENV, reward, terminal=terminal, gamma=gamma)


# ----------------------------------------------------------------------------- priors
@pytest.mark.parametrize("beta", ["x", None, True, [1.0], math.nan, -1.0])
def test_prior_beta_must_be_a_real_number(beta):
    for make in (lambda: Potts(ENV.neighbors, beta), lambda: GoalDirected(ENV, 1, beta=beta),
                 lambda: Regions(ENV.neighbors, 2, beta=beta),
                 lambda: Boltzmann(torch.zeros(6, 4), beta=beta)):
        with pytest.raises(ModelError, match="beta must be a finite real number"):
            make()


def test_prior_beta_may_be_a_numpy_or_tensor_scalar():
    assert Potts(ENV.neighbors, np.float32(2.0)).beta == 2.0
    assert Potts(ENV.neighbors, torch.tensor(2.0)).beta == 2.0
    assert GoalDirected(ENV, 1, beta=np.int64(3)).beta == 3.0


@pytest.mark.parametrize("neighbors, needle", [
    ("edges", "integer edge list"), (None, "neighbors is None"), ([[0, 1], [2]], "edge list"),
    ([[-1, 0]], "negative state index"), ([[1, 1]], "self-loop"), ([[0.0, 1.0]], "integer"),
    ([[2**70, 0]], "integer edge list"),
])
def test_potts_neighbors_must_be_state_pairs(neighbors, needle):
    with pytest.raises(ModelError, match=needle):
        Potts(neighbors, 1.0)


@pytest.mark.parametrize("make", [
    lambda beta: Potts(ENV.neighbors, beta),
    lambda beta: Regions(ENV.neighbors, 2, beta=beta),
    lambda beta: RegionsCRP(ENV.neighbors, beta=beta),
    lambda beta: GoalDirected(ENV, 0, beta=beta),
])
def test_coupling_beyond_the_log_prob_bound_is_refused(make):
    with pytest.raises(ModelError, match="exceeds 1e\\+300"):
        make(1e308)
    prior = make(1e290)  # within the bound: finite log-probabilities
    log_prob = prior.log_prob(torch.zeros(ENV.n_states, dtype=torch.long), 4)
    assert math.isfinite(log_prob) and abs(log_prob) <= MAX_LOG_PROB


def test_potts_weights_whose_sum_overflows_are_refused():
    with pytest.raises(ModelError, match="sum\\(weights\\)"):
        Potts([[0, 1], [1, 2]], 0.0, weights=[1e308, 1e308])


def test_boltzmann_with_huge_equal_q_values_is_uniform():
    prior = Boltzmann(torch.full((6, 4), 1e308, dtype=torch.float64), beta=10.0)
    assert prior.log_prob(torch.zeros(6, dtype=torch.long), 4) == pytest.approx(6 * math.log(0.25))
    with pytest.raises(ModelError, match="rescale q_values"):
        Boltzmann(torch.tensor([[1e308, -1e308]], dtype=torch.float64), beta=1.0)


def test_boltzmann_large_beta_is_finite_and_greedy():
    q = torch.tensor([[0.0, 1.0], [2.0, 0.0]], dtype=torch.float64)
    prior = Boltzmann(q, beta=1e6)
    assert prior.log_prob(torch.tensor([1, 0]), 2) == pytest.approx(0.0, abs=1e-12)
    assert prior.log_prob(torch.tensor([0, 0]), 2) == pytest.approx(-1e6)


@pytest.mark.parametrize("goals, needle", [
    ("ab", "goals must be a state index or a sequence"), (None, "goals must be a state index"),
    (1.5, "goals must be a state index"), ([1.5], r"goals\[0\] must be an integer"),
    ([0, 6], r"goals\[1\] must be an integer in 0..5"), (True, "goals must be an integer"),
    ([], "at least one"),
])
def test_goal_directed_goals_are_state_indices(goals, needle):
    with pytest.raises(ModelError, match=needle):
        GoalDirected(ENV, goals)


@pytest.mark.parametrize("goals, expected", [(np.int64(2), [2]), (torch.tensor(3), [3]),
                                             (torch.tensor([1, 2]), [1, 2]),
                                             (np.array([0, 5]), [0, 5])])
def test_goal_directed_accepts_integer_scalars_and_arrays(goals, expected):
    prior = GoalDirected(ENV, goals)
    assert prior.goals == expected and all(type(g) is int for g in prior.goals)

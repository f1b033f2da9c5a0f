"""Tests of the shortest-path helpers of :mod:`models.planning` (the goal-seeking expert)."""

from __future__ import annotations

import pytest
import torch

import models
from models.planning import (
    goal_reward,
    shortest_path_actions,
    shortest_path_policy,
    value_iteration,
)
from pgm import ModelError

GRIDS = [
    dict(height=3, width=4),
    dict(height=5, width=5, walls=[(2, c) for c in range(1, 5)]),
    dict(height=4, width=6, walls=[(1, 1), (2, 3), (0, 4)], stay=True),
    dict(height=1, width=5),
]


def oracle(env, goal):
    """(S, A) moves on a shortest path, from value iteration (gamma = 1) on the slip-free grid."""
    exact = models.GridWorld(env.height, env.width, walls=env.walls, stay=env.stay)
    reward, terminal = goal_reward(exact, goal)
    q = value_iteration(exact, reward, terminal=terminal, gamma=1.0)
    return q >= q.max(-1, keepdim=True).values - 1e-9, -q.max(-1).values


@pytest.mark.parametrize("grid", GRIDS)
@pytest.mark.parametrize("slip", [0.0, 0.2])
def test_the_marked_moves_are_the_shortest_ones(grid, slip):
    env = models.GridWorld(**grid, slip=slip)
    exact = models.GridWorld(env.height, env.width, walls=env.walls, stay=env.stay)
    for goal in (0, env.n_states // 2, env.n_states - 1):
        closer = shortest_path_actions(env, env.cell_of(goal))
        expected, dist = oracle(env, goal)
        away = torch.arange(env.n_states) != goal
        assert torch.equal(closer[away], expected[away])
        assert torch.equal(closer[goal], exact.transitions[:, goal, goal] == 1)  # stay put
        assert dist[goal] == 0 and torch.all(dist[away] >= 1)


@pytest.mark.parametrize("grid", GRIDS)
def test_the_policy_walks_to_the_goal_in_the_fewest_moves(grid):
    env = models.GridWorld(**grid)
    goal = env.n_states - 1
    policy = shortest_path_policy(env, env.cell_of(goal))
    _, dist = oracle(env, goal)
    moves = env.transitions.argmax(-1)  # (A, S): slip-free successors
    for start in range(env.n_states):
        s, steps = start, 0
        while s != goal:
            s, steps = int(moves[policy[s], s]), steps + 1
            assert steps <= env.n_states, f"the policy loops from {env.cell_of(start)}"
        assert steps == int(dist[start])
    assert int(moves[policy[goal], goal]) == goal
    if env.stay:
        assert env.action_names[int(policy[goal])] == "stay"


def test_ties_take_the_first_action_in_order():
    env = models.GridWorld(3, 3)
    policy = shortest_path_policy(env, (2, 2))
    # from (0, 0) both down and right are shortest: down comes first (up, down, left, right)
    assert env.action_names[int(policy[env.state_of(0, 0)])] == "down"
    assert env.action_names[int(policy[env.state_of(2, 0)])] == "right"


@pytest.mark.parametrize("env, goal, message", [
    (models.GridWorld(3, 3, walls=[(0, 1), (1, 0)]), (2, 2), "cannot reach the goal"),
    (models.GridWorld(3, 3, walls=[(1, 1)]), (1, 1), "is a wall"),
    (models.GridWorld(3, 3), (3, 0), "outside"),
    (models.GridWorld(3, 3), 4, "must be a \\(row, col\\) cell"),
    (models.Environment(torch.eye(3).expand(2, 3, 3)), (0, 0), "need a GridWorld"),
])
def test_bad_goals_and_worlds_are_refused(env, goal, message):
    with pytest.raises(ModelError, match=message):
        shortest_path_policy(env, goal)

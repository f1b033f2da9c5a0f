"""``cli.experts.goal_policy`` is :func:`models.planning.shortest_path_policy`: checked here
against an independent breadth-first search on random grids (walls, borders, ``stay``), with
the tie-break the command line has always used (the first closer action in action order; at
the goal "stay", else the first action that bumps, else action 0)."""

from __future__ import annotations

import random
from collections import deque

import pytest
import torch

from cli import experts
from models import GridWorld
from models.planning import shortest_path_policy
from pgm.errors import ModelError


def bfs_policy(env: GridWorld, goal_cell) -> list[int] | None:
    """The reference: distances by BFS over ``experts.deterministic_moves`` (None when some
    free cell cannot reach the goal)."""
    moves = experts.deterministic_moves(env)
    goal = env.state_of(*goal_cell)
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        t = queue.popleft()
        for s in range(env.n_states):
            if s not in dist and t in moves[s]:
                dist[s] = dist[t] + 1
                queue.append(s)
    if len(dist) < env.n_states:
        return None
    policy = []
    for s in range(env.n_states):
        if s == goal:
            names = env.action_names
            bumps = [a for a in range(len(names)) if moves[s][a] == s]
            policy.append(names.index("stay") if "stay" in names else (bumps or [0])[0])
        else:
            policy.append(next(a for a in range(env.n_actions)
                               if dist[moves[s][a]] == dist[s] - 1))
    return policy


def test_goal_policy_is_the_planning_shortest_path_policy():
    assert experts.goal_policy is shortest_path_policy


def test_shortest_path_policy_matches_a_breadth_first_search_on_random_grids():
    rng = random.Random(0)
    checked = unreachable = 0
    for _ in range(150):
        h, w = rng.randint(1, 5), rng.randint(1, 5)
        cells = [(r, c) for r in range(h) for c in range(w)]
        walls = rng.sample(cells, rng.randint(0, len(cells) // 3)) if len(cells) > 1 else []
        free = [c for c in cells if c not in walls]
        env = GridWorld(h, w, walls=walls, stay=rng.random() < 0.4,
                        slip=rng.choice([0.0, 0.2]))
        goal = rng.choice(free)
        expected = bfs_policy(env, goal)
        if expected is None:
            unreachable += 1
            with pytest.raises(ModelError, match="cannot reach"):
                shortest_path_policy(env, goal)
            continue
        assert shortest_path_policy(env, goal).tolist() == expected, (h, w, walls, goal)
        checked += 1
    assert checked > 100 and unreachable > 0  # both branches were exercised


def test_goal_policy_on_a_non_grid_environment_is_a_model_error():
    from models import Environment

    env = Environment(torch.full((2, 3, 3), 1 / 3, dtype=torch.float64))
    with pytest.raises(ModelError, match="GridWorld"):
        experts.goal_policy(env, (0, 0))

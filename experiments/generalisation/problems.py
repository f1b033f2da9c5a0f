"""The study's problems: grid worlds with walls, the two kinds of expert, candidate goals and
the priors' constructors (each process builds an environment and a goal's value iteration once).
"""

from __future__ import annotations

import numpy as np
import torch

import models
from cli.experts import deterministic_moves, goal_policy
from models.planning import goal_reward, value_iteration
from models.priors import Boltzmann, GoalDirected, Potts, Regions

from .config import PRIORS, SETTINGS

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3  # GridWorld's action order


def walls_for(n: int) -> list[tuple[int, int]]:
    """A horizontal wall segment through the middle and a vertical one to its right."""
    horizontal = [(n // 2, c) for c in range(n // 4, n // 2 + 1)]
    vertical = [(r, 3 * n // 4) for r in range(n // 4, n // 2)]
    return horizontal + vertical


_ENVS: dict = {}


def environment(n: int):
    """(env, model) for an n x n grid with :func:`walls_for` walls (cached per process)."""
    if n not in _ENVS:
        env = models.GridWorld(n, n, walls=walls_for(n), slip=SETTINGS["slip"])
        model = models.PolicyRecognition(env, models.NeighborNoise(env, SETTINGS["p_correct"]))
        _ENVS[n] = env, model
    return _ENVS[n]


def free_cells(env) -> list[tuple[int, int]]:
    """The (row, column) of every state."""
    return [tuple(int(x) for x in env.cell_of(s)) for s in range(env.n_states)]


def make_expert(env, kind: str, seed: int) -> tuple[torch.Tensor, dict]:
    """The true (S,) policy of a ``"goal"`` or ``"regions"`` expert and a description of it
    (goal cell; region layout), drawn from ``seed``."""
    rng = np.random.default_rng([seed, 7])
    if kind == "goal":
        cells = free_cells(env)
        goal = cells[rng.integers(len(cells))]
        return goal_policy(env, goal), {"goal": list(goal)}
    if kind == "regions":
        return _vortex(env, rng)
    raise ValueError(f"unknown expert kind {kind!r}")


def _vortex(env, rng) -> tuple[torch.Tensor, dict]:
    """Quadrants around a random split point, one action each, arranged as a vortex (clockwise
    or not) so that the agent circulates through all four instead of piling up against a
    border; then a few states (``SETTINGS["perturb"]``) get another action."""
    n = env.height
    coords = env.coords.long()
    r, c = coords[:, 0], coords[:, 1]
    r0, c0 = (int(x) for x in rng.integers(n // 3, 2 * n // 3 + 1, size=2))
    quadrant = torch.where(r < r0, torch.where(c < c0, 0, 1), torch.where(c < c0, 3, 2))
    clockwise = bool(rng.integers(2))
    actions = torch.tensor([RIGHT, DOWN, LEFT, UP] if clockwise else [DOWN, LEFT, UP, RIGHT])
    policy = actions[quadrant].clone()
    flip = torch.as_tensor(rng.random(env.n_states) < SETTINGS["perturb"])
    other = torch.as_tensor(rng.integers(1, env.n_actions, env.n_states))
    policy[flip] = (policy[flip] + other[flip]) % env.n_actions
    return policy, {"split": [r0, c0], "clockwise": clockwise, "perturbed": int(flip.sum())}


def shortest_path_actions(env, goal, expert: torch.Tensor) -> torch.Tensor:
    """(S, A) bool: the actions that move one step closer to ``goal`` without slip (any of
    them is as good as the expert's, which ``goal_policy`` picks by a fixed tie-break order).

    At the goal itself: the expert's action and any action that keeps the agent in place.
    """
    moves = torch.tensor(deterministic_moves(env))  # (S, A) successor without slip
    S = moves.shape[0]
    dist = torch.full((S,), -1)
    g = env.state_of(*goal)
    dist[g], frontier, d = 0, [g], 0
    while frontier:  # breadth-first over reversed moves
        d += 1
        reach = torch.isin(moves, torch.tensor(frontier)) & (dist[:, None] < 0)
        frontier = reach.any(-1).nonzero().flatten().tolist()
        dist[frontier] = d
    ok = dist[moves] == (dist[:, None] - 1)
    ok[g] = moves[g] == g
    ok[g, expert[g]] = True
    return ok


def candidate_goals(env, true_goal) -> list[int]:
    """States on a coarse lattice, the four corners' nearest free cells, and the true goal."""
    n, step = env.height, SETTINGS["goal_lattice"]
    cells = free_cells(env)
    index = {cell: s for s, cell in enumerate(cells)}
    picks = {index[(r, c)] for r in range(step // 2, n, step) for c in range(step // 2, n, step)
             if (r, c) in index}
    for corner in ((0, 0), (0, n - 1), (n - 1, 0), (n - 1, n - 1)):
        picks.add(min(index.values(),
                      key=lambda s: abs(cells[s][0] - corner[0]) + abs(cells[s][1] - corner[1])))
    if true_goal is not None:
        picks.add(index[tuple(true_goal)])
    return sorted(picks)


_Q_VALUES: dict = {}


def goal_prior(env, goals: list[int]):
    """GoalDirected(env, goals, beta) with each goal's value iteration done once per process.

    Equal to ``GoalDirected(env, goals, beta=SETTINGS["goal_beta"])`` (Boltzmann in the same
    Q* tables, uniform over the goals); the candidate lattice is shared by every task.
    """
    if len(goals) == 1:
        return GoalDirected(env, goals, beta=SETTINGS["goal_beta"])
    for g in goals:
        if (env.height, g) not in _Q_VALUES:
            reward, terminal = goal_reward(env, g)
            _Q_VALUES[env.height, g] = value_iteration(env, reward, terminal=terminal)
    return Boltzmann(torch.stack([_Q_VALUES[env.height, g] for g in goals]),
                     beta=SETTINGS["goal_beta"])


def potts(env, beta: float) -> Potts:
    """The Potts prior on the grid's 4-neighbour graph."""
    return Potts(env.neighbors, beta)


def regions(env) -> Regions:
    """The Regions prior of ``SETTINGS["regions_kwargs"]``."""
    return Regions(env.neighbors, **SETTINGS["regions_kwargs"])


def available_priors(expert: str) -> list[str]:
    """The priors that apply to an expert kind (a region expert has no goal)."""
    return [p for p in PRIORS if not (p == "goal-true" and expert != "goal")]

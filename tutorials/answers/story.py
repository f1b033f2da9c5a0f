"""Exercises of tutorial 01, the generative story (3x3 GridWorld, slip 0.1, NeighborNoise 0.6)."""

from __future__ import annotations

import numpy as np

import models

from . import close, exercise

ENV = models.GridWorld(3, 3, slip=0.1)
SENSOR = models.NeighborNoise(ENV, p_correct=0.6)
UP, DOWN, LEFT, RIGHT = range(4)
MOVES = {UP: (-1, 0), DOWN: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}


def _verify_1(answer) -> None:
    close(answer, float(ENV.transitions[RIGHT, 0, 0]), 1e-9,
          "p(stay in (0, 0) | right): count the slipped actions that bump into the border")


def _verify_2(answer) -> None:
    centre = ENV.state_of(1, 1)
    joint = SENSOR.probs[:, centre] / ENV.n_states  # p(s) p(y = centre | s), uniform p(s)
    close(answer, float(joint[centre] / joint.sum()), 1e-9,
          "p(s = centre | y = centre): Bayes' rule, p(y | s) p(s) / sum_s' p(y | s') p(s')")


def _solution_step(s: int, a: int, rng: np.random.Generator) -> int:
    if rng.random() < ENV.slip:  # a uniformly random *other* action executes
        a = int(rng.choice([b for b in range(ENV.n_actions) if b != a]))
    r, c = ENV.cell_of(s)
    dr, dc = MOVES[a]
    r, c = r + dr, c + dc
    inside = 0 <= r < ENV.height and 0 <= c < ENV.width
    return ENV.state_of(r, c) if inside else s


def _never_slips(s: int, a: int, rng: np.random.Generator) -> int:
    return int(ENV.transitions[a, s].argmax())


def _verify_3(step) -> None:
    assert callable(step), "the answer is a function step(s, a, rng) -> next state"
    rng = np.random.default_rng(0)
    n = 20_000
    for s, a in [(0, RIGHT), (4, UP), (8, LEFT), (2, DOWN)]:
        draws = np.array([int(step(s, a, rng)) for _ in range(n)])
        freq = np.bincount(draws, minlength=ENV.n_states) / n
        p = ENV.transitions[a, s].numpy()
        sd = np.sqrt(p * (1 - p) / n)
        worst = int(np.argmax(np.abs(freq - p) / (sd + 1e-12)))
        assert np.all(np.abs(freq - p) <= 5 * sd + 1e-3), (
            f"from cell {ENV.cell_of(s)} with action {ENV.action_names[a]}: cell "
            f"{ENV.cell_of(worst)} drawn with frequency {freq[worst]:.4f}, but T says "
            f"{p[worst]:.4f}")


check_exercise_1 = exercise("exercise 1 of tutorial 01", _verify_1,
                            lambda: 2 * ENV.slip / 3, lambda: ENV.slip)
check_exercise_2 = exercise("exercise 2 of tutorial 01", _verify_2,
                            lambda: 0.6 / (0.6 + 4 * 0.4 / 3), lambda: 0.6)
check_exercise_3 = exercise("exercise 3 of tutorial 01", _verify_3,
                            lambda: _solution_step, lambda: _never_slips)

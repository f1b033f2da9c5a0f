"""Tests of inference.selection: hyperparameters chosen by held-out log-likelihood.

Oracles: the folds are a partition; the fold scores are the fast engine's log-likelihood of the
policy EM fits on the other folds (recomputed here); a smooth expert on a grid, where a Potts
prior must generalise better than maximum likelihood; a corridor without slip, where held-out
trajectories are impossible under the fitted policy.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import inference
from cli.experts import goal_policy
from inference import (
    SelectionResult,
    cross_validate,
    fit_with_selection,
    held_out_log_likelihood,
    score_trajectories,
    trajectory_folds,
)
from models import Demonstrations, ExactObservation, GridWorld, NeighborNoise, PolicyRecognition
from models.priors import Potts, Uniform
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture(scope="module")
def grid():
    """6x6 grid, slip 0.1, neighbour noise 0.8, and a smooth expert (shortest path to a corner:
    "down" everywhere but the bottom row)."""
    env = GridWorld(6, 6, slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    return env, model, goal_policy(env, (5, 5))


def potts(env):
    return lambda beta: Potts(env.neighbors, beta)


@pytest.fixture(scope="module")
def corridor():
    """A 1x4 corridor, no slip, exact observations: unseen moves are impossible.

    The trajectories agree with one policy (right at 0, 1, 2; left at 3) but each shows only
    part of it, so a policy fitted without one of them may forbid it.
    """
    env = GridWorld(1, 4)
    model = PolicyRecognition(env, ExactObservation(env))
    demos = Demonstrations([torch.tensor([0, 1, 2]), torch.tensor([1, 2, 3]),
                            torch.tensor([3, 2, 3])])
    return env, model, demos


# ------------------------------------------------------------------------------ folds
@pytest.mark.parametrize("n, k", [(2, 5), (5, 5), (7, 3), (10, 4), (3, 2)])
def test_folds_partition_the_trajectories(n, k):
    folds = trajectory_folds(n, k, seed=1)
    assert len(folds) == min(n, k)
    flat = [i for f in folds for i in f]
    assert sorted(flat) == list(range(n))
    sizes = [len(f) for f in folds]
    assert max(sizes) - min(sizes) <= 1 and min(sizes) >= 1


def test_folds_are_shuffled_reproducibly():
    assert trajectory_folds(20, 4, seed=3) == trajectory_folds(20, 4, seed=3)
    draws = {tuple(map(tuple, trajectory_folds(20, 4, seed=s))) for s in range(5)}
    assert len(draws) > 1
    assert trajectory_folds(20, 4, seed=3) != [list(range(5 * i, 5 * i + 5)) for i in range(4)]


def test_cross_validation_scores_each_held_out_fold(grid):
    env, model, expert = grid
    demos = model.simulate(expert, 5, 6, seed=0)
    sel = cross_validate(model, demos, potts(env), [0.0, 1.5], n_folds=3, seed=2)
    assert isinstance(sel, SelectionResult)
    assert sel.fold_scores.shape == (2, 3) and sel.n_impossible.shape == (2, 3)
    assert sorted(i for f in sel.folds for i in f) == list(range(5))
    assert sel.folds == trajectory_folds(5, 3, seed=2)
    assert sel.fold_steps.tolist() == [6 * len(f) for f in sel.folds]
    # the oracle: refit on the other folds, score the fold with the fast engine
    for i, beta in enumerate(sel.values):
        for k, fold in enumerate(sel.folds):
            train = demos[[b for b in range(5) if b not in fold]]
            fit = inference.em(model, train, Potts(env.neighbors, beta), seed=2)
            expected = float(model.log_likelihood(demos[fold], fit.policy).sum())
            assert sel.fold_scores[i, k] == pytest.approx(expected, rel=1e-12)
    assert np.allclose(sel.mean, sel.fold_scores.mean(1))
    assert np.allclose(sel.stderr, sel.fold_scores.std(1, ddof=1) / math.sqrt(3))
    assert np.allclose(sel.per_step, sel.fold_scores.sum(1) / 30)
    assert sel.best == sel.values[int(np.argmax(sel.mean))]
    table = sel.table()
    assert "fold 2" in table and f"best: {sel.best}" in table and "!" not in table


def test_cross_validation_is_reproducible_with_a_seed(grid):
    env, model, expert = grid
    demos = model.simulate(expert, 6, 6, seed=4)
    kwargs = dict(n_folds=3, seed=7, n_restarts=2)
    a = cross_validate(model, demos, potts(env), [0.0, 1.0, 3.0], **kwargs)
    b = cross_validate(model, demos, potts(env), [0.0, 1.0, 3.0], **kwargs)
    assert a.folds == b.folds
    assert np.array_equal(a.fold_scores, b.fold_scores)
    assert a.best == b.best


def test_potts_generalises_better_than_maximum_likelihood(grid):
    """Few short trajectories leave most states unvisited; the Potts prior fills them with the
    neighbours' action, which is right almost everywhere for this expert."""
    env, model, expert = grid
    diffs, wins = [], 0
    for seed in range(6):
        demos = model.simulate(expert, 4, 6, seed=seed)
        sel = cross_validate(model, demos, potts(env), [0.0, 2.0], n_folds=4, seed=seed)
        diffs.append(sel.mean[1] - sel.mean[0])
        wins += sel.best > 0
    assert np.mean(diffs) > 1.0
    assert wins >= 4


def test_ties_go_to_the_first_value(grid):
    env, model, expert = grid
    demos = model.simulate(expert, 3, 6, seed=0)
    sel = cross_validate(model, demos, lambda _: Uniform(), ["a", "b", "c"], seed=0)
    assert np.all(sel.fold_scores == sel.fold_scores[:1])
    assert sel.best == "a" and sel.best_index == 0


def test_fit_with_selection_refits_with_the_best_value(grid):
    env, model, expert = grid
    demos = model.simulate(expert, 4, 6, seed=1)
    fit, sel = fit_with_selection(model, demos, potts(env), [0.0, 2.0], n_folds=2, seed=5)
    ref = inference.em(model, demos, Potts(env.neighbors, sel.best), seed=5)
    assert torch.equal(fit.policy, ref.policy)
    assert fit.log_posterior == pytest.approx(ref.log_posterior, rel=1e-12)


def test_held_out_log_likelihood_is_the_test_likelihood_of_the_fit(grid):
    env, model, expert = grid
    train, test = model.simulate(expert, 3, 6, seed=0), model.simulate(expert, 2, 6, seed=1)
    prior = Potts(env.neighbors, 1.0)
    value = held_out_log_likelihood(model, train, test, prior, seed=3, n_restarts=2)
    fit = inference.em(model, train, prior, seed=3, n_restarts=2)
    assert value == pytest.approx(float(model.log_likelihood(test, fit.policy).sum()), rel=1e-12)


# ------------------------------------------------------------------------------ impossible data
def test_impossible_held_out_trajectories_score_minus_infinity(corridor):
    env, model, demos = corridor
    train = demos[[0]]  # shows "right" at states 0 and 1 only; state 2 is its last
    test = Demonstrations([torch.tensor([0, 1, 2]), torch.tensor([2, 3])])
    with pytest.warns(RuntimeWarning, match="1 of 2 held-out"):
        value = held_out_log_likelihood(model, train, test)
    assert value == -math.inf
    fit = inference.em(model, train)
    scores = score_trajectories(model, test, fit.policy)
    assert scores[1] == -math.inf
    assert scores[0] == pytest.approx(float(model.log_likelihood(test[[0]], fit.policy)[0]))
    assert scores[0] == pytest.approx(math.log(1 / 4))  # initial state; the moves are certain


def test_cross_validation_survives_impossible_folds(corridor):
    """Leave-one-out on the corridor. Maximum likelihood leaves unvisited states at "up" (a
    bump), so [0, 1, 2] and [3, 2, 3] are impossible without their own data. The Potts prior
    gives state 0 its neighbour's "right", which rescues [0, 1, 2] but not [3, 2, 3] (state 3
    inherits "right", a bump)."""
    env, model, demos = corridor
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the selection records, it does not warn
        sel = cross_validate(model, demos, potts(env), [0.0, 1.0], n_folds=3, seed=0)
    order = [sel.folds.index([b]) for b in range(3)]  # fold of trajectory b
    assert sel.n_impossible[:, order].tolist() == [[1, 0, 1], [0, 0, 1]]
    assert np.isneginf(sel.fold_scores[:, order]).tolist() == [[True, False, True],
                                                                [False, False, True]]
    assert (sel.mean == -math.inf).all() and np.isnan(sel.stderr).all()
    assert sel.best == 0.0  # all tied at -inf: the first
    table = sel.table()
    assert "-inf!" in table and "3 held-out trajectory score(s) are -inf" in table


# ------------------------------------------------------------------------------ bad arguments
@pytest.mark.parametrize("change, match", [
    (dict(demos="one"), "at least 2 trajectories"),
    (dict(values=[]), "values is empty"),
    (dict(values=0.5), "sequence of candidate values"),
    (dict(values="ab"), "sequence of candidate values"),
    (dict(n_folds=1), "n_folds"),
    (dict(n_folds=True), "n_folds"),
    (dict(n_folds=2.0), "n_folds"),
    (dict(seed=-1), "seed"),
    (dict(make_prior="potts"), "make_prior must be a callable"),
    (dict(make_prior=lambda v: v), "not a models.priors.Prior"),
    (dict(model="model"), "PolicyModel"),
    (dict(demos=[[0, 1]]), "Demonstrations"),
    (dict(n_restart=3), "unknown keyword"),
    (dict(prior=Uniform()), "unknown keyword"),
    (dict(max_iter=0), "max_iter"),
])
def test_bad_arguments_raise_model_error(grid, change, match):
    env, model, expert = grid
    demos = model.simulate(expert, 3, 5, seed=0)
    args = dict(model=model, demos=demos, make_prior=potts(env), values=[0.0, 1.0])
    if change.get("demos") == "one":
        change = dict(demos=demos[[0]])
    args.update(change)
    with pytest.raises(ModelError, match=match):
        cross_validate(**args)
    with pytest.raises(ModelError, match=match):
        fit_with_selection(**args)


def test_held_out_log_likelihood_rejects_unknown_keywords(grid):
    env, model, expert = grid
    demos = model.simulate(expert, 2, 5, seed=0)
    with pytest.raises(ModelError, match="unknown keyword"):
        held_out_log_likelihood(model, demos[[0]], demos[[1]], n_restart=2)
    with pytest.raises(ModelError):
        trajectory_folds(0, 2)
    with pytest.raises(ModelError):
        trajectory_folds(4, 1)

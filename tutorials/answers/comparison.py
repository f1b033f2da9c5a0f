"""Exercises of tutorial 14, Bayesian model comparison (checked by enumeration)."""

from __future__ import annotations

import math

import numpy as np
import torch

import inference
import models
from models.priors import GoalDirected

from . import close, exercise

ENV = models.GridWorld(2, 3, slip=0.1)
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, 0.8))
GOALS, WEIGHTS, BETA = [0, 2, 5], [0.5, 0.3, 0.2], 2.0
DEMOS = MODEL.simulate(GoalDirected(ENV, 5, BETA).log_tables[0].argmax(-1), 6, 5, seed=7)
TRAIN, TEST = DEMOS[[0, 1, 2, 3]], DEMOS[[4, 5]]


# ----------------------------------------------------------------------------- exercise 1
def _cases():
    rng = np.random.default_rng(0)
    for centre in (-3.0, -80.0, -1000.0):  # exp(-1000) underflows to 0 in float64
        log_ev = {f"m{i}": float(centre + rng.normal(0, 2)) for i in range(4)}
        prior = dict(zip(log_ev, rng.dirichlet(np.ones(4)), strict=True))
        yield log_ev, prior


def _verify_1(fn) -> None:
    assert callable(fn), "the answer is a function probabilities(log_evidence, model_prior)"
    for log_ev, prior in _cases():
        got = fn(dict(log_ev), dict(prior))
        top = max(math.log(prior[n]) + v for n, v in log_ev.items())
        joint = {n: math.log(prior[n]) + v - top for n, v in log_ev.items()}
        norm = sum(math.exp(v) for v in joint.values())
        for n in log_ev:
            close(got[n], math.exp(joint[n]) / norm, 1e-9, f"p({n} | y) with log evidences "
                  f"near {min(log_ev.values()):.0f} (subtract the largest before exp)")


def _solution_probabilities(log_evidence, model_prior):
    joint = {n: math.log(model_prior[n]) + v for n, v in log_evidence.items()}
    top = max(joint.values())
    norm = top + math.log(sum(math.exp(v - top) for v in joint.values()))
    return {n: math.exp(v - norm) for n, v in joint.items()}


def _naive_probabilities(log_evidence, model_prior):
    w = {n: model_prior[n] * math.exp(v) for n, v in log_evidence.items()}
    total = sum(w.values())
    return {n: (v / total if total > 0 else float("nan")) for n, v in w.items()}


# ----------------------------------------------------------------------------- exercise 2
def _per_goal() -> list[float]:
    return [inference.brute_force(MODEL, DEMOS, GoalDirected(ENV, g, BETA)).log_evidence
            for g in GOALS]


def _mixture_evidence() -> float:
    return inference.brute_force(MODEL, DEMOS, GoalDirected(ENV, GOALS, BETA, WEIGHTS)
                                 ).log_evidence


def _verify_2(answer) -> None:
    close(answer, _mixture_evidence(), 1e-6, "log p(y) under the goal-marginalised prior "
          "GoalDirected(ENV, GOALS, BETA, WEIGHTS)")


def _solution_mixture() -> float:
    per_goal = torch.tensor(_per_goal(), dtype=torch.float64)
    return float(torch.logsumexp(per_goal + torch.tensor(WEIGHTS).log(), 0))


def _jensen_mixture() -> float:  # the weighted mean of the log evidences: too low
    return float(np.dot(WEIGHTS, _per_goal()))


# ----------------------------------------------------------------------------- exercise 3
def _predictive_by_enumeration() -> float:
    bf = inference.brute_force(MODEL, TRAIN)
    test = MODEL.score(TEST, bf.policies).sum(-1)
    return float(torch.logsumexp(bf.log_posterior + test, 0))


def _verify_3(answer) -> None:
    close(answer, _predictive_by_enumeration(), 1e-6, "log p(y_test | y_train) under the "
          "Uniform prior, averaged over the posterior p(pi | y_train)")


def _solution_predictive() -> float:
    return (inference.brute_force(MODEL, DEMOS).log_evidence
            - inference.brute_force(MODEL, TRAIN).log_evidence)


def _plug_in_predictive() -> float:
    fit = inference.em(MODEL, TRAIN, n_restarts=3, seed=0)
    return float(MODEL.score(TEST, fit.policy[None]).sum())


check_exercise_1 = exercise("exercise 1 of tutorial 14", _verify_1,
                            lambda: _solution_probabilities, lambda: _naive_probabilities)
check_exercise_2 = exercise("exercise 2 of tutorial 14", _verify_2, _solution_mixture,
                            _jensen_mixture)
check_exercise_3 = exercise("exercise 3 of tutorial 14", _verify_3, _solution_predictive,
                            _plug_in_predictive)

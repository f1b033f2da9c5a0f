"""Exercises of tutorial 09, what the data cannot tell (2x3 GridWorld, goal-seeking expert)."""

from __future__ import annotations

import torch

import inference
import models
from models.planning import shortest_path_policy

from . import close, exercise

ENV = models.GridWorld(2, 3, slip=0.1)
MODEL = models.PolicyRecognition(ENV, models.NeighborNoise(ENV, p_correct=0.8))
TRUTH = shortest_path_policy(ENV, (1, 0))
DEPARTURES = torch.tensor([0.0, 3e-5, 0.02, 0.0999, 0.1, 2.5, 0.0, 7e-3], dtype=torch.float64)


def _verify_1(classify) -> None:
    assert callable(classify), "the answer is a function classify(departures) -> dict of masks"
    got = classify(DEPARTURES)
    expected = inference.evidence_classes(DEPARTURES)
    for name, mask in expected.items():
        assert name in got, "classify must return the masks 'none', 'faint' and 'some'"
        assert torch.equal(torch.as_tensor(got[name], dtype=torch.bool), mask), (
            f"'{name}': got {torch.as_tensor(got[name]).int().tolist()}, expected "
            f"{mask.int().tolist()} (faint: above 0 and below 0.1)")


def _solution_classify(d):
    return {"none": d == 0, "faint": (d > 0) & (d < 0.1), "some": d >= 0.1}


def _verify_2(accuracy_by_hand) -> None:
    assert callable(accuracy_by_hand), "the answer is a function accuracy_by_hand(fit, truth)"
    for seed in (2, 5, 11):
        demos = MODEL.simulate(TRUTH, n_trajectories=1, length=4, seed=seed)
        fit = inference.em(MODEL, demos, seed=0)
        close(accuracy_by_hand(fit, TRUTH), inference.policy_accuracy(fit, TRUTH), 1e-12,
              f"fair accuracy on data set {seed} (undetermined states score 1/A)")


def _solution_accuracy(fit, truth):
    hit = (fit.policy == truth).double()
    return float(torch.where(fit.determined, hit, 1.0 / ENV.n_actions).mean())


def _naive_accuracy(fit, truth):
    return float((fit.policy == truth).double().mean())


FAINT_DEMOS = MODEL.simulate(TRUTH, n_trajectories=1, length=4, seed=0)  # runs[0]


def _largest_change() -> float:
    fit = inference.em(MODEL, FAINT_DEMOS, seed=0)
    s = int(fit.departures.argmin())
    candidates = fit.policy.repeat(ENV.n_actions, 1)
    candidates[:, s] = torch.arange(ENV.n_actions)
    ll = MODEL.score(FAINT_DEMOS, candidates).sum(-1)
    return float(ll.max() - ll.min())


def _verify_3(answer) -> None:
    expected = _largest_change()
    assert abs(float(answer) - expected) <= 1e-6 * expected + 1e-15, (
        f"the actions at that state move log p(y | pi) by at most {expected:.3e} nats, "
        f"not {float(answer):.3e}")


check_exercise_1 = exercise("exercise 1 of tutorial 09", _verify_1,
                            lambda: _solution_classify,
                            lambda: lambda d: {"none": d == 0, "faint": d < 0.1, "some": d >= 0.1})
check_exercise_2 = exercise("exercise 2 of tutorial 09", _verify_2,
                            lambda: _solution_accuracy, lambda: _naive_accuracy)
check_exercise_3 = exercise("exercise 3 of tutorial 09", _verify_3, _largest_change,
                            lambda: 0.0)

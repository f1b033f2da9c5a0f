"""inference.policy_accuracy and evidence_classes: fair scores where the data decide nothing.

Oracles: hand-counted accuracies; the expectation of a uniformly random tie-break (1/A) at
undetermined states; EM's own determined mask on data that leave states without evidence.
"""

from __future__ import annotations

import math

import pytest
import torch

import inference
import models
from pgm import ModelError


def test_plain_accuracy_counts_matches():
    assert inference.policy_accuracy([0, 1, 2, 3], [0, 1, 0, 0]) == 0.5
    assert inference.policy_accuracy([0, 1, 2, 3], [0, 1, 0, 0], [2, 3]) == 0.0
    mask = torch.tensor([True, False, False, False])
    assert inference.policy_accuracy([0, 1, 2, 3], [0, 1, 0, 0], mask) == 1.0
    assert math.isnan(inference.policy_accuracy([0, 1], [0, 1], torch.zeros(2, dtype=bool)))


def test_undetermined_states_score_at_chance():
    # state 1 is a miss and state 2 a hit by tie-break: both are worth 1/4 when undetermined
    determined = torch.tensor([True, False, False])
    acc = inference.policy_accuracy([0, 3, 2], [0, 1, 2], determined=determined, n_actions=4)
    assert acc == pytest.approx((1 + 0.25 + 0.25) / 3)
    with pytest.raises(ModelError, match="n_actions"):
        inference.policy_accuracy([0, 3, 2], [0, 1, 2], determined=determined)


def test_a_stochastic_estimate_is_credited_its_chance_of_the_true_action():
    table = torch.tensor([[0.5, 0.5], [0.1, 0.9]], dtype=torch.float64)
    assert inference.policy_accuracy(table, [0, 1]) == pytest.approx((0.5 + 0.9) / 2)


def test_an_em_result_brings_its_determined_mask():
    env = models.GridWorld(4, 4, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    truth = torch.full((env.n_states,), 1)
    demos = model.simulate(truth, 2, 4, seed=0)
    fit = inference.em(model, demos)
    assert not fit.determined.all() and fit.determined.any()  # some states have no evidence
    classes = inference.evidence_classes(fit.departures)
    assert torch.equal(classes["none"] | classes["faint"] | classes["some"],
                       torch.ones(env.n_states, dtype=torch.bool))
    assert not (~fit.determined & ~classes["none"]).any()  # flat Q rows have no evidence
    expected = torch.where(fit.determined, (fit.policy == truth).double(), 0.25).mean()
    assert inference.policy_accuracy(fit, truth) == pytest.approx(float(expected))
    assert inference.policy_accuracy(fit.policy, truth) == float((fit.policy == truth).double()
                                                                 .mean())


@pytest.mark.parametrize("bad", ["0123", None, 3.5, torch.zeros(3).to_sparse(),
                                 torch.zeros(3, device="meta"), [True, False, True]])
def test_bad_policies_are_model_errors(bad):
    with pytest.raises(ModelError):
        inference.policy_accuracy(bad, [0, 1, 2])

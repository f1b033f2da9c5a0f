"""pgm.enum.marginals on models with one-value sites (issue 9, item 10): Pyro cannot enumerate
a site of one value, so such a site gets marginal 1 and every other marginal stays exact."""

from __future__ import annotations

import torch

import pgm
from models import Environment, PolicyRecognition, TabularObservation


def _model(trans: list, emission: list) -> PolicyRecognition:
    return PolicyRecognition(Environment(torch.tensor(trans, dtype=torch.float64)),
                             TabularObservation(torch.tensor(emission, dtype=torch.float64)))


def test_one_state_model_has_marginals_of_one():
    model = _model([[[1.0]], [[1.0]]], [[0.5, 0.5]])
    demos = model.simulate(torch.zeros(1, dtype=torch.long), 3, 4, seed=0)
    out = pgm.enum.marginals(model.pyro_model, demos, torch.zeros(1, dtype=torch.long))
    assert list(out) == ["s_0", "a_0", "s_1", "a_1", "s_2", "a_2", "s_3"]
    assert out["s_0"].shape == (3, 1) and torch.equal(out["s_0"], torch.ones(3, 1,
                                                                             dtype=torch.float64))
    # two actions: enumerated; the deterministic policy takes action 0
    assert torch.allclose(out["a_2"], torch.tensor([[1.0, 0.0]] * 3, dtype=torch.float64))


def test_one_action_model_matches_the_chain_engine():
    model = _model([[[0.7, 0.3], [0.0, 1.0]]], [[0.9, 0.1], [0.3, 0.7]])
    policy = torch.zeros(2, dtype=torch.long)
    demos = model.simulate(policy, 3, 5, seed=1)
    out = pgm.enum.marginals(model.pyro_model, demos, policy)
    assert out["a_0"].shape == (3, 1) and bool((out["a_0"] == 1).all())
    states = model.stack_states(out, demos)
    exact = model.posterior(demos, policy).state_marginals
    assert torch.allclose(states, exact, rtol=0, atol=1e-12)
    assert float(states[:, :, 1].min()) < 0.99  # the test compares something non-trivial

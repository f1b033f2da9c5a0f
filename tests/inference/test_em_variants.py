"""EM on the variants: monotone objectives, recovery of the generating policies, MAP-EM equal to
brute force under every prior, a user's Pyro program fitted like the variant it mirrors, and
the M-step guard rails (a prior's m_step returning a list, a float tensor or a worse policy)."""

from __future__ import annotations

import itertools

import pyro
import pyro.distributions as dist
import pytest
import torch

import inference
import models
from models import priors
from models.priors import for_table
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

F64 = torch.float64
RTOL = 1e-9


def monotone(history):
    return all(b >= a - RTOL * abs(a) for a, b in itertools.pairwise(history))


def corridor():
    env = models.GridWorld(1, 3, slip=0.1)
    return env, models.NeighborNoise(env, 0.8)


def tiny(kind: str):
    """(model with fixed parameters, demos) on a 1x3 corridor: 4^6 tables of two policies."""
    env, obs = corridor()
    if kind == "mixture":
        model = models.MixturePolicy(env, obs, 2, [0.4, 0.6])
        truth = torch.tensor([[3, 3, 0], [2, 2, 1]])
    elif kind == "switching":
        model = models.SwitchingPolicy(env, obs, 2, [[0.8, 0.2], [0.3, 0.7]], start=[0.5, 0.5])
        truth = torch.tensor([[3, 3, 0], [2, 2, 1]])
    else:
        model = models.ActionEvidence(env, models.HeadingSensor(env, obs, 0.7))
        truth = torch.tensor([3, 3, 2])
    return model, model.simulate(truth, 4, 5, seed=1)


def priors_for(env):
    return {"uniform": priors.Uniform(), "categorical": priors.Categorical([0.1, 0.2, 0.3, 0.4]),
            "potts": priors.Potts(env.neighbors, 1.0), "goal": priors.GoalDirected(env, 2, 2.0),
            "regions": priors.Regions(env.neighbors, 2, beta=1.0, epsilon=0.1)}


@pytest.mark.parametrize("kind", ["mixture", "switching", "action_evidence"])
@pytest.mark.parametrize("name", ["uniform", "categorical", "potts", "goal", "regions"])
def test_map_em_equals_brute_force_on_tiny_problems(kind, name):
    model, demos = tiny(kind)
    prior = priors_for(model.env)[name]
    bf = inference.brute_force(model, demos, prior)
    assert bf.policies.shape[1:] == model.policy_shape
    seen = for_table(prior, model.policy_shape)  # the prior over the whole table, as EM sees it
    objective = bf.log_likelihood + seen.log_prob_many(bf.policies, model.n_actions)
    fit = inference.em(model, demos, prior, seed=0)
    assert fit.policy.shape == model.policy_shape
    assert fit.log_posterior == pytest.approx(float(objective.max()), rel=RTOL)
    assert monotone(fit.history) and monotone(fit.soft_history)
    assert fit.log_likelihood == pytest.approx(
        float(model.log_likelihood(demos, fit.policy).sum()), rel=1e-12)


@pytest.mark.parametrize("make", [
    lambda env, obs: models.MixturePolicy(env, obs, 2),
    lambda env, obs: models.SwitchingPolicy(env, obs, 2),
    lambda env, obs: models.ActionEvidence(env, models.HeadingSensor(env, obs, 0.7)),
    lambda env, obs: models.LearnedDynamics(models.SlipDynamics(env), obs, theta=[0.3]),
], ids=["mixture", "switching", "action_evidence", "learned_dynamics"])
@pytest.mark.parametrize("learn_initial", [False, True])
def test_em_objective_never_decreases_while_learning_the_models_parameters(make, learn_initial):
    env = models.GridWorld(2, 3, slip=0.1)
    model = make(env, models.NeighborNoise(env, 0.8))
    gen = torch.Generator().manual_seed(3)
    truth = torch.randint(0, 4, model.policy_shape, generator=gen)
    demos = model.simulate(truth, 6, 8, seed=2)
    fit = inference.em(model, demos, n_restarts=3, seed=1, learn_initial=learn_initial)
    assert monotone(fit.history) and monotone(fit.soft_history)
    assert fit.log_likelihood == pytest.approx(
        float(fit.model.log_likelihood(demos, fit.policy).sum()), rel=1e-12)


def test_em_learns_mixture_weights_and_recovers_the_experts():
    env = models.GridWorld(3, 3, slip=0.1)
    truth = torch.tensor([[3] * 9, [1] * 9])  # right everywhere, down everywhere
    data_model = models.MixturePolicy(env, models.NeighborNoise(env, 0.9), 2, [0.3, 0.7])
    demos = data_model.simulate(truth, 60, 10, seed=2)
    fit = inference.em(models.MixturePolicy(env, models.NeighborNoise(env, 0.9), 2), demos,
                       n_restarts=4, seed=0)
    order = [0, 1] if fit.policy[0, 0] == 3 else [1, 0]
    policy, weights = fit.policy[order], fit.model.weights[order]
    # where the expert's move matters (not into a wall), it is recovered
    for k, blocked in ((0, [2, 5, 8]), (1, [6, 7, 8])):
        moving = [s for s in range(9) if s not in blocked]
        assert torch.equal(policy[k, moving], truth[k, moving]), fit.policy
    experts = torch.tensor([m[0] for m in demos.meta["modes"]])
    share = float((experts == 1).double().mean())
    assert abs(float(weights[1]) - share) < 0.05


def test_em_recovers_a_switching_policy_and_its_switch_matrix():
    env = models.GridWorld(3, 3, slip=0.1)
    truth = torch.tensor([[3] * 9, [1] * 9])
    data_model = models.SwitchingPolicy(env, models.NeighborNoise(env, 0.9), 2,
                                        [[0.9, 0.1], [0.1, 0.9]])
    demos = data_model.simulate(truth, 40, 15, seed=3)
    # label switches at a few states are local optima: the odd restarts start afresh (on
    # seed 2, 8 restarts stop 0.8 nats short of the generating tables)
    fit = inference.em(models.SwitchingPolicy(env, models.NeighborNoise(env, 0.9), 2), demos,
                       n_restarts=4, seed=0)
    order = [0, 1] if fit.policy[0, 0] == 3 else [1, 0]
    policy = fit.policy[order]
    for k, blocked in ((0, [2, 5, 8]), (1, [6, 7, 8])):
        moving = [s for s in range(9) if s not in blocked]
        assert torch.equal(policy[k, moving], truth[k, moving]), fit.policy
    assert fit.log_likelihood >= float(data_model.log_likelihood(demos, truth).sum()) - 1e-6
    switch = fit.model.switch[order][:, order]
    assert (switch.diagonal() > 0.8).all()


def test_em_recovers_a_policy_from_a_heading_sensor_and_known_actions():
    env = models.GridWorld(3, 3, slip=0.2)
    sensor = models.HeadingSensor(env, models.NeighborNoise(env, 0.6), 0.8)
    model = models.ActionEvidence(env, sensor)
    truth = torch.tensor([3, 3, 1, 3, 3, 1, 0, 3, 0])
    demos = model.simulate(truth, 20, 10, seed=0)
    actions = [torch.where(torch.arange(len(a)) % 3 == 0, a, -1) for a in demos.actions]
    partial = models.Demonstrations(demos.observations, actions=actions)
    fit = inference.em(model, partial, seed=0)
    visited = torch.unique(torch.cat(demos.states[:]))
    assert torch.equal(fit.policy[visited], truth[visited])
    assert monotone(fit.history)


def test_dirichlet_map_em_on_a_mixture_is_a_fixed_point_of_its_m_step():
    env, obs = corridor()
    model, demos = tiny("mixture")
    prior = priors.Dirichlet(2.0)
    fit = inference.em(model, demos, prior, max_iter=500, tol=1e-12)
    assert fit.policy.shape == (2, 3, 4) and fit.stochastic
    stats = model.statistics(demos, fit.policy)
    again = for_table(prior, model.policy_shape).m_step(stats.action_counts, fit.policy)
    torch.testing.assert_close(again, fit.policy, rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------- user programs
ENV = models.Environment(torch.tensor([[[0.2, 0.8, 0.0], [0.0, 0.2, 0.8], [0.8, 0.0, 0.2]],
                                [[0.2, 0.0, 0.8], [0.8, 0.2, 0.0], [0.0, 0.8, 0.2]]],
                               dtype=F64))
OBS = models.TabularObservation([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8]])
SWITCH = torch.tensor([[0.85, 0.15], [0.25, 0.75]], dtype=F64)
ENUM = {"enumerate": "parallel"}


def switching_program(demos, policy):
    """A switching policy written by hand: modes m_t, states s_t, actions, observations."""
    y = demos.padded()
    B, L = y.shape
    valid = torch.arange(L) < demos.lengths[:, None]
    log_t, log_e, stay = ENV.transitions.log(), OBS.probs.log(), torch.eye(3, dtype=F64).log()
    with pyro.plate("trajectories", B, dim=-1):
        m = pyro.sample("m_0", dist.Categorical(torch.tensor([0.5, 0.5], dtype=F64)),
                        infer=ENUM)
        s = pyro.sample("s_0", dist.Categorical(torch.full((3,), 1 / 3, dtype=F64)),
                        infer=ENUM)
        pyro.sample("y_0", dist.Categorical(logits=log_e[s]).mask(y[:, 0] >= 0),
                    obs=y[:, 0].clamp(min=0))
        for t in pyro.markov(range(1, L)):
            a = policy.act(f"a_{t - 1}", s, policy=m, mask=valid[:, t])
            s = pyro.sample(f"s_{t}", dist.Categorical(
                logits=torch.where(valid[:, t, None], log_t[a, s], stay[s])), infer=ENUM)
            m = pyro.sample(f"m_{t}", dist.Categorical(
                logits=torch.where(valid[:, t, None], SWITCH.log()[m],
                                   torch.eye(2, dtype=F64).log()[m])), infer=ENUM)
            pyro.sample(f"y_{t}", dist.Categorical(logits=log_e[s]).mask(y[:, t] >= 0),
                        obs=y[:, t].clamp(min=0))


@pytest.mark.parametrize("prior", [None, priors.Categorical([0.3, 0.7])], ids=["ml", "map"])
def test_a_user_program_and_the_variant_it_mirrors_give_the_same_fit(prior):
    variant = models.SwitchingPolicy(ENV, OBS, 2, SWITCH, start=[0.5, 0.5])
    program = models.PyroProgram(switching_program, 3, 2, n_policies=2)
    truth = torch.tensor([[0, 0, 1], [1, 1, 0]])
    sim = variant.simulate(truth, 4, 5, seed=3)
    demos = models.Demonstrations([y[:n] for y, n in zip(sim.observations, [5, 3, 5, 4],
                                                  strict=True)])
    a = inference.em(variant, demos, prior, seed=0)
    b = inference.em(program, demos, prior, seed=0, soft_iter=10)
    assert torch.equal(a.policy, b.policy)
    assert b.log_posterior == pytest.approx(a.log_posterior, rel=RTOL)
    assert b.log_likelihood == pytest.approx(a.log_likelihood, rel=RTOL)


# ----------------------------------------------------------------------------- guard rails
class _Listing(priors.Uniform):
    def m_step(self, Q, current=None):
        return Q.argmax(-1).tolist()


class _Floating(priors.Uniform):
    def m_step(self, Q, current=None):
        return Q.argmax(-1).double()


class _Worse(priors.Uniform):
    def m_step(self, Q, current=None):
        return Q.argmin(-1)  # lowers sum_s Q[s, pi_s]


@pytest.mark.parametrize("prior, pattern", [
    (_Listing(), "_Listing(.m_step returned a list| failed)"),
    (_Floating(), "_Floating.m_step returned a torch.float64 tensor"),
    (_Worse(), "_Worse.m_step returned a policy that lowers its own objective"),
], ids=["list", "float", "worse"])
@pytest.mark.parametrize("kind", ["single", "mixture"])
def test_bad_m_steps_are_named(prior, pattern, kind):
    env, obs = corridor()
    model = models.PolicyRecognition(env, obs) if kind == "single" else \
        models.MixturePolicy(env, obs, 2)
    truth = torch.tensor([3, 3, 0]) if kind == "single" else torch.tensor([[3, 3, 0],
                                                                            [2, 2, 1]])
    demos = model.simulate(truth, 3, 6, seed=0)
    with pytest.raises(ModelError, match=pattern):
        inference.em(model, demos, prior, search="local", polish=False)


def test_fits_of_variants_save_and_load():
    model, demos = tiny("switching")
    prior = priors.Potts(model.env.neighbors, 0.5)
    fit = inference.em(model, demos, prior, seed=0)

    def reload(path):
        inference.save(path, fit, prior=prior)
        return inference.load(path)

    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        loaded = reload(Path(tmp) / "fit.json")
    assert torch.equal(loaded.result.policy, fit.policy)
    assert loaded.result.model.describe() == fit.model.describe()

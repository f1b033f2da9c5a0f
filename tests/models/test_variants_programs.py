"""A user's own Pyro program as a policy model (models.PyroProgram), the guard rails of
declarations, and user-defined observation models through the registry.

The hand-written program below is the mixture of experts; its TraceEnum scores and E-step
must equal MixturePolicy's fast engine to 1e-9 (per trajectory, with padding and missing
observations, and for a single trajectory: a plate of size one).
"""

from __future__ import annotations

import math

import pyro
import pyro.distributions as dist
import pytest
import torch

from models import (
    Demonstrations,
    Environment,
    GridWorld,
    MixturePolicy,
    ObservationModel,
    PolicyRecognition,
    PyroProgram,
    TabularObservation,
    model_from_description,
    observation_from_description,
)
from models.registry import register
from pgm import ImpossibleData, ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

RTOL = 1e-9
F64 = torch.float64
ENUM = {"enumerate": "parallel"}
T = torch.tensor([[[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
                  [[0.1, 0.0, 0.9], [0.9, 0.1, 0.0], [0.0, 0.9, 0.1]]], dtype=F64)
ENV = Environment(T)
E = torch.tensor([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8]], dtype=F64)
OBS = TabularObservation(E)
WEIGHTS = torch.tensor([0.4, 0.6], dtype=F64)
TRUTH = torch.tensor([[0, 0, 1], [1, 1, 0]])


def mixture_program(demos, policy):
    """The mixture of two experts, written by hand on the original variables."""
    y = demos.padded()
    B, L = y.shape
    valid = torch.arange(L) < demos.lengths[:, None]
    with pyro.plate("trajectories", B, dim=-1):
        k = pyro.sample("k", dist.Categorical(WEIGHTS), infer=ENUM)
        s = pyro.sample("s_0", dist.Categorical(torch.full((3,), 1 / 3, dtype=F64)),
                        infer=ENUM)
        pyro.sample("y_0", dist.Categorical(E[s]).mask(y[:, 0] >= 0), obs=y[:, 0].clamp(min=0))
        for t in pyro.markov(range(1, L)):
            a = policy.act(f"a_{t - 1}", s, policy=k, mask=valid[:, t])
            stay = torch.eye(3, dtype=F64).log()[s]
            s = pyro.sample(f"s_{t}", dist.Categorical(  # logits keep the exact zeros
                logits=torch.where(valid[:, t, None], T.log()[a, s], stay)), infer=ENUM)
            pyro.sample(f"y_{t}", dist.Categorical(E[s]).mask(y[:, t] >= 0),
                        obs=y[:, t].clamp(min=0))


PROGRAM = PyroProgram(mixture_program, 3, 2, n_policies=2)
MIXTURE = MixturePolicy(ENV, OBS, 2, WEIGHTS)


def demos() -> Demonstrations:
    sim = MIXTURE.simulate(TRUTH, 5, 5, seed=0)
    ys = [y.clone() for y in sim.observations]
    ys[1] = ys[1][:3]
    ys[2][2] = -1
    return Demonstrations(ys)


def close(a, b):
    torch.testing.assert_close(torch.as_tensor(a), torch.as_tensor(b), rtol=RTOL, atol=1e-12)


@pytest.mark.parametrize("policy", [TRUTH, torch.tensor([[[0.3, 0.7], [0.5, 0.5], [1.0, 0.0]],
                                                         [[0.2, 0.8], [0.9, 0.1], [0.4, 0.6]]],
                                                        dtype=F64)], ids=["det", "stoch"])
def test_a_hand_written_program_scores_like_the_composed_variant(policy):
    data = demos()
    close(PROGRAM.log_likelihood(data, policy), MIXTURE.log_likelihood(data, policy))
    a, b = PROGRAM.statistics(data, policy), MIXTURE.statistics(data, policy)
    close(a.log_likelihood, b.log_likelihood)
    close(a.action_counts, b.action_counts)
    close(PROGRAM.score(data, TRUTH[None]), MIXTURE.score(data, TRUTH[None]))


def test_exact_scores_are_the_deterministic_m_step_table():
    """Q[k, s, a] = log p(y | one entry changed) - log p(y | pi), entry by entry."""
    data = demos()
    q = PROGRAM.statistics(data, TRUTH).q
    base = float(MIXTURE.log_likelihood(data, TRUTH).sum())
    for k in range(2):
        for s in range(3):
            other = TRUTH.clone()
            other[k, s] = 1 - other[k, s]
            gain = float(MIXTURE.score(data, other[None]).sum()) - base
            assert q[k, s, 1 - TRUTH[k, s]] == pytest.approx(gain, rel=RTOL, abs=1e-9)
            assert q[k, s, TRUTH[k, s]] == 0


def test_a_single_trajectory_is_handled_despite_pyro_3102():
    one = demos()[[0]]
    close(PROGRAM.log_likelihood(one, TRUTH), MIXTURE.log_likelihood(one, TRUTH))
    close(PROGRAM.statistics(one, TRUTH).action_counts,
          MIXTURE.statistics(one, TRUTH).action_counts)
    expert = PROGRAM.marginals(one, TRUTH)["k"]
    per = torch.stack([PolicyRecognition(ENV, OBS).log_likelihood(one, TRUTH[k])[0]
                       for k in range(2)])
    close(expert, torch.softmax(per + WEIGHTS.log(), 0))


# ----------------------------------------------------------------------------- guard rails
def _not_enumerated(demos, policy):
    with pyro.plate("trajectories", len(demos), dim=-1):
        s = pyro.sample("s_0", dist.Categorical(torch.full((3,), 1 / 3, dtype=F64)))
        policy.act("a_0", s)


def _no_action(demos, policy):
    with pyro.plate("trajectories", len(demos), dim=-1):
        s = pyro.sample("s_0", dist.Categorical(torch.full((3,), 1 / 3, dtype=F64)),
                        infer=ENUM)
        pyro.sample("y_0", dist.Categorical(E[s]), obs=demos.padded()[:, 0])


def _nothing_latent(demos, policy):
    with pyro.plate("trajectories", len(demos), dim=-1):
        pyro.sample("y_0", dist.Categorical(E[0]), obs=demos.padded()[:, 0])


def _wrong_policy_index(demos, policy):
    with pyro.plate("trajectories", len(demos), dim=-1):
        s = pyro.sample("s_0", dist.Categorical(torch.full((3,), 1 / 3, dtype=F64)),
                        infer=ENUM)
        policy.act("a_0", s)  # the table holds two policies


@pytest.mark.parametrize("program, n_policies, pattern", [
    (_not_enumerated, 1, "site 's_0' .* not enumerated"),
    (_no_action, 1, "never draws an action through policy.act"),
    (_nothing_latent, 1, "declares no enumerated site"),
    (_wrong_policy_index, 2, "pass policy="),
], ids=["not-enumerated", "no-act", "nothing-latent", "policy-index"])
def test_declarations_that_em_cannot_use_are_named(program, n_policies, pattern):
    model = PyroProgram(program, 3, 2, n_policies=n_policies)
    policy = torch.zeros((3,) if n_policies == 1 else (2, 3), dtype=torch.long)
    with pytest.raises(ModelError, match=pattern):
        model.statistics(Demonstrations([[0, 1], [2, 2]]), policy)


def test_impossible_data_raise_impossible_data_naming_trajectories():
    data = Demonstrations([[0, 1], [0, 0, 0, 0]])
    impossible = MixturePolicy(ENV, TabularObservation(torch.eye(3, dtype=F64)), 2, WEIGHTS)

    def exact(demos, policy):  # the same program, exact observations, zeros kept as logits
        y, log_t, log_e = demos.padded(), T.log(), torch.eye(3, dtype=F64).log()
        with pyro.plate("trajectories", len(demos), dim=-1):
            s = pyro.sample("s_0", dist.Categorical(torch.full((3,), 1 / 3, dtype=F64)),
                            infer=ENUM)
            k = pyro.sample("k", dist.Categorical(WEIGHTS), infer=ENUM)
            pyro.sample("y_0", dist.Categorical(logits=log_e[s]), obs=y[:, 0])
            for t in pyro.markov(range(1, y.shape[1])):
                valid = t < demos.lengths
                a = policy.act(f"a_{t}", s, policy=k, mask=valid)
                s = pyro.sample(f"s_{t}", dist.Categorical(logits=torch.where(
                    valid[:, None], log_t[a, s], log_e[s])), infer=ENUM)
                pyro.sample(f"y_{t}", dist.Categorical(logits=log_e[s]).mask(y[:, t] >= 0),
                            obs=y[:, t].clamp(min=0))

    policy = torch.ones(2, 3, dtype=torch.long)  # T[1, 0, 1] = 0: 0 -> 1 impossible
    model = PyroProgram(exact, 3, 2, n_policies=2)
    with pytest.raises(ImpossibleData, match=r"\[0\]"):
        model.log_likelihood(data, policy)
    with pytest.raises(ImpossibleData):
        model.statistics(data, policy)
    assert torch.isneginf(model.score(data, policy[None])[0, 0])
    close(model.score(data, policy[None])[0, 1], impossible.score(data, policy[None])[0, 1])


def test_what_a_program_cannot_do_is_explained():
    with pytest.raises(ModelError, match="register"):
        PROGRAM.describe()
    with pytest.raises(ModelError, match="simulate="):
        PROGRAM.simulate(TRUTH, 2, 3)
    simulating = PyroProgram(mixture_program, 3, 2, n_policies=2,
                             simulate=lambda table, n, length, seed:
                             MIXTURE.simulate(table, n, length, seed))
    assert len(simulating.simulate(TRUTH, 2, 3, seed=0)) == 2
    with pytest.raises(ModelError, match="callable"):
        PyroProgram(None, 3, 2)


# ----------------------------------------------------------------------------- user sensors
@register("observation", "poisson_counts")
class PoissonCounts(ObservationModel):
    """A user's sensor: a count y ~ Poisson(rates[s]) (no n_symbols, the default check)."""

    discrete = True

    def __init__(self, rates, scale: float = 1.0):
        self.rates = torch.as_tensor(rates, dtype=F64)
        self.n_states = len(self.rates)
        self.scale = scale  # != 1: the Pyro program's distribution disagrees with the chain's

    def log_likelihood(self, y):
        y = torch.as_tensor(y)
        v = y.clamp(min=0).double()[..., None]
        ll = v * self.rates.log() - self.rates - torch.lgamma(v + 1)
        return torch.where((y < 0)[..., None], torch.zeros((), dtype=F64), ll)

    def distribution(self, states):
        return dist.Poisson(self.rates[states] * self.scale)

    def sample(self, states, generator=None):
        return torch.poisson(self.rates[states], generator=generator).long()

    def describe(self):
        return {"kind": "poisson_counts", "rates": self.rates.tolist()}

    @classmethod
    def from_description(cls, description, env):
        return cls(description["rates"])


def test_a_user_sensor_round_trips_and_falls_back_to_dense_evidence():
    grid = GridWorld(2, 2)
    model = PolicyRecognition(grid, PoissonCounts([2.0, 7.5, 13.0, 31.0]))
    data = model.simulate(torch.tensor([3, 1, 3, 0]), 3, 6, seed=0)
    assert isinstance(model.evidence(data), torch.Tensor)  # no n_symbols: dense evidence
    again = model_from_description(model.describe())
    close(again.log_likelihood(data, torch.tensor([3, 1, 3, 0])),
          model.log_likelihood(data, torch.tensor([3, 1, 3, 0])))
    assert type(observation_from_description(model.observation.describe(), grid)) \
        is PoissonCounts
    with pytest.raises(ModelError, match="time step 1: observation -3"):
        model.log_likelihood(Demonstrations([[4, -3]]), torch.tensor([3, 1, 3, 0]))


def test_check_consistency_compares_the_engines_and_catches_a_disagreement():
    """Large counts: int64 observations would make Pyro's Poisson evaluate lgamma in float32
    (~1e-6 nats off); the program casts them, so the engines agree to round-off. A sensor whose
    Pyro distribution differs from its log-likelihood is caught and named."""
    grid = GridWorld(2, 2)
    policy = torch.tensor([3, 1, 3, 0])
    model = PolicyRecognition(grid, PoissonCounts([2.0, 70.5, 130.0, 310.0]))
    data = model.simulate(policy, 3, 6, seed=0)
    assert int(torch.cat(data.observations).max()) > 100
    assert model.check_consistency(data) <= RTOL
    off = PolicyRecognition(grid, PoissonCounts([2.0, 70.5, 130.0, 310.0], scale=1.001))
    with pytest.raises(ModelError, match="disagree on trajectory 0"):
        off.check_consistency(data)
    assert math.isfinite(MIXTURE.check_consistency(demos(), TRUTH))


def test_the_enumeration_engine_refuses_a_latent_site_it_would_sample():
    """Before: pgm.enum.log_likelihood returned log p(s, y) of one random draw of s, with a
    Pyro warning only."""
    import pgm

    def sampled(y):
        s = pyro.sample("s", dist.Categorical(torch.tensor([0.5, 0.5], dtype=F64)))
        pyro.sample("y", dist.Categorical(logits=E[:2, :2].log()[s]), obs=y)

    with pytest.raises(ModelError, match="site 's' is latent but not enumerated"):
        pgm.enum.log_likelihood(sampled, torch.tensor(1))

"""Mixture and switching policies (models.MixturePolicy, models.SwitchingPolicy).

Each variant is a chain on (mode, state) built from parts. Three independent computations must
agree to 1e-9 relative on tiny problems with missing observations, padding and structural
zeros (a zero in the switch matrix, the transitions, the observation table and the initial
distribution):

* the fast engine (``model.log_likelihood``, ``model.statistics``);
* TraceEnum on the model's Pyro program, written on the original variables (expert or modes,
  states, actions, observations), with its E-step through zero tilts;
* an oracle below that enumerates every joint path of modes, states and actions from the
  factorisation and never builds a product chain.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

import pgm
from models import (
    Demonstrations,
    Environment,
    GridWorld,
    MixturePolicy,
    NeighborNoise,
    SwitchingPolicy,
    TabularObservation,
    model_from_description,
)
from models.variants import from_spec
from pgm import ImpossibleData, ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

RTOL = 1e-9
F64 = torch.float64

# ----------------------------------------------------------------------------- instances
# 3 states, 2 actions, zeros in T; state 2 never starts; symbol 2 is impossible in state 0
T = torch.tensor([[[0.7, 0.3, 0.0], [0.0, 0.6, 0.4], [0.5, 0.0, 0.5]],
                  [[0.2, 0.0, 0.8], [0.9, 0.1, 0.0], [0.0, 0.3, 0.7]]], dtype=F64)
ENV = Environment(T)
OBS = TabularObservation([[0.8, 0.2, 0.0], [0.1, 0.6, 0.3], [0.2, 0.2, 0.6]])
INITIAL = torch.tensor([0.6, 0.4, 0.0], dtype=F64)
WEIGHTS = torch.tensor([0.35, 0.65], dtype=F64)
SWITCH = torch.tensor([[0.8, 0.2], [0.0, 1.0]], dtype=F64)  # mode 1 never leaves
START = torch.tensor([0.7, 0.3], dtype=F64)
DETERMINISTIC = torch.tensor([[0, 1, 1], [1, 0, 0]])
STOCHASTIC = torch.tensor([[[0.3, 0.7], [1.0, 0.0], [0.5, 0.5]],
                           [[0.6, 0.4], [0.2, 0.8], [0.0, 1.0]]], dtype=F64)


def mixture():
    return MixturePolicy(ENV, OBS, 2, WEIGHTS, INITIAL)


def switching():
    return SwitchingPolicy(ENV, OBS, 2, SWITCH, INITIAL, start=START)


MODELS = {"mixture": mixture, "switching": switching}


def demos_for(model, policy, seed=0) -> Demonstrations:
    """Trajectories of lengths 4, 1, 3, 4 with missing observations (padding to 4)."""
    sim = model.simulate(policy, 4, 4, seed=seed)
    ys = [y.clone() for y in sim.observations]
    ys[0][1] = -1
    ys[1] = ys[1][:1]
    ys[2] = ys[2][:3]
    ys[2][0] = -1
    ys[3][3] = -1
    return Demonstrations(ys)


# ----------------------------------------------------------------------------- the oracle
def _table(policy) -> np.ndarray:
    p = torch.as_tensor(policy)
    if not p.is_floating_point():
        p = torch.nn.functional.one_hot(p, 2).double()
    return p.numpy()


def oracle(kind: str, demos: Demonstrations, policy):
    """log p(y_b) and, summed over trajectories, the expected first modes, first states,
    switches m -> m', per-mode moves (m, s, s') and action counts (m, s, a), by enumerating
    every (modes, states, actions) path."""
    pi, t, e = _table(policy), T.numpy(), OBS.probs.numpy()
    persistent = kind == "mixture"
    start, switch = (WEIGHTS.numpy(), np.eye(2)) if persistent else (START.numpy(),
                                                                      SWITCH.numpy())
    p1 = INITIAL.numpy()
    out = {"ll": [], "modes": np.zeros(2), "initial": np.zeros(3),
           "switches": np.zeros((2, 2)), "moves": np.zeros((2, 3, 3)),
           "actions": np.zeros((2, 3, 2))}
    for y in demos.observations:
        y, L = y.numpy(), len(y)
        paths = []
        for modes in itertools.product(range(2), repeat=L):
            for states in itertools.product(range(3), repeat=L):
                for acts in itertools.product(range(2), repeat=L - 1):
                    w = start[modes[0]] * p1[states[0]]
                    for i in range(L - 1):
                        m, s = modes[i], states[i]
                        w *= pi[m, s, acts[i]] * t[acts[i], s, states[i + 1]]
                        w *= switch[m, modes[i + 1]]
                    for i in range(L):
                        if y[i] >= 0:
                            w *= e[states[i], y[i]]
                    if w > 0:
                        paths.append((w, modes, states, acts))
        z = sum(w for w, *_ in paths)
        out["ll"].append(math.log(z))
        for w, modes, states, acts in paths:
            p = w / z
            out["modes"][modes[0]] += p
            out["initial"][states[0]] += p
            for i in range(L - 1):
                out["switches"][modes[i], modes[i + 1]] += p
                out["moves"][modes[i], states[i], states[i + 1]] += p
                out["actions"][modes[i], states[i], acts[i]] += p
    return out


def q_of(moves: np.ndarray) -> np.ndarray:
    """Q[m, s, a] = sum_j N_m[s, j] log T[a, s, j] (0 log 0 = 0)."""
    t = T.numpy()
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(moves[:, None] > 0, moves[:, None] * np.log(t)[None], 0.0)
    return terms.sum(-1).transpose(0, 2, 1)


def close(actual, expected, msg=""):
    np.testing.assert_allclose(np.asarray(actual), np.asarray(expected), rtol=RTOL,
                               atol=1e-12, err_msg=msg)


# ----------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("kind", MODELS)
@pytest.mark.parametrize("policy", [DETERMINISTIC, STOCHASTIC], ids=["det", "stoch"])
def test_fast_engine_pyro_program_and_path_enumeration_agree(kind, policy):
    model = MODELS[kind]()
    demos = demos_for(model, policy)
    exact = oracle(kind, demos, policy)
    close(model.log_likelihood(demos, policy), exact["ll"])
    for b in range(len(demos)):
        one = pgm.enum.log_likelihood(model.pyro_model, demos[[b]], policy, max_plate_nesting=1)
        close(float(one), exact["ll"][b], f"TraceEnum, trajectory {b}")
    close(float(pgm.enum.log_likelihood(model.pyro_model, demos, policy, max_plate_nesting=1)),
          sum(exact["ll"]))
    for engine in ("chain", "enum"):
        stats = model.statistics(demos, policy, engine=engine)
        close(stats.log_likelihood, sum(exact["ll"]), engine)
        close(stats.action_counts, exact["actions"], engine)
        close(stats.counts["switches"], exact["switches"], engine)
        close(stats.counts["modes"], exact["modes"], engine)
        close(stats.initial_counts, exact["initial"], engine)
        index, _ = ENV.successor_table()
        moves = np.take_along_axis(exact["moves"], index.numpy()[None].repeat(2, 0), 2)
        np.testing.assert_allclose(stats.transition_counts.numpy() * (moves > 0), moves,
                                   rtol=RTOL, atol=1e-12)
        q = q_of(exact["moves"])
        finite = np.isfinite(q)
        assert (np.isfinite(stats.q.numpy()) == finite).all(), engine
        close(stats.q.numpy()[finite], q[finite], engine)
    assert model.check_consistency(demos, policy) <= RTOL


@pytest.mark.parametrize("kind", MODELS)
def test_batched_scores_are_the_likelihoods(kind):
    model = MODELS[kind]()
    demos = demos_for(model, DETERMINISTIC, seed=4)
    candidates = torch.stack([DETERMINISTIC, DETERMINISTIC.flip(0), torch.zeros(2, 3).long()])
    scores = model.score(demos, candidates)
    for n, c in enumerate(candidates):
        try:
            expected = model.log_likelihood(demos, c)
        except ImpossibleData:
            assert torch.isneginf(scores[n]).any()
            continue
        close(scores[n], expected)


def test_a_mixture_of_one_policy_repeated_is_that_policy():
    """Identical experts: the mixture's likelihood is the single model's, whatever the weights."""
    from models import PolicyRecognition

    single = PolicyRecognition(ENV, OBS, INITIAL)
    demos = demos_for(single_mixture := mixture(), DETERMINISTIC)
    same = DETERMINISTIC[:1].repeat(2, 1)
    close(single_mixture.log_likelihood(demos, same), single.log_likelihood(demos, same[0]))


def test_switching_with_the_identity_is_the_mixture():
    mix = MixturePolicy(ENV, OBS, 2, START, INITIAL)
    stuck = SwitchingPolicy(ENV, OBS, 2, torch.eye(2, dtype=F64), INITIAL, start=START)
    demos = demos_for(mix, STOCHASTIC, seed=2)
    close(stuck.log_likelihood(demos, STOCHASTIC), mix.log_likelihood(demos, STOCHASTIC))


# ----------------------------------------------------------------------------- sparse paths
@pytest.mark.parametrize("make", [
    lambda env, obs: MixturePolicy(env, obs, 2, [0.4, 0.6]),
    lambda env, obs: SwitchingPolicy(env, obs, 3, [[0.8, 0.2, 0.0], [0.1, 0.8, 0.1],
                                                   [0.0, 0.3, 0.7]]),
], ids=["mixture", "switching"])
def test_row_sparse_transitions_and_sparse_evidence_equal_the_dense_chain(make):
    """On a 16x16 grid the base runs on its successor table and neighbour noise gives sparse
    evidence: the product keeps both, and matches the engine on the dense product."""
    env = GridWorld(16, 16, slip=0.1)
    model = make(env, NeighborNoise(env, 0.8))
    gen = torch.Generator().manual_seed(0)
    policy = torch.randint(0, 4, (model.n_policies, env.n_states), generator=gen)
    demos = model.simulate(policy, 5, 30, seed=1)
    table = model.action_table(policy)
    trans = model.chain_transitions(table)
    assert isinstance(trans, pgm.RowSparse) and isinstance(model.evidence(demos),
                                                           pgm.SparseEvidence)
    assert trans.index.shape[1] <= 3 * env.max_successors  # nnz(Z[m]) x successors
    dense = (model.chain_initial(table), trans.to_dense(float("-inf")),
             model.chain_evidence(demos), demos.lengths)
    close(model.log_likelihood(demos, policy), pgm.log_likelihood(*dense))
    fast, slow = model.statistics(demos, policy), model.project(pgm.expected_counts(*dense),
                                                                table)
    for name in ("switches", "modes", "transitions"):
        close(fast.counts[name], slow.counts[name], name)
    close(fast.action_counts, slow.action_counts)


# ----------------------------------------------------------------------------- simulation
def test_simulated_experts_never_change_and_follow_their_weights():
    model = MixturePolicy(ENV, OBS, 2, [0.2, 0.8], INITIAL)
    demos = model.simulate(DETERMINISTIC, 2000, 3, seed=5)
    modes = torch.tensor(demos.meta["modes"])
    assert (modes == modes[:, :1]).all()
    share = float((modes[:, 0] == 1).double().mean())
    assert abs(share - 0.8) < 4 * math.sqrt(0.16 / 2000)
    for b in range(50):  # every action is the acting expert's
        k, s, a = modes[b, 0], demos.states[b], demos.actions[b]
        assert torch.equal(a, DETERMINISTIC[k, s])


def test_simulated_modes_follow_the_switch_matrix():
    model = switching()
    demos = model.simulate(STOCHASTIC, 400, 20, seed=1)
    modes = torch.tensor(demos.meta["modes"])
    pairs = torch.stack([modes[:, :-1].reshape(-1), modes[:, 1:].reshape(-1)])
    from_zero = pairs[1][pairs[0] == 0]
    assert not ((pairs[0] == 1) & (pairs[1] == 0)).any()  # the structural zero
    assert abs(float((from_zero == 1).double().mean()) - 0.2) < 0.02
    assert model.simulate(STOCHASTIC, 3, 5, seed=7).meta == \
        model.simulate(STOCHASTIC, 3, 5, seed=7).meta


# ----------------------------------------------------------------------------- descriptions
@pytest.mark.parametrize("kind", MODELS)
def test_descriptions_round_trip_through_the_registry(kind):
    model = MODELS[kind]()
    again = model_from_description(model.describe())
    assert type(again) is type(model) and again.describe() == model.describe()
    demos = demos_for(model, DETERMINISTIC)
    close(again.log_likelihood(demos, DETERMINISTIC), model.log_likelihood(demos,
                                                                          DETERMINISTIC))


def test_learned_and_fixed_parameters_are_remembered():
    assert MixturePolicy(ENV, OBS, 2).learn_weights
    assert not MixturePolicy(ENV, OBS, 2, WEIGHTS).learn_weights
    free = SwitchingPolicy(ENV, OBS, 3)
    assert free.learn_switch and free.learn_start
    assert torch.allclose(free.switch.diagonal(), torch.full((3,), 0.9, dtype=F64))
    fixed = SwitchingPolicy(ENV, OBS, 2, SWITCH)
    assert not fixed.learn_switch and fixed.learn_start


@pytest.mark.parametrize("spec, cls, n", [("mixture:3", MixturePolicy, 3),
                                          ("switching:2", SwitchingPolicy, 2)])
def test_from_spec(spec, cls, n):
    model = from_spec(spec, ENV, OBS, INITIAL)
    assert type(model) is cls and model.n_policies == n
    assert torch.equal(model.initial, INITIAL)


@pytest.mark.parametrize("spec, pattern", [("mixture", "integer >= 2"), ("mixture:1", ">= 2"),
                                           ("switching:x", "integer"), ("telepathy", "accepted"),
                                           (3, "string"), ("learned_slip", "grid world")])
def test_bad_specs(spec, pattern):
    with pytest.raises(ModelError, match=pattern):
        from_spec(spec, ENV, OBS)


@pytest.mark.parametrize("build, pattern", [
    (lambda: MixturePolicy(ENV, OBS, 1), "PolicyRecognition"),
    (lambda: MixturePolicy(ENV, OBS, 2, [0.5, 0.6]), "weights"),
    (lambda: MixturePolicy(ENV, OBS, 2, [1.0]), r"\(2,\)"),
    (lambda: SwitchingPolicy(ENV, OBS, 2, [[0.5, 0.5]]), r"\(M, M\)"),
    (lambda: SwitchingPolicy(ENV, OBS, 2, [[0.5, 0.6], [0.5, 0.5]]), "switch"),
    (lambda: MixturePolicy(ENV, OBS, 2).log_likelihood(Demonstrations([[0]]), [0, 1, 1]),
     r"\(K, S\)"),
    (lambda: model_from_description({"kind": "mixture", "observation": {}}), "environment"),
])
def test_bad_arguments_raise_model_errors(build, pattern):
    with pytest.raises(ModelError, match=pattern):
        build()


@pytest.mark.parametrize("kind", MODELS)
def test_impossible_data_name_the_trajectory(kind):
    """Under action 0 everywhere, 0 -> 2 is impossible for every expert and mode."""
    model = MODELS[kind]()
    exact = type(model).from_description({**model.describe(), "observation": {"kind": "exact"}})
    demos = Demonstrations([[0, 1], [1, 0, 2]])
    policy = torch.zeros(2, 3, dtype=torch.long)
    scores = exact.score(demos, policy[None])
    assert torch.isfinite(scores[0, 0]) and torch.isneginf(scores[0, 1])
    with pytest.raises(ImpossibleData, match="trajectory 1"):
        exact.log_likelihood(demos, policy)

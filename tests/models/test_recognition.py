"""Tests of the Figure 3.1 policy-recognition model (models/recognition.py).

The model is declared once and yields two exact engines: the Pyro program
(``model.pyro_model`` through :mod:`pgm.enum`, states and actions enumerated) and the chain
potentials of the marginal state chain (``model.potentials`` through :mod:`pgm.chain`). They must
agree on every observation model and both policy kinds. An independent oracle enumerates every
state path AND action path of ``p(s, a, y | pi)`` directly from the factorisation

    s_1 ~ p1,  a_t ~ pi[s_t],  s_{t+1} ~ T[a_t, s_t],  y_t ~ p(y | s_t),

without using either engine.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import torch

import pgm
from models import (
    Demonstrations,
    Environment,
    ExactObservation,
    GaussianObservation,
    GridWorld,
    NeighborNoise,
    PolicyRecognition,
    TabularObservation,
    model_from_description,
)
from pgm import ModelError

try:  # tests/ is a rootdir package in some layouts, a plain directory on sys.path in others
    from tests.oracles import brute_force_chain
except ImportError:  # pragma: no cover
    from oracles import brute_force_chain

pytestmark = pytest.mark.usefixtures("torch_single_thread")

F64 = torch.float64
RTOL = 1e-9
ATOL = 1e-11
OBS_KINDS = ["tabular", "exact", "neighbor", "gaussian"]
POLICY_KINDS = ["deterministic", "stochastic"]


def close(actual, expected, rtol=RTOL, atol=ATOL, msg=""):
    actual = actual.detach().numpy() if hasattr(actual, "detach") else np.asarray(actual)
    expected = expected.detach().numpy() if hasattr(expected, "detach") else np.asarray(expected)
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=atol, err_msg=msg)


# ------------------------------------------------------------------------------- instances


def observation(kind: str, env, seed: int = 0):
    if kind == "tabular":
        rng = np.random.default_rng(seed)
        return TabularObservation(rng.dirichlet(np.ones(3), size=env.n_states))
    if kind == "exact":
        return ExactObservation(env)
    if kind == "neighbor":
        return NeighborNoise(env, 0.7)
    if kind == "gaussian":
        return GaussianObservation(env, 0.7)
    raise AssertionError(kind)


def policy_for(kind: str, S: int, A: int, seed: int = 0):
    rng = np.random.default_rng(100 + seed)
    if kind == "deterministic":
        return torch.as_tensor(rng.integers(0, A, size=S))
    probs = rng.dirichlet(np.ones(A), size=S)
    probs[np.arange(S), rng.integers(0, A, size=S)] = 0.0  # zero-heavy: one impossible action
    return torch.tensor(probs / probs.sum(-1, keepdims=True), dtype=F64)


def initial_for(S: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(200 + seed)
    p = rng.dirichlet(np.ones(S))
    p[S - 1] = 0.0  # one state that never starts a trajectory
    return torch.tensor(p / p.sum(), dtype=F64)


def mixed_demos(model: PolicyRecognition, policy, lengths, seed: int = 0) -> Demonstrations:
    """Simulated trajectories cut to ``lengths`` with a missing observation in the middle of
    every trajectory of length >= 3 and one extra all-missing trajectory of length 3."""
    sim = model.simulate(policy, len(lengths), max(lengths), seed=seed)
    ys, states = [], []
    for b, n in enumerate(lengths):
        y = sim.observations[b][:n].clone()
        if n >= 3:
            y[n // 2] = -1 if model.observation.discrete else math.nan
        ys.append(y)
        states.append(sim.states[b][:n])
    missing = torch.full((3,), -1) if model.observation.discrete else \
        torch.full((3, ys[0].shape[1]), math.nan, dtype=F64)
    ys.insert(1, missing)
    states.insert(1, sim.states[0][:3])
    return Demonstrations(ys, states)


SMALL_ENV = {0.0: GridWorld(2, 3, walls=[(1, 1)], slip=0.0),
             0.2: GridWorld(2, 3, walls=[(1, 1)], slip=0.2)}


def case(obs_kind: str, policy_kind: str, slip: float):
    env = SMALL_ENV[slip]
    S, A = env.n_states, env.n_actions
    model = PolicyRecognition(env, observation(obs_kind, env), initial_for(S))
    policy = policy_for(policy_kind, S, A)
    demos = mixed_demos(model, policy, [5, 1, 4, 3], seed=3)
    return model, policy, demos


CASES = [(o, p, s) for o in OBS_KINDS for p in POLICY_KINDS for s in (0.0, 0.2)]
CASE_IDS = [f"{o}-{p[:3]}-slip{s}" for o, p, s in CASES]


def expected_state_action_counts(model, policy, transition_counts):
    """C[s, a] = sum_j w[s, a] T[a, s, j] N[s, j] / P_w[s, j], with 0 / 0 = 0."""
    w = model.action_probabilities(policy)
    T = model.env.transitions
    P = torch.einsum("sa,asj->sj", w, T)
    ratio = torch.where(P > 0, transition_counts / P.clamp(min=1e-300), torch.zeros_like(P))
    return w * torch.einsum("asj,sj->sa", T, ratio)


# ------------------------------------------------------------------------------- brute force


def own_log_obs(obs, y: np.ndarray) -> np.ndarray:
    """(T, S) log p(y_t | s) from the model's parameters, computed here (0 where missing)."""
    if obs.discrete:
        table = obs.probs.numpy()
        with np.errstate(divide="ignore"):
            out = np.log(table[:, np.maximum(y, 0)].T)
        out[y < 0] = 0.0
        return out
    coords, sigma = obs.coords.numpy(), obs.sigma
    d = coords.shape[1]
    sq = ((y[:, None, :] - coords[None]) ** 2).sum(-1)
    out = -0.5 * sq / sigma**2 - d * math.log(sigma * math.sqrt(2 * math.pi))
    out[np.isnan(y).any(-1)] = 0.0
    return out


def joint_enumeration(model: PolicyRecognition, demos: Demonstrations, policy):
    """Everything about p(s, a, y | pi) by summing over all S^L state and A^(L-1) action paths."""
    S, A = model.n_states, model.n_actions
    T = model.env.transitions.numpy()
    policy = torch.as_tensor(policy)
    w = np.eye(A)[policy.numpy()] if policy.dim() == 1 else policy.numpy()
    init = model.initial.numpy()
    with np.errstate(divide="ignore"):
        log_w, log_T, log_init = np.log(w), np.log(T), np.log(init)
    Tmax = int(demos.lengths.max())
    out = dict(log_likelihood=[], state_marginals=np.zeros((len(demos), Tmax, S)),
               action_marginals=np.zeros((len(demos), max(Tmax - 1, 0), A)),
               transition_counts=np.zeros((S, S)), state_action_counts=np.zeros((S, A)),
               initial_counts=np.zeros(S), map_states=[], map_actions=[], map_unique=[])
    for b, y in enumerate(demos.observations):
        L = len(y)
        lo = own_log_obs(model.observation, y.numpy())
        sp = np.array(list(itertools.product(range(S), repeat=L)), dtype=np.int64)
        ap = np.array(list(itertools.product(range(A), repeat=L - 1)), dtype=np.int64)
        sp, ap = sp.reshape(S**L, L), ap.reshape(A ** (L - 1), L - 1)
        with np.errstate(invalid="ignore"):
            lw_s = log_init[sp[:, 0]] + lo[np.arange(L), sp].sum(-1)  # (Ns,)
            lw = np.repeat(lw_s[:, None], len(ap), 1)  # (Ns, Na)
            for t in range(L - 1):
                s, a, s2 = sp[:, t, None], ap[None, :, t], sp[:, t + 1, None]
                lw = lw + log_w[s, a] + log_T[a, s, s2]
        top = lw.max()
        assert np.isfinite(top)
        p = np.exp(lw - top)
        z = p.sum()
        out["log_likelihood"].append(top + math.log(z))
        p /= z
        ps = p.sum(1)
        for t in range(L):
            out["state_marginals"][b, t] = np.bincount(sp[:, t], ps, S)
        out["initial_counts"] += out["state_marginals"][b, 0]
        for t in range(L - 1):
            out["action_marginals"][b, t] = np.bincount(ap[:, t], p.sum(0), A)
            pair = np.zeros((S, S))
            np.add.at(pair, (sp[:, t], sp[:, t + 1]), ps)
            out["transition_counts"] += pair
            sa = np.zeros((S, A))
            np.add.at(sa, (np.repeat(sp[:, t], len(ap)), np.tile(ap[:, t], len(sp))),
                      p.reshape(-1))
            out["state_action_counts"] += sa
        flat = lw.reshape(-1)
        best = int(flat.argmax())
        second = np.partition(flat, -2)[-2] if flat.size > 1 else -np.inf
        out["map_unique"].append(bool(second < flat[best] - 1e-7))
        i, j = divmod(best, len(ap))
        out["map_states"].append(sp[i])
        out["map_actions"].append(ap[j])
    out["log_likelihood"] = np.array(out["log_likelihood"])
    return out


TINY = {0.0: GridWorld(2, 2, slip=0.0), 0.25: GridWorld(2, 2, slip=0.25)}
TINY_CASES = [(o, p, s) for o in OBS_KINDS for p in POLICY_KINDS for s in (0.0, 0.25)]
TINY_IDS = [f"{o}-{p[:3]}-slip{s}" for o, p, s in TINY_CASES]


def tiny_case(obs_kind, policy_kind, slip):
    env = TINY[slip]
    model = PolicyRecognition(env, observation(obs_kind, env, seed=4), initial_for(4, seed=4))
    policy = policy_for(policy_kind, 4, 4, seed=4)
    demos = mixed_demos(model, policy, [4, 1, 3, 2], seed=8)
    return model, policy, demos


@pytest.mark.parametrize("obs_kind, policy_kind, slip", TINY_CASES, ids=TINY_IDS)
def test_factorisation_by_direct_enumeration(obs_kind, policy_kind, slip):
    model, policy, demos = tiny_case(obs_kind, policy_kind, slip)
    bf = joint_enumeration(model, demos, policy)
    # fast engine
    close(model.log_likelihood(demos, policy), bf["log_likelihood"])
    post = model.posterior(demos, policy)
    close(post.state_marginals, bf["state_marginals"])
    close(post.transition_counts, bf["transition_counts"])
    close(post.initial_counts, bf["initial_counts"])
    close(expected_state_action_counts(model, policy, post.transition_counts),
          bf["state_action_counts"])
    # TraceEnum engine, including the action sites
    close(pgm.enum.log_likelihood(model.pyro_model, demos, policy), bf["log_likelihood"].sum())
    marg = pgm.enum.marginals(model.pyro_model, demos, policy)
    close(PolicyRecognition.stack_states(marg, demos), bf["state_marginals"])
    actions = pgm.enum.stack_sites(marg, "a")  # (B, Tmax - 1, A)
    for b, n in enumerate(demos.lengths.tolist()):
        close(actions[b, :n - 1], bf["action_marginals"][b, :n - 1])
    # the jointly most probable (states, actions) from infer_discrete
    best = pgm.enum.map_states(model.pyro_model, demos, policy)
    states = PolicyRecognition.stack_states(best, demos)
    acts = pgm.enum.stack_sites(best, "a") if "a_0" in best else None
    compared = 0
    for b, n in enumerate(demos.lengths.tolist()):
        if not bf["map_unique"][b]:
            continue
        compared += 1
        assert states[b, :n].tolist() == bf["map_states"][b].tolist()
        if n > 1:
            assert acts[b, :n - 1].tolist() == bf["map_actions"][b].tolist()
    assert compared >= 2


# ------------------------------------------------------------------------------- engines agree


@pytest.mark.parametrize("obs_kind, policy_kind, slip", CASES, ids=CASE_IDS)
def test_engines_agree_on_likelihood_and_marginals(obs_kind, policy_kind, slip):
    model, policy, demos = case(obs_kind, policy_kind, slip)
    chain = model.log_likelihood(demos, policy)
    assert chain.shape == (len(demos),) and chain.dtype == F64
    enum = pgm.enum.log_likelihood(model.pyro_model, demos, policy)
    assert enum.dtype == F64 and enum.dim() == 0
    close(enum, chain.sum())
    post = model.posterior(demos, policy)
    close(post.log_likelihood, chain)
    marg = pgm.enum.marginals(model.pyro_model, demos, policy)
    stacked = PolicyRecognition.stack_states(marg, demos)
    assert stacked.shape == post.state_marginals.shape == (len(demos), 5, model.n_states)
    close(stacked, post.state_marginals)
    # padding rows are zero, valid rows are distributions
    valid = torch.arange(5) < demos.lengths[:, None]
    close(stacked.sum(-1), valid.double())


@pytest.mark.parametrize("obs_kind, policy_kind, slip", CASES, ids=CASE_IDS)
def test_tilt_gradients_are_expected_counts(obs_kind, policy_kind, slip):
    model, policy, demos = case(obs_kind, policy_kind, slip)
    S, A = model.n_states, model.n_actions
    init_tilt = torch.zeros(S, dtype=F64, requires_grad=True)
    trans_tilt = torch.zeros(S, S, dtype=F64, requires_grad=True)
    action_tilt = torch.zeros(S, A, dtype=F64, requires_grad=True)
    ll = pgm.enum.log_likelihood(model.pyro_model, demos, policy, initial_tilt=init_tilt,
                                 transition_tilt=trans_tilt, action_tilt=action_tilt)
    g_init, g_trans, g_action = torch.autograd.grad(ll, (init_tilt, trans_tilt, action_tilt))
    post = model.posterior(demos, policy)
    close(ll.detach(), post.log_likelihood.sum())
    close(g_init, post.initial_counts)
    close(g_trans, post.transition_counts)
    counts = expected_state_action_counts(model, policy, post.transition_counts)
    close(g_action, counts)
    assert not torch.isnan(g_action).any()
    # every transition step is counted once (trajectories of lengths 5, 3, 1, 4, 3)
    n_steps = float((demos.lengths - 1).sum())
    close(g_trans.sum(), n_steps)
    close(counts.sum(), n_steps)
    close(g_init.sum(), float(len(demos)))
    # counts never use impossible transitions or actions
    P = model.transition_matrix(policy)
    assert (post.transition_counts[P == 0] == 0).all()
    assert (counts[model.action_probabilities(policy) == 0] == 0).all()


@pytest.mark.parametrize("obs_kind", OBS_KINDS)
@pytest.mark.parametrize("slip", [0.0, 0.2])
def test_map_states_matches_viterbi(obs_kind, slip):
    model, policy, demos = case(obs_kind, "deterministic", slip)
    potentials = model.potentials(demos, policy)
    paths, log_joint = pgm.viterbi(*potentials)
    oracle = brute_force_chain(*potentials)
    best = pgm.enum.map_states(model.pyro_model, demos, policy)
    states = PolicyRecognition.stack_states(best, demos)
    assert states.dtype == torch.long and states.shape == paths.shape
    compared = 0
    for b, n in enumerate(demos.lengths.tolist()):
        assert (states[b, n:] == -1).all()
        path = states[b, :n]
        # whatever the ties, the enum MAP path attains the Viterbi log joint
        lw = float(potentials.log_init[path[0]] + potentials.log_obs[b, 0, path[0]])
        for t in range(1, n):
            lw += float(potentials.log_trans[path[t - 1], path[t]]
                        + potentials.log_obs[b, t, path[t]])
        assert lw == pytest.approx(float(log_joint[b]), rel=RTOL, abs=1e-12)
        if oracle.viterbi_unique[b]:
            compared += 1
            assert path.tolist() == paths[b, :n].tolist()
        # actions of the MAP follow the deterministic policy
        for t in range(n - 1):
            assert int(best[f"a_{t}"][b]) == int(policy[path[t]])
    assert compared >= 2


@pytest.mark.parametrize("obs_kind, policy_kind, slip", CASES, ids=CASE_IDS)
def test_sample_states_is_reproducible_and_valid(obs_kind, policy_kind, slip):
    model, policy, demos = case(obs_kind, policy_kind, slip)
    rng_before = torch.get_rng_state()
    first = pgm.enum.sample_states(model.pyro_model, demos, policy, seed=5)
    assert torch.equal(torch.get_rng_state(), rng_before)
    again = pgm.enum.sample_states(model.pyro_model, demos, policy, seed=5)
    assert list(first) == list(again)
    assert all(torch.equal(first[k], again[k]) for k in first)
    states = PolicyRecognition.stack_states(first, demos)
    w = model.action_probabilities(policy)
    T = model.env.transitions
    y = demos.padded()
    for b, n in enumerate(demos.lengths.tolist()):
        s = states[b]
        assert (s[n:] == -1).all() and ((s[:n] >= 0) & (s[:n] < model.n_states)).all()
        assert model.initial[s[0]] > 0
        for t in range(n - 1):
            a = int(first[f"a_{t}"][b])
            assert w[s[t], a] > 0, (b, t)
            assert T[a, s[t], s[t + 1]] > 0, (b, t)
        if obs_kind == "exact":
            seen = y[b, :n] >= 0
            assert torch.equal(s[:n][seen], y[b, :n][seen])
        # the sample has positive posterior probability
        assert float(model.observation.log_likelihood(y[b:b + 1])[0, torch.arange(n), s[:n]]
                     .sum()) > -math.inf


def test_sample_states_follows_the_posterior():
    """One call on 400 copies of one trajectory: empirical marginals match the posterior."""
    env = SMALL_ENV[0.2]
    model = PolicyRecognition(env, NeighborNoise(env, 0.6))
    policy = policy_for("stochastic", env.n_states, env.n_actions, seed=1)
    y = model.simulate(policy, 1, 4, seed=6).observations[0]
    y[1] = -1
    demos = Demonstrations([y] * 400)
    draw = pgm.enum.sample_states(model.pyro_model, demos, policy, seed=0)
    states = PolicyRecognition.stack_states(draw, demos)
    freq = torch.nn.functional.one_hot(states, env.n_states).double().mean(0)
    post = model.posterior(Demonstrations([y]), policy).state_marginals[0]
    tol = 5 * torch.sqrt(post * (1 - post) / 400) + 1e-12
    assert ((freq - post).abs() <= tol).all(), (freq - post).abs().max()
    other = pgm.enum.sample_states(model.pyro_model, demos, policy, seed=1)
    assert not torch.equal(PolicyRecognition.stack_states(other, demos), states)


@pytest.mark.parametrize("obs_kind", OBS_KINDS)
@pytest.mark.parametrize("policy_kind", POLICY_KINDS)
def test_engines_agree_on_a_single_trajectory(obs_kind, policy_kind):
    """B = 1 (the Pyro program has no plate then): every summary as for a batch."""
    model, policy, demos = case(obs_kind, policy_kind, 0.2)
    one = demos[[0]]  # length 5 with a missing observation in the middle
    assert len(one) == 1 and int(one.lengths[0]) == 5
    S, A = model.n_states, model.n_actions
    post = model.posterior(one, policy)
    tilts = (torch.zeros(S, dtype=F64, requires_grad=True),
             torch.zeros(S, S, dtype=F64, requires_grad=True),
             torch.zeros(S, A, dtype=F64, requires_grad=True))
    ll = pgm.enum.log_likelihood(model.pyro_model, one, policy, initial_tilt=tilts[0],
                                 transition_tilt=tilts[1], action_tilt=tilts[2])
    close(ll.detach(), post.log_likelihood.sum())
    g_init, g_trans, g_action = torch.autograd.grad(ll, tilts)
    close(g_init, post.initial_counts)
    close(g_trans, post.transition_counts)
    close(g_action, expected_state_action_counts(model, policy, post.transition_counts))
    marg = PolicyRecognition.stack_states(pgm.enum.marginals(model.pyro_model, one, policy), one)
    close(marg, post.state_marginals)
    best = PolicyRecognition.stack_states(pgm.enum.map_states(model.pyro_model, one, policy), one)
    assert best.shape == (1, 5)
    if policy_kind == "deterministic":
        paths, _ = pgm.viterbi(*model.potentials(one, policy))
        if brute_force_chain(*model.potentials(one, policy)).viterbi_unique[0]:
            assert torch.equal(best, paths)
    draw = pgm.enum.sample_states(model.pyro_model, one, policy, seed=2)
    again = pgm.enum.sample_states(model.pyro_model, one, policy, seed=2)
    sampled = PolicyRecognition.stack_states(draw, one)
    assert torch.equal(sampled, PolicyRecognition.stack_states(again, one))
    P = model.transition_matrix(policy)
    assert (P[sampled[0, :-1], sampled[0, 1:]] > 0).all()


def test_single_step_trajectories_only():
    env = SMALL_ENV[0.2]
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    demos = Demonstrations([[0], [-1], [3]])
    policy = torch.zeros(env.n_states, dtype=torch.long)
    close(pgm.enum.log_likelihood(model.pyro_model, demos, policy),
          model.log_likelihood(demos, policy).sum())
    close(PolicyRecognition.stack_states(pgm.enum.marginals(model.pyro_model, demos, policy),
                                         demos),
          model.posterior(demos, policy).state_marginals)


def test_engines_agree_when_the_data_are_improbable():
    """Regression: dist.Categorical(probs) in the Pyro program clamped exact zeros to eps, so
    impossible events had probability 2.2e-16 on the enum path (relative error ~1e-5 here)."""
    T = torch.tensor([[[1 - 1e-12, 1e-12], [0.5, 0.5]]], dtype=F64)
    env = Environment(T)
    model = PolicyRecognition(env, ExactObservation(env))
    demos = Demonstrations([[0, 1]])
    policy = torch.tensor([0, 0])
    exact = math.log(0.5 * 1e-12)
    close(model.log_likelihood(demos, policy).sum(), exact)
    close(pgm.enum.log_likelihood(model.pyro_model, demos, policy), exact)


def test_enum_path_refuses_impossible_data():
    """Regression: with the eps clamping, data impossible under the policy had a finite enum
    log-likelihood (about -35.6) where the chain engine raises."""
    env = GridWorld(1, 2)
    model = PolicyRecognition(env, ExactObservation(env))
    policy = torch.tensor([2, 2])  # always "left": 0 -> 1 cannot happen
    demos = Demonstrations([[0, 1]])
    with pytest.raises(ModelError, match="impossible"):
        model.log_likelihood(demos, policy)
    # the enum path gives the exact value, log 0 (the E-step on it turns -inf into the chain
    # engine's ImpossibleData)
    assert float(pgm.enum.log_likelihood(model.pyro_model, demos, policy)) == -math.inf
    with pytest.raises(ModelError, match="impossible"):
        model.statistics(demos, policy, engine="enum")


def test_impossible_data_raise_on_the_fast_engine():
    env = GridWorld(1, 3)
    model = PolicyRecognition(env, ExactObservation(env))
    policy = torch.tensor([3, 3, 3])  # always "right"
    demos = Demonstrations([[0, 1, 2], [2, 1]])
    with pytest.raises(ModelError, match=r"trajectory 1\b.*time step 1\b"):
        model.log_likelihood(demos, policy)


# ------------------------------------------------------------------------------- model basics


def test_transition_matrix_and_action_probabilities():
    env = SMALL_ENV[0.2]
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    det = policy_for("deterministic", env.n_states, env.n_actions)
    sto = policy_for("stochastic", env.n_states, env.n_actions)
    onehot = torch.eye(env.n_actions, dtype=F64)[det]
    assert torch.equal(model.action_probabilities(det), onehot)
    assert torch.equal(model.action_probabilities(sto), sto)
    for w in (onehot, sto):
        P = model.transition_matrix(w)
        expected = sum(w[:, a, None] * env.transitions[a] for a in range(env.n_actions))
        close(P, expected, rtol=1e-14, atol=1e-15)
        close(P.sum(-1), torch.ones(env.n_states, dtype=F64), rtol=0, atol=1e-12)
    close(model.transition_matrix(det), model.transition_matrix(onehot), rtol=0, atol=0)


def test_potentials_shapes():
    model, policy, demos = case("gaussian", "stochastic", 0.2)
    pot = model.potentials(demos, policy)
    S = model.n_states
    assert pot.log_init.shape == (S,) and pot.log_trans.shape == (S, S)
    assert pot.log_obs.shape == (len(demos), 5, S)
    assert torch.equal(pot.lengths, demos.lengths)
    close(pot.log_init.exp(), model.initial, rtol=1e-15, atol=0)


@pytest.mark.parametrize("initial, pattern", [
    ([0.5, 0.5], "initial"),
    ([0.5, 0.5, 0.0, 0.0, 0.1], "initial"),
    ([1.5, -0.5, 0.0, 0.0, 0.0], "initial"),
    ([math.nan, 1.0, 0.0, 0.0, 0.0], "initial"),
])
def test_bad_initial(initial, pattern):
    env = SMALL_ENV[0.0]
    with pytest.raises(ModelError, match=pattern):
        PolicyRecognition(env, NeighborNoise(env, 0.8), initial)


@pytest.mark.parametrize("policy", [torch.tensor([0, 1, 2]), torch.tensor([0, 1, 2, 3, 4]),
                                    torch.full((5, 4), 0.3, dtype=F64), torch.zeros(5, 3)])
def test_bad_policy(policy):
    env = SMALL_ENV[0.0]
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    with pytest.raises(ModelError):
        model.log_likelihood(Demonstrations([[0, 1]]), policy)


def test_with_initial():
    env = SMALL_ENV[0.2]
    model = PolicyRecognition(env, NeighborNoise(env, 0.8))
    other = model.with_initial(initial_for(env.n_states))
    assert other.observation is model.observation and other.env is model.env
    assert torch.equal(other.initial, initial_for(env.n_states))
    assert torch.equal(model.initial, torch.full((env.n_states,), 0.2, dtype=F64))


# ------------------------------------------------------------------------------- simulate


def test_simulate_reproducible_and_seed_dependent():
    model, policy, _ = case("neighbor", "stochastic", 0.2)
    a = model.simulate(policy, 6, 8, seed=11)
    b = model.simulate(policy, 6, 8, seed=11)
    c = model.simulate(policy, 6, 8, seed=12)
    for x, y in zip(a.observations + a.states + a.actions, b.observations + b.states + b.actions,
                    strict=True):
        assert torch.equal(x, y)
    assert any(not torch.equal(x, y) for x, y in zip(a.states, c.states, strict=True))
    assert a.lengths.tolist() == [8] * 6
    assert a.meta["seed"] == 11
    json.dumps(a.meta)  # JSON-able


@pytest.mark.parametrize("obs_kind", OBS_KINDS)
def test_simulate_follows_possible_transitions(obs_kind):
    model, policy, _ = case(obs_kind, "deterministic", 0.0)
    demos = model.simulate(policy, 20, 10, seed=1)
    T = model.env.transitions
    for s, a, y in zip(demos.states, demos.actions, demos.observations, strict=True):
        assert model.initial[s[0]] > 0
        assert torch.equal(a, policy[s])  # actions follow the deterministic policy
        assert (T[a[:-1], s[:-1], s[1:]] > 0).all()
        if obs_kind == "exact":
            assert torch.equal(y, s)
        elif obs_kind == "gaussian":
            assert y.shape == (10, 2) and y.dtype == F64
        else:
            assert (model.observation.probs[s, y] > 0).all()
    # slip = 0 and a deterministic policy: the path is a function of the first state
    P = model.transition_matrix(policy)
    for s in demos.states:
        assert (P[s[:-1], s[1:]] == 1).all()


def test_simulate_action_frequencies_match_a_stochastic_policy():
    model, policy, _ = case("neighbor", "stochastic", 0.2)
    demos = model.simulate(policy, 200, 60, seed=2)
    S, A = model.n_states, model.n_actions
    counts = torch.zeros(S, A, dtype=F64)
    for s, a in zip(demos.states, demos.actions, strict=True):
        counts.index_put_((s, a), torch.ones(len(s), dtype=F64), accumulate=True)
    n = counts.sum(-1, keepdim=True)
    assert (n > 20).all()
    freq = counts / n
    tol = 5 * torch.sqrt(policy * (1 - policy) / n) + 1e-12
    assert ((freq - policy).abs() <= tol).all(), (freq - policy).abs().max()
    assert (counts[policy == 0] == 0).all()


def test_simulate_respects_the_initial_distribution():
    model, policy, _ = case("tabular", "deterministic", 0.2)
    n = 6000
    demos = model.simulate(policy, n, 1, seed=3)
    first = torch.stack([s[0] for s in demos.states])
    freq = torch.bincount(first, minlength=model.n_states).double() / n
    p = model.initial
    assert ((freq - p).abs() <= 5 * torch.sqrt(p * (1 - p) / n) + 1e-12).all()
    assert freq[p == 0].sum() == 0


@pytest.mark.parametrize("obs_kind", OBS_KINDS)
def test_simulated_meta_rebuilds_the_model(obs_kind):
    model, policy, _ = case(obs_kind, "stochastic", 0.2)
    demos = model.simulate(policy, 4, 6, seed=4)
    description = json.loads(json.dumps(demos.meta["model"]))
    assert description == model.describe()
    rebuilt = model_from_description(description)
    assert torch.equal(rebuilt.initial, model.initial)
    assert torch.equal(rebuilt.env.transitions, model.env.transitions)
    assert torch.equal(rebuilt.log_likelihood(demos, policy), model.log_likelihood(demos, policy))


@pytest.mark.parametrize("args", [(0, 3), (2, 0), (-1, 3), (2, 2.5), ("2", 3)])
def test_simulate_bad_arguments(args):
    model, policy, _ = case("neighbor", "deterministic", 0.0)
    with pytest.raises(ModelError):
        model.simulate(policy, *args, seed=0)


def test_incomplete_description():
    model, _, _ = case("neighbor", "deterministic", 0.0)
    description = model.describe()
    del description["observation"]
    with pytest.raises(ModelError, match="observation"):
        model_from_description(description)


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_trajectories=10**9, length=10**9), "more than"),
    (dict(length=10**20), "length|more than"), (dict(length=1e3), "length"),
    (dict(length=True), "length"), (dict(n_trajectories=0), "n_trajectories"),
    (dict(seed=2**64), "seed"), (dict(seed=1.5), "seed"), (dict(seed="abc"), "seed"),
    (dict(seed=-1), "seed"),
])
def test_simulate_checks_sizes_and_seeds_before_allocating(kwargs, match):
    """Issue 10 item 8: 1e9 trajectories tried 200 GB, a length of 1e20 was a TypeError
    traceback, seeds 2**64 / 1.5 / 'abc' raised raw errors, True was accepted as a length."""
    env = GridWorld(2, 2)
    model = PolicyRecognition(env, ExactObservation(env))
    args = dict(n_trajectories=2, length=3) | kwargs
    with pytest.raises(ModelError, match=match):
        model.simulate(torch.zeros(4, dtype=torch.long), args.pop("n_trajectories"),
                       args.pop("length"), **args)


def test_simulate_accepts_numpy_integers_and_records_the_seed_it_drew():
    env = GridWorld(2, 2)
    model = PolicyRecognition(env, ExactObservation(env))
    policy = torch.zeros(4, dtype=torch.long)
    demos = model.simulate(policy, np.int64(2), np.int32(3))
    again = model.simulate(policy, 2, 3, seed=demos.meta["seed"])
    assert all(torch.equal(a, b) for a, b in zip(demos.states, again.states, strict=True))

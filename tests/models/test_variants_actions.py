"""Evidence on actions (models.ActionEvidence, HeadingSensor, TabularActionObservation) and
learned dynamics (models.LearnedDynamics, SlipDynamics).

ActionEvidence is a chain on (state, action); an oracle enumerates every joint path of states
and actions (the last action included: an action sensor sees it) straight from the
factorisation, and the fast engine and TraceEnum on the Pyro program must match it to 1e-9,
with known actions at some steps, missing observations, padding and structural zeros.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

import inference
import pgm
from models import (
    ActionEvidence,
    Demonstrations,
    Environment,
    GridWorld,
    HeadingSensor,
    LearnedDynamics,
    NeighborNoise,
    PolicyRecognition,
    SlipDynamics,
    TabularActionObservation,
    TabularObservation,
    model_from_description,
)
from models.variants import from_spec
from pgm import ImpossibleData, ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

RTOL = 1e-9
F64 = torch.float64
# 3 states, 2 actions with structural zeros; state 2 never starts
T = torch.tensor([[[0.6, 0.4, 0.0], [0.0, 0.5, 0.5], [0.3, 0.0, 0.7]],
                  [[0.1, 0.0, 0.9], [0.8, 0.2, 0.0], [0.0, 0.4, 0.6]]], dtype=F64)
ENV = Environment(T)
INITIAL = torch.tensor([0.5, 0.5, 0.0], dtype=F64)
# p(y | s, a): symbol 2 never follows action 0 in state 0
SENSOR = TabularActionObservation([[[0.7, 0.3, 0.0], [0.2, 0.3, 0.5]],
                                   [[0.1, 0.6, 0.3], [0.4, 0.4, 0.2]],
                                   [[0.3, 0.3, 0.4], [0.6, 0.2, 0.2]]])
DETERMINISTIC = torch.tensor([0, 1, 1])
STOCHASTIC = torch.tensor([[0.3, 0.7], [1.0, 0.0], [0.4, 0.6]], dtype=F64)


def demos_for(model, policy, seed=0) -> Demonstrations:
    """Lengths 4, 1, 3, 4; a missing observation; actions known at a few steps."""
    sim = model.simulate(policy, 4, 4, seed=seed)
    ys = [y.clone() for y in sim.observations]
    acts = [a.clone() for a in sim.actions]
    ys[0][2] = -1
    ys[1], acts[1] = ys[1][:1], acts[1][:1]
    ys[2], acts[2] = ys[2][:3], acts[2][:3]
    for a, known in zip(acts, ([1, 3], [0], [2], [0]), strict=True):  # known steps
        mask = torch.ones(len(a), dtype=torch.bool)
        mask[[k for k in known if k < len(a)]] = False
        a[mask] = -1
    return Demonstrations(ys, actions=acts)


def oracle(model, demos, policy):
    """log p(y_b) and summed statistics by enumerating every state and action path."""
    pi = model.action_table(policy).numpy()
    t, p1 = T.numpy(), INITIAL.numpy()
    ev_all = model.chain_evidence(demos).reshape(len(demos), -1, 3, 2).exp().numpy()
    out = {"ll": [], "moves": np.zeros((3, 3)), "initial": np.zeros(3),
           "actions": np.zeros((3, 2)), "gamma": []}
    informative = model.action_informative(demos).numpy()
    for b, L in enumerate(demos.lengths.tolist()):
        ev = ev_all[b]
        paths = []
        for s in itertools.product(range(3), repeat=L):
            for a in itertools.product(range(2), repeat=L):
                w = p1[s[0]] * np.prod([pi[s[i], a[i]] * ev[i, s[i], a[i]] for i in range(L)])
                w *= np.prod([t[a[i], s[i], s[i + 1]] for i in range(L - 1)])
                if w > 0:
                    paths.append((w, s, a))
        z = sum(w for w, *_ in paths)
        out["ll"].append(math.log(z))
        gamma = np.zeros((L, 3))
        for w, s, a in paths:
            p = w / z
            out["initial"][s[0]] += p
            for i in range(L):
                gamma[i, s[i]] += p
                if i < L - 1 or informative[b, i]:
                    out["actions"][s[i], a[i]] += p
                if i < L - 1:
                    out["moves"][s[i], s[i + 1]] += p
        out["gamma"].append(gamma)
    return out


def exact_q(model, demos, exact):
    """Q[s, a] = sum_j N[s, j] log T[a, s, j] + sum_{b,t} gamma(s) (log e(s, a) - max)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        moves = exact["moves"][None]
        q = np.where(moves > 0, moves * np.log(T.numpy()), 0.0).sum(-1).T
        log_e = model.chain_evidence(demos).reshape(len(demos), -1, 3, 2).numpy()
        for b, gamma in enumerate(exact["gamma"]):
            e = log_e[b, :len(gamma)]
            top = e.max(-1, keepdims=True)
            centred = e - np.where(np.isfinite(top), top, 0.0)
            q += np.where(gamma[..., None] > 0, gamma[..., None] * centred, 0.0).sum(0)
    return q


def close(actual, expected, msg=""):
    np.testing.assert_allclose(np.asarray(actual), np.asarray(expected), rtol=RTOL,
                               atol=1e-12, err_msg=msg)


SENSORS = {"tabular": lambda: SENSOR,
           "heading": lambda: HeadingSensor(ENV, TabularObservation(
               [[0.8, 0.2, 0.0], [0.1, 0.6, 0.3], [0.2, 0.2, 0.6]]), 0.8)}


@pytest.mark.parametrize("sensor", SENSORS)
@pytest.mark.parametrize("policy", [DETERMINISTIC, STOCHASTIC], ids=["det", "stoch"])
def test_fast_engine_pyro_program_and_path_enumeration_agree(sensor, policy):
    model = ActionEvidence(ENV, SENSORS[sensor](), INITIAL)
    demos = demos_for(model, policy)
    exact = oracle(model, demos, policy)
    close(model.log_likelihood(demos, policy), exact["ll"])
    close(float(pgm.enum.log_likelihood(model.pyro_model, demos, policy, max_plate_nesting=1)),
          sum(exact["ll"]))
    q = exact_q(model, demos, exact)
    for engine in ("chain", "enum"):
        stats = model.statistics(demos, policy, engine=engine)
        close(stats.log_likelihood, sum(exact["ll"]), engine)
        close(stats.action_counts, exact["actions"], engine)
        close(stats.initial_counts, exact["initial"], engine)
        index, _ = ENV.successor_table()
        moves = np.take_along_axis(exact["moves"], index.numpy(), 1)
        close(stats.transition_counts.numpy() * (moves > 0), moves, engine)
        assert (np.isfinite(stats.q.numpy()) == np.isfinite(q)).all(), engine
        close(stats.q.numpy()[np.isfinite(q)], q[np.isfinite(q)], engine)
    assert model.check_consistency(demos, policy, n_trajectories=4) <= RTOL


def test_known_actions_restrict_the_paths():
    """With every action known the likelihood is that of the states given the actions."""
    model = ActionEvidence(ENV, SENSOR, INITIAL)
    demos = Demonstrations([[0, 1, 1]], actions=[[1, 0, 0]])
    ll = float(model.log_likelihood(demos, STOCHASTIC)[0])
    e, pi = SENSOR.probs, STOCHASTIC
    total = 0.0
    for s in itertools.product(range(3), repeat=3):
        w = INITIAL[s[0]] * pi[s[0], 1] * e[s[0], 1, 0] * T[1, s[0], s[1]]
        w = w * pi[s[1], 0] * e[s[1], 0, 1] * T[0, s[1], s[2]] * pi[s[2], 0] * e[s[2], 0, 1]
        total += float(w)
    assert ll == pytest.approx(math.log(total), rel=RTOL)
    ignored = ActionEvidence(ENV, SENSOR, INITIAL, use_actions=False)
    assert float(ignored.log_likelihood(demos, STOCHASTIC)[0]) > ll


def test_a_state_sensor_without_known_actions_is_the_figure_3_1_model():
    env = GridWorld(2, 3, walls=[(1, 1)], slip=0.2)
    obs = NeighborNoise(env, 0.7)
    plain = PolicyRecognition(env, obs)
    model = ActionEvidence(env, obs)
    policy = torch.tensor([3, 1, 2, 0, 3])
    demos = Demonstrations(plain.simulate(policy, 5, 6, seed=2).observations)
    close(model.log_likelihood(demos, policy), plain.log_likelihood(demos, policy))
    for p in (policy, torch.full((5, 4), 0.25, dtype=F64)):
        a, b = plain.statistics(demos, p), model.statistics(demos, p)
        close(a.action_counts, b.action_counts)
        torch.testing.assert_close(a.q, b.q, rtol=RTOL, atol=1e-12)


def test_row_sparse_transitions_match_the_dense_chain():
    env = GridWorld(16, 16, slip=0.1)
    model = ActionEvidence(env, HeadingSensor(env, NeighborNoise(env, 0.8), 0.9))
    policy = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(0))
    demos = model.simulate(policy, 2, 12, seed=1)
    table = model.action_table(policy)
    trans = model.chain_transitions(table)
    assert isinstance(trans, pgm.RowSparse)
    dense = trans.to_dense(float("-inf"))
    close(dense.exp(), model.chain_transitions_many(table[None])[0].exp())
    post = pgm.forward_backward(model.chain_initial(table), dense, model.chain_evidence(demos),
                                demos.lengths)
    T_ = post.state_marginals.shape[1]
    steps = torch.arange(T_) < (demos.lengths - 1)[:, None]
    used = steps | (model.action_informative(demos) & (torch.arange(T_) < demos.lengths[:, None]))
    gamma = post.state_marginals.reshape(2, T_, env.n_states, 4)
    stats = model.statistics(demos, policy)
    close(stats.log_likelihood, float(post.log_likelihood.sum()))
    close(stats.action_counts, (gamma * used[..., None, None]).sum((0, 1)))


def test_heading_sensor_symbols_and_samples():
    sensor = SENSORS["heading"]()
    pos, head = torch.tensor([2, -1, 0]), torch.tensor([1, 0, -1])
    y = sensor.symbols(pos, head)
    assert y.tolist() == [5, -1, -1]
    assert [t.tolist() for t in sensor.split(y)] == [[2, -1, -1], [1, -1, -1]]
    draws = sensor.sample(torch.zeros(4000, dtype=torch.long), torch.ones(4000, dtype=torch.long),
                          torch.Generator().manual_seed(0))
    _, heading = sensor.split(draws)
    assert abs(float((heading == 1).double().mean()) - 0.8) < 0.03


def test_action_evidence_round_trips_and_rejects_bad_actions():
    model = ActionEvidence(ENV, SENSORS["heading"](), INITIAL)
    again = model_from_description(model.describe())
    assert again.describe() == model.describe()
    assert type(from_spec("action_evidence", ENV, SENSOR)) is ActionEvidence
    with pytest.raises(ModelError, match="trajectory 0, time step 1: known action 5"):
        model.log_likelihood(Demonstrations([[0, 1]], actions=[[0, 5]]), DETERMINISTIC)
    with pytest.raises(ImpossibleData, match="trajectory 1"):  # action 1 is never taken
        ActionEvidence(ENV, SENSOR, INITIAL).log_likelihood(
            Demonstrations([[0], [0]], actions=[[0], [1]]), torch.tensor([0, 0, 0]))


# ----------------------------------------------------------------------------- dynamics
@pytest.mark.parametrize("stay", [False, True])
@pytest.mark.parametrize("slip", [0.0, 0.3, 0.75])
def test_slip_dynamics_is_the_grid_world_at_that_slip(slip, stay):
    grid = GridWorld(3, 3, walls=[(1, 1)], stay=stay)
    dyn = SlipDynamics(grid)
    theta = torch.tensor([slip], dtype=F64, requires_grad=True)
    t = dyn.transitions(theta)
    close(t.detach(), GridWorld(3, 3, walls=[(1, 1)], slip=slip, stay=stay).transitions)
    (grad,) = torch.autograd.grad(t[0, 0, 0], theta)  # differentiable in the slip
    assert torch.isfinite(grad)


def test_learned_dynamics_is_the_figure_3_1_model_at_theta():
    grid = GridWorld(2, 3, slip=0.2)
    obs = NeighborNoise(grid, 0.8)
    model = LearnedDynamics(SlipDynamics(grid), obs, theta=[0.2])
    plain = PolicyRecognition(grid, obs)
    policy = torch.tensor([3, 3, 1, 3, 3, 0])
    demos = plain.simulate(policy, 4, 6, seed=0)
    close(model.log_likelihood(demos, policy), plain.log_likelihood(demos, policy))
    assert model.check_consistency(demos) <= RTOL
    fixed = LearnedDynamics(SlipDynamics(grid), obs, theta=[0.2], learn=False)
    a, b = fixed.statistics(demos, policy), plain.statistics(demos, policy)
    close(a.q, b.q)


def test_em_learns_the_slip_at_a_stationary_point_of_the_likelihood():
    """At EM's fixed point the likelihood's derivative in theta vanishes (Fisher's identity):
    an independent check of the theta M-step; the slip is close to the generating one."""
    grid = GridWorld(3, 3, slip=0.25)
    obs = NeighborNoise(grid, 0.9)
    policy = torch.tensor([3, 3, 1, 3, 3, 1, 0, 3, 0])
    demos = PolicyRecognition(grid, obs).simulate(policy, 40, 15, seed=3)
    fit = inference.em(LearnedDynamics(SlipDynamics(grid), obs, theta=[0.05]), demos,
                       tol=1e-10, max_iter=300)
    history = fit.history + fit.soft_history
    for h in (fit.history, fit.soft_history):
        assert all(b >= a - 1e-9 * abs(a) for a, b in zip(h, h[1:], strict=False)), history
    assert torch.equal(fit.policy, policy)
    slip = float(fit.model.theta[0])
    assert abs(slip - 0.25) < 0.05

    def ll(x):
        env = GridWorld(3, 3, slip=x)
        return float(PolicyRecognition(env, NeighborNoise(env, 0.9)).log_likelihood(
            demos, fit.policy).sum())

    h = 1e-5
    slope = (ll(slip + h) - ll(slip - h)) / (2 * h)
    curvature = (ll(slip + h) - 2 * ll(slip) + ll(slip - h)) / h**2
    assert abs(slope) < 1e-3 * abs(curvature)  # the optimum is within 1e-3 of the fit
    assert fit.log_likelihood == pytest.approx(ll(slip), rel=1e-12)


def test_learned_dynamics_round_trip_and_guards():
    grid = GridWorld(2, 3)
    model = from_spec("learned_slip:0.2", grid, NeighborNoise(grid, 0.8))
    assert isinstance(model, LearnedDynamics) and float(model.theta[0]) == 0.2
    again = model_from_description(model.describe())
    assert again.describe() == model.describe()
    with pytest.raises(ModelError, match="outside its bounds"):
        LearnedDynamics(SlipDynamics(grid), NeighborNoise(grid, 0.8), theta=[1.5])
    with pytest.raises(ModelError, match="1 parameters"):
        LearnedDynamics(SlipDynamics(grid), NeighborNoise(grid, 0.8), theta=[0.1, 0.2])
    with pytest.raises(ModelError, match="GridWorld"):
        SlipDynamics(ENV)
    with pytest.raises(ModelError, match="number"):
        from_spec("learned_slip:x", grid, NeighborNoise(grid, 0.8))

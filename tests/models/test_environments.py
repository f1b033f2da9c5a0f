"""Tests for models.environments: Environment, GridWorld, from_gymnasium, describe round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from models.environments import (
    Environment,
    GridWorld,
    environment_from_description,
    from_gymnasium,
)
from pgm.errors import ModelError

try:  # gymnasium is optional: only the tests that need it are skipped without it
    import gymnasium as gym
except ImportError:  # pragma: no cover
    gym = None

needs_gym = pytest.mark.skipif(gym is None, reason="gymnasium not installed")

UP, DOWN, LEFT, RIGHT, STAY = range(5)


def _taxi_id() -> str:
    for env_id in ("Taxi-v4", "Taxi-v3"):
        if env_id in gym.registry:
            return env_id
    pytest.skip("no Taxi id registered in this gymnasium")


def _cliff_id() -> str:
    for env_id in ("CliffWalking-v1", "CliffWalking-v0"):
        if env_id in gym.registry:
            return env_id
    pytest.skip("no CliffWalking id registered in this gymnasium")


# ---------------------------------------------------------------------------------------------
# GridWorld
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(slip=0.3),
        dict(stay=True),
        dict(walls=[(1, 1), (0, 2)], slip=0.25, stay=True),
        dict(walls=[(2, 0), (2, 1), (2, 2)], slip=0.5),
    ],
)
def test_gridworld_rows_sum_to_one(kwargs):
    g = GridWorld(4, 5, **kwargs)
    T = g.transitions
    assert T.dtype == torch.float64
    assert T.shape == (5 if kwargs.get("stay") else 4, g.n_states, g.n_states)
    assert torch.all(T >= 0)
    assert torch.allclose(
        T.sum(-1), torch.ones(g.n_actions, g.n_states, dtype=torch.float64), atol=1e-12, rtol=0
    )
    assert g.n_states == 20 - len(kwargs.get("walls", ()))


def test_gridworld_deterministic_moves_3x3():
    g = GridWorld(3, 3)
    assert g.action_names == ["up", "down", "left", "right"]
    T = g.transitions
    top_left, centre = g.state_of(0, 0), g.state_of(1, 1)
    # off the border: stay put
    assert T[UP, top_left, top_left] == 1.0
    assert T[LEFT, top_left, top_left] == 1.0
    # top row, any column: up stays put
    for c in range(3):
        s = g.state_of(0, c)
        assert T[UP, s, s] == 1.0
    assert T[DOWN, top_left, g.state_of(1, 0)] == 1.0
    assert T[RIGHT, top_left, g.state_of(0, 1)] == 1.0
    assert T[UP, centre, g.state_of(0, 1)] == 1.0
    assert T[DOWN, centre, g.state_of(2, 1)] == 1.0
    assert T[LEFT, centre, g.state_of(1, 0)] == 1.0
    assert T[RIGHT, centre, g.state_of(1, 2)] == 1.0
    # deterministic: exactly one successor per (a, s)
    assert torch.all((T > 0).sum(-1) == 1)


def test_gridworld_slip_probabilities_3x3():
    g = GridWorld(3, 3, slip=0.2)
    T = g.transitions
    centre = g.state_of(1, 1)
    # from the centre all four moves land on different cells
    assert T[UP, centre, g.state_of(0, 1)].item() == pytest.approx(0.8)
    for cell in [(2, 1), (1, 0), (1, 2)]:
        assert T[UP, centre, g.state_of(*cell)].item() == pytest.approx(0.2 / 3)
    assert T[UP, centre, centre].item() == 0.0
    # top-left corner: up and left both collapse onto staying put
    tl = g.state_of(0, 0)
    assert T[UP, tl, tl].item() == pytest.approx(0.8 + 0.2 / 3)  # up (intended) + left (slip)
    assert T[UP, tl, g.state_of(1, 0)].item() == pytest.approx(0.2 / 3)
    assert T[UP, tl, g.state_of(0, 1)].item() == pytest.approx(0.2 / 3)
    assert T[RIGHT, tl, g.state_of(0, 1)].item() == pytest.approx(0.8)
    assert T[RIGHT, tl, tl].item() == pytest.approx(2 * 0.2 / 3)  # up and left slip into walls


def test_gridworld_slip_with_stay_spreads_over_four_others():
    g = GridWorld(3, 3, slip=0.4, stay=True)
    assert g.n_actions == 5 and g.action_names[-1] == "stay"
    T = g.transitions
    c = g.state_of(1, 1)
    assert T[STAY, c, c].item() == pytest.approx(0.6)
    assert T[UP, c, c].item() == pytest.approx(0.1)  # slipping into "stay"
    assert T[UP, c, g.state_of(0, 1)].item() == pytest.approx(0.6)
    assert T[STAY, c, g.state_of(2, 1)].item() == pytest.approx(0.1)


def test_gridworld_walls_are_not_states_and_block():
    g = GridWorld(3, 3, walls=[(1, 1)])
    assert g.n_states == 8
    assert g.walls == ((1, 1),)
    with pytest.raises(ModelError, match="wall"):
        g.state_of(1, 1)
    with pytest.raises(ModelError, match="outside"):
        g.state_of(3, 0)
    # row-major numbering skips the wall
    assert g.state_of(1, 2) == 4 and g.state_of(2, 0) == 5
    assert [g.cell_of(s) for s in range(g.n_states)] == [
        (0, 0),
        (0, 1),
        (0, 2),
        (1, 0),
        (1, 2),
        (2, 0),
        (2, 1),
        (2, 2),
    ]
    T = g.transitions
    above = g.state_of(0, 1)
    assert T[DOWN, above, above] == 1.0  # blocked by the wall below
    left = g.state_of(1, 0)
    assert T[RIGHT, left, left] == 1.0
    with pytest.raises(ModelError):
        g.cell_of(8)


def test_gridworld_coords_and_neighbors():
    g = GridWorld(2, 3, walls=[(0, 1)])
    # free cells: (0,0) (0,2) (1,0) (1,1) (1,2) -> states 0..4
    assert g.coords.dtype == torch.float64
    assert g.coords.tolist() == [[0, 0], [0, 2], [1, 0], [1, 1], [1, 2]]
    assert g.neighbors.dtype == torch.int64
    edges = {tuple(e) for e in g.neighbors.tolist()}
    assert edges == {(0, 2), (1, 4), (2, 3), (3, 4)}
    assert all(i < j for i, j in edges)
    succ = g.successors()
    assert succ[0].tolist() == [0, 2]  # (0,0): right is a wall, up/left off grid
    assert succ[3].tolist() == [2, 3, 4]  # (1,1): up is a wall


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((0, 3), {}, "height"),
        ((3, -1), {}, "width"),
        ((2.5, 3), {}, "height"),
        ((3, 3), {"slip": 1.0}, "slip"),
        ((3, 3), {"slip": -0.1}, "slip"),
        ((3, 3), {"walls": [(3, 0)]}, "outside"),
        ((1, 2), {"walls": [(0, 0), (0, 1)]}, "free"),
        ((3, 3), {"walls": [(1,)]}, "walls"),
    ],
)
def test_gridworld_validation(args, kwargs, match):
    with pytest.raises(ModelError, match=match):
        GridWorld(*args, **kwargs)


# ---------------------------------------------------------------------------------------------
# Environment validation
# ---------------------------------------------------------------------------------------------


def _good():
    return np.array([[[0.5, 0.5], [0.0, 1.0]], [[1.0, 0.0], [0.3, 0.7]]])


def test_environment_accepts_list_numpy_torch():
    for T in (_good().tolist(), _good(), torch.tensor(_good(), dtype=torch.float32)):
        env = Environment(T)
        assert env.transitions.dtype == torch.float64
        assert env.n_actions == 2 and env.n_states == 2
        assert env.action_names == ["a0", "a1"]
        assert env.coords is None and env.neighbors is None
    assert [t.tolist() for t in Environment(_good()).successors()] == [[0, 1], [0, 1]]


def test_environment_negative_entry():
    T = _good()
    T[1, 1] = [1.2, -0.2]
    with pytest.raises(ModelError, match=r"action 1, state 1.*non-negative"):
        Environment(T)


def test_environment_nan_entry():
    T = _good()
    T[0, 1, 0] = np.nan
    with pytest.raises(ModelError, match=r"action 0, state 1.*finite"):
        Environment(T)


def test_environment_row_not_summing_names_row():
    T = _good()
    T[1, 0] = [0.6, 0.6]
    with pytest.raises(ModelError, match=r"action 1, state 0\) sums to 1\.2") as exc:
        Environment(T)
    assert isinstance(exc.value, ValueError)
    assert "normalise" in str(exc.value)


@pytest.mark.parametrize("bad", [np.ones((2, 2)) / 2, np.ones((1, 2, 3)) / 3, np.zeros((1, 0, 0))])
def test_environment_bad_shape(bad):
    with pytest.raises(ModelError, match="shape"):
        Environment(bad)


def test_environment_ragged_and_metadata_errors():
    with pytest.raises(ModelError):
        Environment([[[1.0], [0.5, 0.5]]])
    with pytest.raises(ModelError, match="action_names"):
        Environment(_good(), action_names=["only-one"])
    with pytest.raises(ModelError, match="coords"):
        Environment(_good(), coords=[[0.0, 0.0]])
    with pytest.raises(ModelError, match="self-loop"):
        Environment(_good(), neighbors=[[1, 1]])
    with pytest.raises(ModelError, match="outside"):
        Environment(_good(), neighbors=[[0, 2]])


def test_environment_neighbors_normalised():
    env = Environment(_good(), neighbors=[[1, 0], [0, 1]], coords=[[0, 0], [0, 1]])
    assert env.neighbors.tolist() == [[0, 1]]
    assert env.neighbors.dtype == torch.int64
    assert env.coords.dtype == torch.float64


# ---------------------------------------------------------------------------------------------
# gymnasium
# ---------------------------------------------------------------------------------------------


def _terminal_states(u) -> set[int]:
    """The states gymnasium enters with terminated=True (read from its table by hand)."""
    return {int(nxt) for row in u.P.values() for entries in row.values()
            for p, nxt, _, done in entries if done and p > 0}


def _check_against_P(env: Environment, u, absorbing: bool = True) -> None:
    """Every (s, a) row equals the summed gymnasium table; terminal rows stay put when
    absorbing."""
    T = env.transitions
    terminal = _terminal_states(u) if absorbing else set()
    for s, row in u.P.items():
        for a, entries in row.items():
            expect = np.zeros(env.n_states)
            if s in terminal:
                expect[s] = 1.0
            else:
                for p, nxt, *_ in entries:
                    expect[int(nxt)] += p
            assert np.allclose(T[a, s].numpy(), expect, atol=1e-12)


@needs_gym
@pytest.mark.parametrize("slippery", [False, True])
def test_from_gymnasium_frozenlake(slippery):
    g = gym.make("FrozenLake-v1", is_slippery=slippery)
    env = from_gymnasium(g)
    assert (env.n_actions, env.n_states) == (4, 16)
    assert env.action_names == ["left", "down", "right", "up"]
    _check_against_P(env, g.unwrapped)
    T = env.transitions
    if slippery:
        # state 0, action down: slips left (stay, col clamp), down (4), right (1), each 1/3
        assert T[1, 0, 0].item() == pytest.approx(1 / 3)
        assert T[1, 0, 4].item() == pytest.approx(1 / 3)
        assert T[1, 0, 1].item() == pytest.approx(1 / 3)
        # state 0, action left: left (stay), down (4), up (stay) -> duplicates summed
        assert T[0, 0, 0].item() == pytest.approx(2 / 3)
    else:
        assert T[1, 0, 4] == 1.0 and T[2, 0, 1] == 1.0 and T[0, 0, 0] == 1.0
    # hole at (1, 1) = state 5 is absorbing
    assert torch.all(T[:, 5, 5] == 1.0)
    assert env.coords[5].tolist() == [1.0, 1.0]
    assert env.coords.shape == (16, 2)
    assert env.neighbors.shape == (24, 2)  # 4x4 grid: 2 * 4 * 3 edges
    assert [0, 1] in env.neighbors.tolist() and [0, 4] in env.neighbors.tolist()


@needs_gym
def test_from_gymnasium_id_string_and_kwargs():
    env = from_gymnasium("FrozenLake-v1", map_name="8x8", is_slippery=False)
    assert env.n_states == 64
    assert env.coords[63].tolist() == [7.0, 7.0]
    with pytest.raises(ModelError, match="only used with an id"):
        from_gymnasium(gym.make("FrozenLake-v1"), is_slippery=False)


@needs_gym
@pytest.mark.parametrize("absorbing", [True, False])
def test_from_gymnasium_cliffwalking(absorbing):
    g = gym.make(_cliff_id())
    env = from_gymnasium(g, absorbing=absorbing)
    assert (env.n_actions, env.n_states) == (4, 48)
    assert env.action_names == ["up", "right", "down", "left"]
    _check_against_P(env, g.unwrapped, absorbing)
    goal = 47  # (3, 11): entered with terminated=True; gymnasium's own row moves on
    assert _terminal_states(g.unwrapped) == {goal}
    assert bool((env.transitions[:, goal, goal] == 1.0).all()) == absorbing
    start = 36  # (3, 0)
    assert env.coords[start].tolist() == [3.0, 0.0]
    assert env.transitions[0, start, 24] == 1.0  # up
    assert env.transitions[1, start, start] == 1.0  # right steps into the cliff -> back to start
    assert env.neighbors.shape == (4 * 11 + 3 * 12, 2)


@needs_gym
def test_from_gymnasium_taxi():
    g = gym.make(_taxi_id())
    env = from_gymnasium(g)
    assert (env.n_actions, env.n_states) == (6, 500)
    assert env.action_names == ["south", "north", "east", "west", "pickup", "dropoff"]
    assert env.coords is None and env.neighbors is None
    u = g.unwrapped
    _check_against_P(env, u)
    terminal = _terminal_states(u)
    # delivered: the passenger (index 2 of the state) at its destination (index 3)
    assert terminal and all(u.decode(s)[2] == u.decode(s)[3] for s in terminal)
    assert all(env.transitions[:, s, s].eq(1.0).all() for s in terminal)
    raw = from_gymnasium(g, absorbing=False)
    _check_against_P(raw, u, absorbing=False)
    assert any(raw.transitions[0, s, s] < 1 for s in terminal)  # gymnasium's rows move on


@needs_gym
def test_simulated_agent_stops_at_the_cliffwalking_goal():
    """Regression: the goal's row moved on, so a simulated agent walked past the goal."""
    from models import ExactObservation, PolicyRecognition

    env = from_gymnasium(_cliff_id())
    initial = torch.zeros(48, dtype=torch.float64)
    initial[35] = 1.0  # just above the goal
    model = PolicyRecognition(env, ExactObservation(env), initial)
    policy = torch.full((48,), 2)  # always down: 35 -> 47, then "down" at the goal
    demos = model.simulate(policy, 2, 6, seed=0)
    assert all(s.tolist() == [35] + [47] * 5 for s in demos.states)
    assert environment_from_description(env.describe()).transitions[:, 47, 47].eq(1).all()
    raw = from_gymnasium(_cliff_id(), absorbing=False)
    assert environment_from_description(raw.describe()).transitions[2, 47, 47] == 1.0
    assert environment_from_description(raw.describe()).transitions[0, 47, 35] == 1.0


@needs_gym
def test_fickle_passenger_is_refused():
    with pytest.raises(ModelError, match="fickle_passenger"):
        from_gymnasium(_taxi_id(), fickle_passenger=True)
    g = gym.make(_taxi_id(), fickle_passenger=True)
    with pytest.raises(ModelError, match="step"):
        from_gymnasium(g)


class _FakeDiscrete:
    def __init__(self, n):
        self.n = n


class _FakeEnv:
    def __init__(self, P, n_actions):
        self.P = P
        self.observation_space = _FakeDiscrete(len(P))
        self.action_space = _FakeDiscrete(n_actions)
        self.spec = None

    @property
    def unwrapped(self):
        return self


@needs_gym
def test_from_gymnasium_bad_tables():
    bad_sum = {0: {0: [(0.5, 0, 0, False)]}, 1: {0: [(1.0, 1, 0, False)]}}
    with pytest.raises(ModelError, match=r"P\[0\]\[0\] \(state 0, action 0\).*sum to 0\.5"):
        from_gymnasium(_FakeEnv(bad_sum, 1))
    empty = {0: {0: [(1.0, 1, 0, False)]}, 1: {0: []}}
    with pytest.raises(ModelError, match=r"P\[1\]\[0\].*empty"):
        from_gymnasium(_FakeEnv(empty, 1))
    dup = {0: {0: [(0.25, 1, 0, False), (0.75, 1, 0, False)]}, 1: {0: [(1.0, 0, 0, False)]}}
    env = from_gymnasium(_FakeEnv(dup, 1))
    assert env.transitions[0, 0, 1] == 1.0
    assert env.describe()["kind"] == "tabular"  # no spec -> describe by table
    with pytest.raises(ModelError, match="transition table"):
        from_gymnasium(object())


# ---------------------------------------------------------------------------------------------
# describe / environment_from_description
# ---------------------------------------------------------------------------------------------


def _round_trip(env: Environment) -> Environment:
    d = json.loads(json.dumps(env.describe()))  # must be JSON-serialisable
    return environment_from_description(d)


def test_round_trip_gridworld():
    g = GridWorld(3, 4, walls=[(1, 1), (2, 3)], slip=0.15, stay=True)
    d = g.describe()
    assert d["kind"] == "gridworld" and d["walls"] == [[1, 1], [2, 3]]
    g2 = _round_trip(g)
    assert isinstance(g2, GridWorld)
    assert torch.equal(g2.transitions, g.transitions)
    assert torch.equal(g2.neighbors, g.neighbors) and torch.equal(g2.coords, g.coords)


def test_round_trip_tabular():
    env = Environment(
        _good(), coords=[[0, 0], [1, 0]], neighbors=[[0, 1]], action_names=["x", "y"], name="tiny"
    )
    env2 = _round_trip(env)
    assert env.describe()["kind"] == "tabular"
    assert torch.equal(env2.transitions, env.transitions)
    assert env2.action_names == ["x", "y"] and env2.name == "tiny"
    assert torch.equal(env2.coords, env.coords) and torch.equal(env2.neighbors, env.neighbors)


@needs_gym
@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("FrozenLake-v1", {"is_slippery": True}),
        ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}),
    ],
)
def test_round_trip_gymnasium(env_id, kwargs):
    env = from_gymnasium(env_id, **kwargs)
    d = env.describe()
    assert d["kind"] == "gymnasium" and d["id"] == env_id
    for k, v in kwargs.items():
        assert d["kwargs"][k] == v
    env2 = _round_trip(env)
    assert torch.equal(env2.transitions, env.transitions)
    assert env2.action_names == env.action_names


@needs_gym
def test_round_trip_gymnasium_custom_desc():
    env = from_gymnasium("FrozenLake-v1", desc=["SFH", "FFG"], is_slippery=False)
    assert env.coords.shape == (6, 2)
    env2 = _round_trip(env)
    assert torch.equal(env2.transitions, env.transitions)


def test_description_errors():
    with pytest.raises(ModelError, match="kind"):
        environment_from_description({"height": 3})
    with pytest.raises(ModelError, match="unknown environment kind"):
        environment_from_description({"kind": "maze"})
    with pytest.raises(ModelError, match="height"):
        environment_from_description({"kind": "gridworld", "width": 3})


def test_from_gymnasium_without_gymnasium(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` fail
    with pytest.raises(ModelError, match="pip install gymnasium"):
        from_gymnasium("FrozenLake-v1")
    assert GridWorld(2, 2).n_states == 4  # the rest of the module does not need it


@needs_gym
def test_from_gymnasium_unknown_id():
    with pytest.raises(ModelError, match="not the id of a registered"):
        from_gymnasium("NoSuchEnv-v0")
    with pytest.raises(ModelError, match="not the id of a registered tabular"):
        from_gymnasium("CartPole-v1")  # registered, but not tabular: never made


@needs_gym
@pytest.mark.parametrize("env_id", ["this:Taxi-v3", "this:Taxi-v4", "os:FrozenLake-v1",
                                    "pgm_no_such_module:FrozenLake-v1"])
def test_an_id_never_imports_a_module(env_id):
    """Regression: gymnasium's 'module:Id' syntax imported any module a data file named."""
    import sys

    module = env_id.partition(":")[0]
    had = module in sys.modules
    with pytest.raises(ModelError, match="module part"):
        environment_from_description({"kind": "gymnasium", "id": env_id})
    assert (module in sys.modules) == had


@needs_gym
@pytest.mark.parametrize("kwargs, needle", [
    ({"no_such_key": 1}, "TypeError"),
    ({"map_name": "9x9"}, "9x9"),
    ({"desc": ["SFF", "FG"]}, "same"),
    ({"desc": "SFFG"}, "list of map rows"),
    ({"desc": ["SXF", "FFG"]}, "cells are"),
    ({"desc": ["S" + "F" * 2999] * 3000}, "GYM_MAX_CELLS"),
    ({"max_episode_steps": -5}, "could not make"),
    ({"render_mode": "human"}, "render_mode"),
    ({"is_slippery": "yes", "success_rate": "x"}, "could not make"),
])
def test_bad_gymnasium_kwargs_are_model_errors(kwargs, needle):
    with pytest.raises(ModelError, match=needle):
        from_gymnasium("FrozenLake-v1", **kwargs)


@needs_gym
def test_a_random_frozenlake_map_is_described_by_its_cells():
    env = from_gymnasium("FrozenLake-v1", map_name=None)  # gymnasium draws a random 8x8 map
    again = environment_from_description(json.loads(json.dumps(env.describe())))
    assert torch.equal(again.transitions, env.transitions)

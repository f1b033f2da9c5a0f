"""Tests of the observation models p(y | s) (models/observations.py).

Oracles: closed forms computed here with numpy (table look-ups, the Gaussian density), the grid
geometry recomputed from the cells (for NeighborNoise), numerical quadrature (the Gaussian
integrates to one) and large-sample frequencies / moments for ``sample``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models import (
    Demonstrations,
    Environment,
    ExactObservation,
    GaussianObservation,
    GridWorld,
    NeighborNoise,
    PolicyRecognition,
    TabularObservation,
    observation_from_description,
)
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

F64 = torch.float64

# 3x3 grid with a wall in the middle: 8 states, corner cells of degree 2, edge cells of degree 2
ENV = GridWorld(3, 3, walls=[(1, 1)], slip=0.1)
S = ENV.n_states


def random_table(seed: int, n_states: int, n_symbols: int) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.tensor(rng.dirichlet(np.ones(n_symbols), size=n_states), dtype=F64)


def make(kind: str):
    if kind == "tabular":
        return TabularObservation(random_table(0, S, 5))
    if kind == "exact":
        return ExactObservation(ENV)
    if kind == "neighbor":
        return NeighborNoise(ENV, 0.7)
    if kind == "gaussian":
        return GaussianObservation(ENV, 0.6)
    raise AssertionError(kind)


KINDS = ["tabular", "exact", "neighbor", "gaussian"]
DISCRETE = ["tabular", "exact", "neighbor"]


def sample_demos(obs, seed: int = 1) -> Demonstrations:
    """Trajectories of lengths 4, 1, 3 with a missing observation in the middle of the first."""
    gen = torch.Generator().manual_seed(seed)
    ys = [obs.sample(torch.randint(0, S, (n,), generator=gen), gen) for n in (4, 1, 3)]
    if obs.discrete:
        ys[0][2] = -1
    else:
        ys[0][2] = float("nan")
    return Demonstrations(ys)


def gaussian_log_density(y: np.ndarray, coords: np.ndarray, sigma: float) -> np.ndarray:
    """(..., S) log N(y; coords[s], sigma^2 I) for y (..., d)."""
    d = coords.shape[1]
    sq = ((y[..., None, :] - coords) ** 2).sum(-1)
    return -0.5 * sq / sigma**2 - d * math.log(sigma) - 0.5 * d * math.log(2 * math.pi)


# ------------------------------------------------------------------------------- tables


@pytest.mark.parametrize("kind", DISCRETE)
def test_rows_are_distributions(kind):
    obs = make(kind)
    assert obs.probs.dtype == F64
    assert obs.probs.shape[0] == S == obs.n_states
    assert (obs.probs >= 0).all()
    torch.testing.assert_close(obs.probs.sum(-1), torch.ones(S, dtype=F64), rtol=0, atol=1e-12)


def test_gaussian_density_integrates_to_one():
    obs = make("gaussian")
    h = 0.04
    grid = np.arange(-4.0, 6.0 + h / 2, h)
    yy = np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(1, -1, 2)
    ll = obs.log_likelihood(torch.tensor(yy)).numpy()[0]  # (N, S)
    mass = np.exp(ll).sum(0) * h * h
    np.testing.assert_allclose(mass, np.ones(S), rtol=0, atol=1e-6)


def test_exact_observation_is_identity():
    obs = ExactObservation(ENV)
    assert torch.equal(obs.probs, torch.eye(S, dtype=F64))
    assert obs.n_symbols == S


# ------------------------------------------------------------------------------- log_likelihood


@pytest.mark.parametrize("kind", KINDS)
def test_log_likelihood_shape_missing_and_padding(kind):
    obs = make(kind)
    demos = sample_demos(obs)
    y = demos.padded()
    ll = obs.log_likelihood(y)
    assert ll.shape == (3, 4, S)
    assert ll.dtype == F64
    # missing observation in the middle, and padding past the lengths: likelihood 1 everywhere
    assert torch.equal(ll[0, 2], torch.zeros(S, dtype=F64))
    assert torch.equal(ll[1, 1:], torch.zeros(3, S, dtype=F64))
    assert torch.equal(ll[2, 3], torch.zeros(S, dtype=F64))
    # observed entries: never +inf / NaN, at least one state possible
    observed = ~obs.missing(y)
    assert observed.sum() == 4 + 1 + 3 - 1
    assert not torch.isnan(ll).any()
    assert (ll[observed].max(-1).values > -math.inf).all()


@pytest.mark.parametrize("kind", DISCRETE)
def test_discrete_log_likelihood_is_table_lookup(kind):
    obs = make(kind)
    y = torch.tensor([[0, obs.n_symbols - 1, -1, 1], [2, -1, -1, -1]])
    ll = obs.log_likelihood(y).numpy()
    with np.errstate(divide="ignore"):
        table = np.log(obs.probs.numpy())
    for b in range(2):
        for t in range(4):
            expected = np.zeros(S) if y[b, t] < 0 else table[:, int(y[b, t])]
            np.testing.assert_array_equal(ll[b, t], expected)


def test_gaussian_log_likelihood_closed_form():
    obs = make("gaussian")
    rng = np.random.default_rng(3)
    y = rng.normal(1.0, 1.5, size=(2, 5, 2))
    y[1, 3] = np.nan
    ll = obs.log_likelihood(torch.tensor(y)).numpy()
    expected = gaussian_log_density(y, ENV.coords.numpy(), 0.6)
    expected[1, 3] = 0.0
    np.testing.assert_allclose(ll, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_distribution_log_prob_equals_log_likelihood(kind):
    obs = make(kind)
    demos = sample_demos(obs, seed=5)
    y = demos.padded()
    observed = ~obs.missing(y)
    filled = obs.fill_missing(y)
    d = obs.distribution(torch.arange(S))
    assert tuple(d.batch_shape) == (S,)
    lp = d.log_prob(filled.unsqueeze(2))  # (B, T, S)
    ll = obs.log_likelihood(y)
    assert lp.shape == ll.shape
    possible = observed[..., None] & (ll > -math.inf)
    torch.testing.assert_close(lp[possible], ll[possible], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", ["exact", "neighbor"])
def test_distribution_log_prob_of_impossible_observation_is_minus_inf(kind):
    """Regression: Categorical(probs=...) clamped exact zeros to eps, so an impossible
    observation had log_prob log(2.2e-16) = -36.04 on the Pyro path."""
    obs = make(kind)
    ll = obs.log_likelihood(torch.zeros(1, 1, dtype=torch.long))[0, 0]  # (S,) log p(y = 0 | s)
    assert (ll == -math.inf).any()
    lp = obs.distribution(torch.arange(S)).log_prob(torch.zeros(S, dtype=torch.long))
    torch.testing.assert_close(lp, ll, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_distribution_batch_shape_follows_states(kind):
    obs = make(kind)
    states = torch.tensor([[0, 1, 2], [3, 4, 5]])
    d = obs.distribution(states)
    assert tuple(d.batch_shape) == (2, 3)
    expected_event = () if obs.discrete else (2,)
    assert tuple(d.event_shape) == expected_event


# ------------------------------------------------------------------------------- sampling


@pytest.mark.parametrize("kind", DISCRETE)
def test_sample_frequencies_match_table(kind):
    obs = make(kind)
    n = 6000
    states = torch.arange(S).repeat_interleave(n)
    y = obs.sample(states, torch.Generator().manual_seed(11))
    assert y.shape == (S * n,) and y.dtype == torch.long
    assert ((y >= 0) & (y < obs.n_symbols)).all()
    freq = torch.zeros(S, obs.n_symbols, dtype=F64)
    freq.index_put_((states, y), torch.ones(len(y), dtype=F64), accumulate=True)
    freq /= n
    p = obs.probs
    tol = 5 * torch.sqrt(p * (1 - p) / n) + 1e-12
    assert ((freq - p).abs() <= tol).all(), (freq - p).abs().max()
    # impossible symbols are never drawn
    assert (freq[p == 0] == 0).all()


def test_gaussian_sample_moments():
    obs = make("gaussian")
    n = 4000
    states = torch.arange(S).repeat_interleave(n)
    y = obs.sample(states, torch.Generator().manual_seed(12))
    assert y.shape == (S * n, 2) and y.dtype == F64
    y = y.reshape(S, n, 2)
    mean = y.mean(1)
    assert ((mean - ENV.coords).abs() <= 5 * 0.6 / math.sqrt(n)).all()
    centred = y - mean[:, None]
    cov = torch.einsum("sni,snj->sij", centred, centred) / (n - 1)
    expected = 0.36 * torch.eye(2, dtype=F64).expand(S, 2, 2)
    # sd of a sample variance is sigma^2 sqrt(2 / n); of a covariance sigma^2 / sqrt(n)
    assert ((cov - expected).abs() <= 5 * 0.36 * math.sqrt(2 / n)).all()


@pytest.mark.parametrize("kind", KINDS)
def test_sample_is_reproducible_with_a_generator(kind):
    obs = make(kind)
    states = torch.arange(S).repeat(20)
    a = obs.sample(states, torch.Generator().manual_seed(3))
    b = obs.sample(states, torch.Generator().manual_seed(3))
    c = obs.sample(states, torch.Generator().manual_seed(4))
    assert torch.equal(a, b)
    if kind != "exact":
        assert not torch.equal(a, c)


def test_exact_observation_samples_the_state():
    obs = ExactObservation(ENV)
    states = torch.arange(S).repeat(5)
    assert torch.equal(obs.sample(states, torch.Generator().manual_seed(0)), states)


# ------------------------------------------------------------------------------- NeighborNoise


def grid_neighbours(env: GridWorld) -> list[set[int]]:
    """4-neighbours of each state, recomputed from the cells (not from env.neighbors)."""
    cells = [env.cell_of(s) for s in range(env.n_states)]
    out = []
    for r, c in cells:
        nb = set()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            if (r + dr, c + dc) in cells:
                nb.add(cells.index((r + dr, c + dc)))
        out.append(nb)
    return out


@pytest.mark.parametrize("p_correct", [0.0, 0.35, 0.9, 1.0])
@pytest.mark.parametrize("env", [GridWorld(3, 3, walls=[(1, 1)]),
                                 GridWorld(2, 4, walls=[(0, 1)]),
                                 GridWorld(1, 3, walls=[(0, 1)])],
                         ids=["ring", "walls", "isolated"])
def test_neighbor_noise_structure(env, p_correct):
    obs = NeighborNoise(env, p_correct)
    probs = obs.probs.numpy()
    for s, nb in enumerate(grid_neighbours(env)):
        row = probs[s]
        if not nb:  # a state without neighbours is always observed exactly
            np.testing.assert_array_equal(row, np.eye(env.n_states)[s])
            continue
        assert row[s] == pytest.approx(p_correct, abs=1e-15)
        for j in range(env.n_states):
            if j in nb:
                assert row[j] == pytest.approx((1 - p_correct) / len(nb), abs=1e-15)
            elif j != s:
                assert row[j] == 0.0
    assert obs.describe() == {"kind": "neighbor_noise", "p_correct": p_correct}


def test_neighbor_noise_degrees_vary():
    env = GridWorld(2, 3)  # corner cells have 2 neighbours, middle cells 3
    probs = NeighborNoise(env, 0.4).probs
    s_corner, s_middle = env.state_of(0, 0), env.state_of(0, 1)
    assert probs[s_corner, env.state_of(0, 1)] == pytest.approx(0.3)
    assert probs[s_middle, env.state_of(0, 0)] == pytest.approx(0.2)


# ------------------------------------------------------------------------------- descriptions


@pytest.mark.parametrize("kind", KINDS)
def test_describe_round_trip(kind):
    obs = make(kind)
    again = observation_from_description(obs.describe(), ENV)
    assert type(again) is type(obs)
    assert again.discrete == obs.discrete
    y = sample_demos(obs).padded()
    assert torch.equal(again.log_likelihood(y), obs.log_likelihood(y))


def test_unknown_description_kind():
    with pytest.raises(ModelError, match="kind"):
        observation_from_description({"kind": "telepathy"}, ENV)


# ------------------------------------------------------------------------------- validation


@pytest.mark.parametrize("probs, pattern", [
    ([[0.5, 0.5], [0.2, 0.7], [0.5, 0.5]], r"state 1\b"),  # row 1 sums to 0.9
    ([[0.5, 0.5], [0.5, 0.5], [-0.2, 1.2]], r"state 2\b"),  # negative entry in row 2
    ([[0.5, 0.5], [math.nan, 1.0], [0.5, 0.5]], r"state 1\b"),  # NaN in row 1
    ([[0.5, 0.5], [0.5, 0.5], [math.inf, 0.0]], r"state 2\b"),
])
def test_bad_table_names_the_row(probs, pattern):
    with pytest.raises(ModelError, match=pattern):
        TabularObservation(probs)


@pytest.mark.parametrize("probs", [[0.5, 0.5], np.zeros((0, 2)), np.zeros((2, 0)),
                                   np.full((2, 2, 2), 0.5), "abc"])
def test_bad_table_shape(probs):
    with pytest.raises(ModelError):
        TabularObservation(probs)


@pytest.mark.parametrize("p_correct", [-0.1, 1.5, math.nan])
def test_neighbor_noise_bad_probability(p_correct):
    with pytest.raises(ModelError, match="p_correct"):
        NeighborNoise(ENV, p_correct)


def test_spatial_models_need_geometry():
    plain = Environment(ENV.transitions)
    with pytest.raises(ModelError, match="neighbors"):
        NeighborNoise(plain, 0.8)
    with pytest.raises(ModelError, match="coords"):
        GaussianObservation(plain, 1.0)


@pytest.mark.parametrize("sigma", [0.0, -1.0, math.inf, math.nan])
def test_gaussian_bad_sigma(sigma):
    with pytest.raises(ModelError, match="sigma"):
        GaussianObservation(ENV, sigma)


def test_model_and_environment_state_counts_must_agree():
    with pytest.raises(ModelError, match="states"):
        PolicyRecognition(ENV, TabularObservation(random_table(1, S + 1, 3)))


POLICY = torch.zeros(S, dtype=torch.long)


@pytest.mark.parametrize("bad_value", [5, 99, -2])
def test_observation_out_of_range_names_trajectory_and_step(bad_value):
    model = PolicyRecognition(ENV, TabularObservation(random_table(2, S, 5)))
    demos = Demonstrations([[0, 1], [0, 2, 4, 1], [0, 1, bad_value, 1]])
    for call in (lambda: model.check(demos), lambda: model.log_likelihood(demos, POLICY),
                 lambda: model.posterior(demos, POLICY)):
        with pytest.raises(ModelError, match=r"trajectory 2\b.*time step 2\b"):
            call()


def test_exact_observation_out_of_range():
    model = PolicyRecognition(ENV, ExactObservation(ENV))
    demos = Demonstrations([[0, S]])
    with pytest.raises(ModelError, match=r"trajectory 0\b.*time step 1\b"):
        model.check(demos)


@pytest.mark.parametrize("row", [[math.nan, 0.0], [math.inf, 1.0], [0.0, -math.inf]])
def test_gaussian_bad_row_names_trajectory_and_step(row):
    model = PolicyRecognition(ENV, GaussianObservation(ENV, 1.0))
    good = np.zeros((3, 2))
    bad = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], row])
    demos = Demonstrations([good, bad])
    with pytest.raises(ModelError, match=r"trajectory 1\b.*time step 3\b"):
        model.log_likelihood(demos, POLICY)


def test_gaussian_wrong_dimension():
    model = PolicyRecognition(ENV, GaussianObservation(ENV, 1.0))
    with pytest.raises(ModelError, match=r"trajectory 0\b"):
        model.check(Demonstrations([np.zeros((3, 3))]))


def test_wrong_kind_of_data():
    discrete = PolicyRecognition(ENV, NeighborNoise(ENV, 0.8))
    continuous = PolicyRecognition(ENV, GaussianObservation(ENV, 1.0))
    ints = Demonstrations([[0, 1, 2]])
    floats = Demonstrations([np.zeros((3, 2))])
    with pytest.raises(ModelError, match="discrete"):
        discrete.log_likelihood(floats, POLICY)
    with pytest.raises(ModelError, match="continuous"):
        continuous.log_likelihood(ints, POLICY)
    with pytest.raises(ModelError, match="Demonstrations"):
        discrete.check([[0, 1, 2]])

"""Every prior's density the evidence uses is normalised (DESIGN convention 8).

On tiny problems ``logsumexp`` over all policies of the normalised log density is 0 (to
1e-9); Dirichlet's density matches scipy's; the Potts log Z is exact (enumeration, variable
elimination) or an AIS estimate within its error bars, flagged as estimated.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import dirichlet

import models
from models.priors import (
    Boltzmann,
    Categorical,
    Dirichlet,
    GoalDirected,
    Independent,
    Potts,
    Regions,
    RegionsCRP,
    Uniform,
    normalisers,
)
from pgm import ModelError

ENV = models.GridWorld(2, 3)


def _all(S, A):
    return torch.tensor(list(itertools.product(range(A), repeat=S)))


def _density(prior, policies, A):
    score = getattr(prior, "log_marginal_many", prior.log_prob_many)
    return score(policies, A)


PRIORS = {
    "uniform": lambda: Uniform(),
    "categorical": lambda: Categorical(torch.tensor([0.1, 0.2, 0.7])),
    "boltzmann": lambda: Boltzmann(torch.randn(2, 6, 3, generator=torch.Generator()
                                               .manual_seed(0), dtype=torch.float64), 2.0),
    "goal": lambda: GoalDirected(models.GridWorld(2, 3), [0, 4], beta=1.3),
    "potts": lambda: Potts(ENV.neighbors, 0.9),
    "potts_weighted": lambda: Potts.from_coords(torch.rand(6, 2, generator=torch.Generator()
                                                           .manual_seed(1)), 1.7, radius=0.8),
    "regions": lambda: Regions(ENV.neighbors, 2, beta=0.8, epsilon=0.1),
    "regions_eps0": lambda: Regions(ENV.neighbors, 3, beta=0.4, epsilon=0.0),
    "regions_crp": lambda: RegionsCRP(ENV.neighbors, alpha=0.7, beta=0.5, epsilon=0.2),
}


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_density_sums_to_one(name):
    prior = PRIORS[name]()
    A = 4 if name == "goal" else 3
    total = torch.logsumexp(_density(prior, _all(6, A), A), 0)
    assert abs(float(total)) < 1e-9


def test_independent_sums_to_one():
    prior = Independent(Potts([[0, 1], [1, 2]], 1.1), 2)
    tables = _all(6, 2).reshape(-1, 2, 3)
    assert abs(float(torch.logsumexp(prior.log_prob_many(tables, 2), 0))) < 1e-9


def test_dirichlet_density_is_scipys():
    alpha = torch.tensor([[0.5, 2.0, 1.0], [3.0, 1.0, 1.5]], dtype=torch.float64)
    table = torch.tensor([[0.2, 0.5, 0.3], [0.6, 0.1, 0.3]], dtype=torch.float64)
    expect = sum(dirichlet(a).logpdf(p) for a, p in zip(alpha.numpy(), table.numpy(),
                                                         strict=True))
    assert Dirichlet(alpha).log_prob(table, 3) == pytest.approx(expect, abs=1e-12)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.0, 2.5), st.integers(2, 3))
def test_potts_log_z_elimination_equals_enumeration(seed, beta, A):
    """Random graphs on 7 states: variable elimination = enumeration (both exact)."""
    rng = np.random.default_rng(seed)
    pairs = [(i, j) for i in range(7) for j in range(i + 1, 7) if rng.random() < 0.4]
    weights = rng.random(len(pairs)) + 0.1
    prior = Potts(np.array(pairs, dtype=np.int64).reshape(-1, 2), beta, weights)
    brute = float(torch.logsumexp(
        beta * ((_all(7, A)[:, prior.edges[:, 0]] == _all(7, A)[:, prior.edges[:, 1]]).double()
                * prior.weights).sum(-1), 0))
    assert prior.log_normaliser(7, A) == pytest.approx(brute, abs=1e-9)
    assert not prior.normaliser_estimated(7, A)


def test_potts_log_z_by_ais_is_flagged_and_within_its_error(monkeypatch):
    exact = Potts(models.GridWorld(3, 3).neighbors, 1.0).normaliser(9, 4)
    monkeypatch.setattr(normalisers, "EXACT_BUDGET", 8)
    estimate = Potts(models.GridWorld(3, 3).neighbors, 1.0).normaliser(9, 4)
    assert estimate.estimated and not exact.estimated and estimate.stderr > 0
    assert abs(estimate.value - exact.value) < 3 * estimate.stderr + 0.02


def test_potts_on_a_wide_grid_is_exact_by_elimination():
    """A 6x6 grid (4^36 policies) is exact by variable elimination; beta = 0 gives S log A."""
    grid = models.GridWorld(6, 6)
    assert not Potts(grid.neighbors, 0.8).normaliser_estimated(36, 4)
    assert Potts(grid.neighbors, 0.0).log_normaliser(36, 4) == pytest.approx(36 * math.log(4))


def test_normalisation_is_a_constant_shift_of_the_energy():
    prior = Potts(ENV.neighbors, 0.6)
    P = _all(6, 2)
    energy = 0.6 * (P[:, prior.edges[:, 0]] == P[:, prior.edges[:, 1]]).double().sum(-1)
    shift = energy - prior.log_prob_many(P, 2)
    assert torch.allclose(shift, shift[0].expand_as(shift), atol=1e-12)


def test_regions_marginal_needs_enumerable_partitions():
    prior = Regions(models.GridWorld(2, 3).neighbors, 2)
    prior.max_enumeration = 3
    with pytest.raises(ModelError, match="max_enumeration"):
        prior.log_marginal_many(torch.zeros(1, 6, dtype=torch.long), 4)

"""Posterior samplers (``inference.sample_posterior``) against exact answers on tiny problems.

* deterministic tables, every prior (Uniform, Categorical, Potts, Regions, GoalDirected), both
  samplers (collapsed, data augmentation): marginals equal brute-force enumeration within
  ``4.5`` Monte Carlo standard errors (from the reported ESS) plus 2e-3;
* Dirichlet tables (blocked and collapsed samplers): posterior means equal Gauss-Jacobi
  quadrature of ``p(y | pi) Dirichlet(pi)`` on 2 and 3 states;
* the collapsed conditional equals a direct recomputation of every candidate's likelihood, with
  missing observations, structural zeros and continuous observations; so do the conditionals
  and draws of the compiled sweep on random tiny problems (hypothesis);
* chains are reproducible per seed, mix (R-hat < 1.01), save and load exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from bayes_problems import grid, quadrature, two_action_chain
from hypothesis import given, settings
from hypothesis import strategies as st

import inference
import models
from inference.samplers import conditional, ess, rhat, sweep
from models.priors import Categorical, Dirichlet, GoalDirected, Potts, Regions, Uniform
from pgm.errors import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")


def deterministic_priors(env):
    S = env.n_states
    probs = torch.tensor([0.55, 0.15, 0.15, 0.15], dtype=torch.float64)
    return {"uniform": Uniform(), "categorical": Categorical(probs),
            "potts": Potts(env.neighbors, 0.8),
            "regions": Regions(env.neighbors, 2, beta=0.5, epsilon=0.2),
            "goal": GoalDirected(env, [0, S - 1], beta=0.7)}


def within_error(samples, exact, z=4.5, floor=2e-3):
    err = (samples.action_marginals - exact).abs()
    tol = z * samples.marginal_stderr() + floor
    assert (err <= tol).all(), f"max error {float(err.max()):.4f}, tolerance {tol[err > tol]}"


@pytest.mark.parametrize("name", ["uniform", "categorical", "potts", "regions", "goal"])
@pytest.mark.parametrize("method", ["collapsed", "augmented"])
def test_deterministic_marginals_equal_enumeration(name, method):
    env, model, demos = grid()
    prior = deterministic_priors(env)[name]
    exact = inference.brute_force(model, demos, prior).action_marginals
    # the collapsed conditionals of these two priors are not compiled (their log_prob_many is
    # called per entry): fewer draws (the tolerance follows from the ESS); data augmentation
    # mixes slowly (bench/samplers.py) and needs its 3 x 600
    slow = name in ("regions", "goal") and method == "collapsed"
    samples = inference.sample_posterior(model, demos, prior, n_samples=250 if slow else 600,
                                         n_chains=2 if slow else 3, seed=4, method=method)
    within_error(samples, exact)
    assert samples.summary()["max_rhat"] < 1.05


def test_collapsed_mixes_on_a_standard_case():
    env, model, demos = grid(seed=2, B=4, T=10, shape=(3, 3))
    samples = inference.sample_posterior(model, demos, Potts(env.neighbors, 1.0), n_samples=1000,
                                         n_chains=4, seed=0)
    summary = samples.summary()
    assert samples.method == "collapsed"
    assert summary["max_rhat"] < 1.01 and summary["rhat_log_likelihood"] < 1.01
    assert summary["min_ess"] > 400


@pytest.mark.parametrize("method", ["blocked", "collapsed"])
@pytest.mark.parametrize("S", [2, 3])
def test_dirichlet_means_equal_quadrature(method, S):
    model = two_action_chain(S, seed=S)
    truth = torch.tensor([[0.7, 0.3], [0.35, 0.65], [0.5, 0.5]], dtype=torch.float64)[:S]
    demos = model.simulate(truth, 3, 6, seed=S)
    alpha = torch.tensor([[1.5, 0.7], [2.0, 1.0], [0.8, 0.8]], dtype=torch.float64)[:S]
    mean, _ = quadrature(model, demos, alpha, n=40 if S == 2 else 24)
    samples = inference.sample_posterior(model, demos, Dirichlet(alpha), n_samples=1500,
                                         n_chains=3, seed=1, method=method)
    within_error(samples, mean, floor=1e-3)
    assert samples.summary()["max_rhat"] < 1.01
    if method == "collapsed":
        assert 0.2 < samples.acceptance <= 1.0


def problems():
    """Models with missing observations, structural zeros and continuous observations."""
    env, model, demos = grid(seed=5, B=4, T=9)
    y = [o.clone() for o in demos.observations]
    y[0][2] = -1
    y[1][:3] = -1
    yield model, models.Demonstrations(y)
    env0 = models.GridWorld(2, 3, slip=0.0)  # deterministic moves: most tables impossible
    m0 = models.PolicyRecognition(env0, models.NeighborNoise(env0, 0.9))
    yield m0, m0.simulate(torch.tensor([1, 3, 1, 0, 0, 2]), 3, 7, seed=3)
    mg = models.PolicyRecognition(env, models.GaussianObservation(env, 0.7))
    yield mg, mg.simulate(torch.tensor([1, 3, 1, 0, 0, 2]), 2, 6, seed=4)


def direct_conditional(model, demos, prior, policy, index):
    """(A,) normalised log conditional of entry ``index`` by rescoring every candidate table on
    all the data (``model.log_likelihood``; -inf where the data are impossible)."""
    cands = policy.repeat(model.n_actions, 1)
    cands[:, index] = torch.arange(model.n_actions)
    ll = torch.stack([model.log_likelihood(demos, c).sum() if
                      torch.isfinite(model.score(demos, c[None])).all() else
                      torch.tensor(-np.inf, dtype=torch.float64) for c in cands])
    joint = ll + prior.log_prob_many(cands, model.n_actions)
    return joint - torch.logsumexp(joint, 0)


def assert_same_conditional(got, want):
    assert torch.equal(torch.isinf(got), torch.isinf(want)), (got, want)
    fin = torch.isfinite(want)
    assert torch.allclose(got[fin], want[fin], atol=1e-10, rtol=0), (got, want)


@pytest.mark.parametrize("case", range(3))
def test_collapsed_conditional_equals_direct_likelihoods(case):
    model, demos = list(problems())[case]
    prior = Potts(model.env.neighbors, 0.6)
    policy = inference.em(model, demos).policy
    for index in range(model.n_states):
        assert_same_conditional(conditional(model, demos, prior, policy, index),
                                direct_conditional(model, demos, prior, policy, index))


def test_conditional_exact_when_candidate_filters_need_rescaling():
    """One long trajectory of sharp continuous observations: the alternatives' likelihood
    ratios reach e^-500, far below the filters' rescaling threshold (1e-100), and still equal
    rescoring all the data."""
    env = models.GridWorld(2, 3, slip=0.1)
    model = models.PolicyRecognition(env, models.GaussianObservation(env, 0.15))
    truth = torch.tensor([1, 3, 1, 0, 0, 2])
    demos = model.simulate(truth, 1, 900, seed=4)
    prior = Uniform()
    lowest = 0.0
    for index in range(6):
        got = conditional(model, demos, prior, truth, index)
        want = direct_conditional(model, demos, prior, truth, index)
        assert torch.equal(torch.isinf(got), torch.isinf(want))
        assert torch.allclose(got, want, atol=1e-8, rtol=0), (got, want)
        lowest = min(lowest, float(want.min()))
    assert lowest < -400  # the rescaling was exercised


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10**6), slip=st.sampled_from([0.0, 0.1]),
       missing=st.sampled_from([0.0, 0.3]))
def test_fast_conditionals_and_sweep_equal_full_rescoring(seed, slip, missing):
    """Random tiny problems (deterministic moves: structural zeros; missing observations), at a
    random table under which the data are possible: every conditional of the cached-message
    path and every update of the compiled sweep (with its lazily refreshed messages) equals
    rescoring all the data, and the sweep draws what inverse-CDF draws from those give."""
    g = torch.Generator().manual_seed(seed)
    env = models.GridWorld(2, 3, slip=slip)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.7))
    truth = torch.randint(0, 4, (6,), generator=g)
    demos = model.simulate(truth, 3, 7, seed=seed)
    y = [torch.where(torch.rand(len(o), generator=g) < missing, -1, o)
         for o in demos.observations]
    demos = models.Demonstrations(y)
    policy = torch.randint(0, 4, (6,), generator=g)
    if not torch.isfinite(model.score(demos, policy[None])).all():
        policy = truth
    prior = Potts(env.neighbors, 0.6)
    for index in range(6):
        assert_same_conditional(conditional(model, demos, prior, policy, index),
                                direct_conditional(model, demos, prior, policy, index))
    order = torch.randperm(6, generator=g).repeat(2)
    record = []
    got = sweep(model, demos, prior, policy, order, torch.Generator().manual_seed(seed), record)
    u = torch.rand(len(order), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    current = policy.clone()
    for n, (index, log_p) in enumerate(record):
        want = direct_conditional(model, demos, prior, current, index)
        assert_same_conditional(log_p, want)
        p = want.exp()
        current[index] = int(min(int((p.cumsum(0) <= u[n] * p.sum()).sum()),
                                 int(p.nonzero().max())))
    assert torch.equal(got, current)


def test_sweep_is_reproducible_and_matches_the_direct_sampler():
    env, model, demos = grid(seed=3)
    prior = Potts(env.neighbors, 0.5)
    start = inference.em(model, demos).policy
    order = torch.arange(env.n_states)
    a = sweep(model, demos, prior, start, order, torch.Generator().manual_seed(9))
    b = sweep(model, demos, prior, start, order, torch.Generator().manual_seed(9))
    assert torch.equal(a, b)
    # the same draws by inverse CDF from the directly computed conditionals
    u = torch.rand(len(order), generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    policy = start.clone()
    for n, s in enumerate(order.tolist()):
        p = conditional(model, demos, prior, policy, s).exp()
        policy[s] = int((p.cumsum(0) <= u[n] * p.sum()).sum().clamp(max=3))
    assert torch.equal(a, policy)


@pytest.mark.parametrize("prior", [Uniform(), Dirichlet(1.0)])
def test_chains_are_reproducible_per_seed(prior):
    env, model, demos = grid(seed=1)
    run = [inference.sample_posterior(model, demos, prior, n_samples=30, n_chains=2, seed=s,
                                      warmup=5) for s in (7, 7, 8)]
    assert torch.equal(run[0].policies, run[1].policies)
    assert torch.equal(run[0].log_likelihood, run[1].log_likelihood)
    assert not torch.equal(run[0].policies, run[2].policies)
    assert not torch.equal(run[0].policies[0], run[0].policies[1])  # chains differ


def test_log_likelihood_trace_and_prior_are_those_of_the_draws():
    env, model, demos = grid(seed=1)
    prior = Potts(env.neighbors, 0.5)
    for method in ("collapsed", "augmented"):
        s = inference.sample_posterior(model, demos, prior, n_samples=5, n_chains=2, seed=0,
                                       method=method, warmup=3)
        for c in range(2):
            for n in range(5):
                ll = model.log_likelihood(demos, s.policies[c, n]).sum()
                assert abs(float(ll) - float(s.log_likelihood[c, n])) < 1e-9
        assert torch.allclose(s.log_prior, prior.log_prob_many(s.draws, 4).reshape(2, 5))


def test_credible_sets():
    env, model, demos = grid(seed=0)
    s = inference.sample_posterior(model, demos, Uniform(), n_samples=300, n_chains=2, seed=0)
    sets = s.credible_sets(0.9)
    p = s.action_marginals
    assert ((p * sets).sum(-1) >= 0.9 - 1e-9).all()
    # minimal: dropping the least probable action of a set goes below the level
    smallest = torch.where(sets, p, torch.full_like(p, 2.0)).min(-1).values
    assert ((p * sets).sum(-1) - smallest < 0.9).all()
    tables, freq = s.joint_credible_set(0.5)
    assert freq.sum() >= 0.5 and (freq[:-1] >= freq[1:]).all()
    assert freq[:-1].sum() < 0.5 + 1e-12
    with pytest.raises(ModelError, match="stochastic"):
        s.credible_intervals()


def test_credible_intervals_cover_the_draws():
    model = two_action_chain(2)
    demos = model.simulate(torch.tensor([[0.6, 0.4], [0.2, 0.8]], dtype=torch.float64), 2, 5,
                           seed=0)
    s = inference.sample_posterior(model, demos, Dirichlet(1.0), n_samples=500, n_chains=2,
                                   seed=0)
    lo, hi = s.credible_intervals(0.9)
    inside = ((s.draws >= lo) & (s.draws <= hi)).double().mean(0)
    assert torch.allclose(inside, torch.full_like(inside, 0.9), atol=0.02)
    jlo, jhi = s.credible_intervals(0.9, joint=True)
    assert (jlo <= lo + 1e-12).all() and (jhi >= hi - 1e-12).all()
    joint = ((s.draws >= jlo) & (s.draws <= jhi)).reshape(len(s.draws), -1).all(-1)
    assert joint.double().mean() >= 0.9
    with pytest.raises(ModelError, match="deterministic"):
        s.credible_sets()


@pytest.mark.parametrize("prior", [Potts([[0, 1], [1, 2]], 0.5), Dirichlet(0.5)])
def test_samples_save_and_load(tmp_path, prior):
    env, model, demos = grid(seed=0)
    if isinstance(prior, Potts):
        prior = Potts(env.neighbors, 0.5)
    s = inference.sample_posterior(model, demos, prior, n_samples=20, n_chains=2, seed=3)
    path = tmp_path / "samples.json"
    inference.save(path, s, model, prior=prior)
    back = inference.load(path)
    assert back.kind == "samples"
    for field in ("policies", "log_likelihood", "log_prior", "conditionals"):
        assert torch.equal(getattr(back.result, field), getattr(s, field))
    assert back.result.seed == s.seed and back.result.method == s.method
    assert torch.equal(back.action_marginals, s.action_marginals)


def test_diagnostics_match_arviz():
    az = pytest.importorskip("arviz")
    env, model, demos = grid(seed=2)
    s = inference.sample_posterior(model, demos, Uniform(), n_samples=200, n_chains=3, seed=0,
                                   method="augmented")
    data = s.to_arviz()
    ours, theirs = s.rhat().numpy(), az.rhat(data, method="rank")["indicator"].values
    fin = np.isfinite(ours)
    assert np.allclose(ours[fin], theirs[fin], rtol=1e-8)
    ours, theirs = s.ess().numpy(), az.ess(data, method="bulk")["indicator"].values
    assert np.allclose(ours[fin], theirs[fin], rtol=1e-8)


def test_rhat_detects_chains_that_disagree():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 500))
    assert rhat(x) < 1.01 and 1500 < ess(x) < 2500
    x[0] += 2.0
    assert rhat(x) > 1.1
    assert np.isnan(rhat(np.ones((2, 10))))


def test_bad_arguments():
    env, model, demos = grid()
    with pytest.raises(ModelError, match="unknown method"):
        inference.sample_posterior(model, demos, Uniform(), method="blocked")
    with pytest.raises(ModelError, match="n_samples"):
        inference.sample_posterior(model, demos, Uniform(), n_samples=0)
    with pytest.raises(ModelError, match="prior"):
        inference.sample_posterior(model, demos, "potts")
    with pytest.raises(ModelError, match="Dirichlet alpha has shape"):
        inference.sample_posterior(model, demos, Dirichlet(torch.ones(3)))


def test_plot_action_marginals():
    import matplotlib

    matplotlib.use("Agg")
    from inference.samplers import plot_action_marginals

    env, model, demos = grid(seed=0)
    s = inference.sample_posterior(model, demos, Uniform(), n_samples=20, n_chains=1, seed=0)
    ax = plot_action_marginals(s.action_marginals, env)
    assert len(ax.patches) > 0  # one arrow per likely action
    ax = plot_action_marginals(s.action_marginals)
    assert ax.images[0].get_array().shape == (env.n_states, 4)
    with pytest.raises(ModelError, match="distributions"):
        plot_action_marginals(torch.ones(3, 2))

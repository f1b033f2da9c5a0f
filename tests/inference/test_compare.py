"""inference.compare: evidence table, Bayes factors, model probabilities, held-out predictive,
goal posteriors; checked against brute-force enumeration on tiny grids."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import inference
import models
from inference.comparison import (
    Comparison,
    goal_candidates,
    mixture_candidates,
    model_variants,
    predictive_log_likelihood,
    prior_candidates,
)
from models.priors import Dirichlet, GoalDirected, Potts, Uniform
from pgm.errors import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture(scope="module")
def world():
    env = models.GridWorld(2, 3, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.9))
    goal = GoalDirected(env, 5, beta=3.0)
    policy = goal.log_tables[0].argmax(-1)  # the greedy policy toward state 5
    demos = model.simulate(policy, 8, 6, seed=1)
    return env, model, demos


def _logsumexp(xs):
    return float(torch.logsumexp(torch.tensor(xs, dtype=torch.float64), 0))


def test_exact_evidence_probabilities_and_bayes_factors_match_enumeration(world):
    env, model, demos = world
    cands = {"uniform": (model, None), "potts": (model, Potts(env.neighbors, 1.0)),
             **goal_candidates(model, [0, 5], beta=3.0)}
    result = inference.compare(cands, demos, method="exact")
    ref = {n: inference.brute_force(m, demos, p).log_evidence for n, (m, p) in cands.items()}
    for n in cands:
        assert result.log_evidence[n] == pytest.approx(ref[n], abs=1e-9)
        assert result.stderr[n] == 0.0 and result.methods[n] == "exact"
    norm = _logsumexp(list(ref.values()))
    for n in cands:
        assert result.probabilities[n] == pytest.approx(math.exp(ref[n] - norm), abs=1e-12)
    assert sum(result.probabilities.values()) == pytest.approx(1.0, abs=1e-12)
    bf = result.log_bayes_factor("goal 5", "uniform")
    assert bf == pytest.approx(ref["goal 5"] - ref["uniform"], abs=1e-9) and bf.stderr == 0
    assert result.log_bayes_factor("uniform", "goal 5") == -bf
    assert result.best == "goal 5"  # the generating goal, well separated
    text = str(result)
    assert "goal 5" in text and "log BF vs best" in text and "P(m | y)" in text


def test_model_prior_shifts_the_log_odds_by_the_prior_odds(world):
    env, model, demos = world
    cands = goal_candidates(model, [0, 5], beta=3.0)
    flat = inference.compare(cands, demos, method="exact")
    tilted = inference.compare(cands, demos, method="exact",
                               model_prior={"goal 0": 0.9, "goal 5": 0.1})
    lp, lf = tilted.log_probabilities, flat.log_probabilities
    assert (lp["goal 0"] - lp["goal 5"]) - (lf["goal 0"] - lf["goal 5"]) == \
        pytest.approx(math.log(9.0), abs=1e-12)
    with pytest.raises(ModelError, match="sum to 1"):
        inference.compare(cands, demos, method="exact", model_prior={"goal 0": 1, "goal 5": 1})
    with pytest.raises(ModelError, match="every candidate"):
        inference.compare(cands, demos, method="exact", model_prior={"goal 0": 1})


def test_goal_posterior_is_per_goal_evidence_and_the_mixture_identity(world):
    env, model, demos = world
    goals = [0, 2, 5]
    post = inference.goal_posterior(model, demos, goals, beta=3.0, goal_probs=[0.2, 0.3, 0.5],
                                    method="exact")
    ref = [math.log(w) + inference.brute_force(model, demos, GoalDirected(env, g, 3.0))
           .log_evidence for w, g in zip([0.2, 0.3, 0.5], goals, strict=True)]
    norm = _logsumexp(ref)
    for g, r in zip(goals, ref, strict=True):
        assert post.probabilities[f"goal {g}"] == pytest.approx(math.exp(r - norm), abs=1e-10)
    # the evidence of the goal-marginalised prior is the p(g)-weighted mean of the goals'
    mixture = GoalDirected(env, goals, 3.0, goal_probs=[0.2, 0.3, 0.5])
    assert inference.brute_force(model, demos, mixture).log_evidence == \
        pytest.approx(norm, abs=1e-9)


def test_exact_held_out_predictive_is_the_posterior_average(world):
    env, model, demos = world
    folds = [[0, 1, 2], [3, 4, 5], [6, 7]]
    prior = Potts(env.neighbors, 1.0)
    result = inference.compare({"potts": (model, prior)}, demos, method="exact", folds=folds)
    for k, fold in enumerate(folds):
        train = demos[[b for b in range(8) if b not in fold]]
        bf = inference.brute_force(model, train, prior)
        test = model.score(demos[fold], bf.policies).sum(-1)  # (N,) log p(y_k | pi)
        expected = float(torch.logsumexp(bf.log_posterior + test, 0))
        assert result.predictive_folds["potts"][k] == pytest.approx(expected, abs=1e-9)
    assert result.predictive["potts"] == pytest.approx(sum(result.predictive_folds["potts"]))
    assert "held-out (3 folds)" in result.table()


def test_sampled_predictive_agrees_with_exact_within_its_error(world):
    env, model, demos = world
    train, test = demos[[0, 1, 2, 3, 4]], demos[[5, 6, 7]]
    value, se = predictive_log_likelihood(model, train, test, Uniform(), seed=3, n_samples=400)
    bf = inference.brute_force(model, train)
    exact = float(torch.logsumexp(bf.log_posterior + model.score(test, bf.policies).sum(-1), 0))
    assert se > 0
    assert abs(value - exact) <= 4 * se + 0.05


def test_candidate_builders(world):
    env, model, demos = world
    noise = model_variants(model, {f"p={p}": {"observation": {"p_correct": p}}
                                   for p in (0.6, 0.9)})
    assert noise["p=0.6"][0].describe()["observation"]["p_correct"] == 0.6
    slips = model_variants(model, {f"slip {s}": {"environment": {"slip": s}} for s in (0.0, 0.2)})
    assert slips["slip 0.2"][0].env.describe()["slip"] == 0.2
    with pytest.raises(ModelError, match="'p=1': .*no entry 'noise'"):
        model_variants(model, {"p=1": {"observation": {"noise": 1}}})
    result = inference.compare(noise, demos, method="exact")
    assert result.best == "p=0.9"  # the generating observation model
    both = prior_candidates(model, {"deterministic": Uniform(), "Dirichlet(1)": Dirichlet(1.0)})
    assert set(both) == {"deterministic", "Dirichlet(1)"}
    mix = mixture_candidates(env, models.NeighborNoise(env, 0.9), ks=(1, 2))
    assert mix["K=2"][0].n_policies == 2


def test_stochastic_candidates_compare_exactly_on_a_tiny_problem():
    env = models.GridWorld(1, 3, slip=0.0)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.9))
    demos = model.simulate(torch.tensor([3, 3, 2]), 3, 4, seed=0)
    result = inference.compare({"deterministic": (model, Uniform()),
                                "stochastic": (model, Dirichlet(1.0))}, demos, method="exact")
    assert all(math.isfinite(v) for v in result.log_evidence.values())
    assert sum(result.probabilities.values()) == pytest.approx(1.0)


def test_save_and_load_round_trip(world, tmp_path):
    env, model, demos = world
    result = inference.compare(goal_candidates(model, [0, 5], 3.0), demos, method="exact",
                               folds=2, seed=0)
    path = result.save(tmp_path / "cmp.json")
    back = inference.load(path).result
    assert isinstance(back, Comparison)
    assert back.log_evidence == result.log_evidence and back.folds == result.folds
    assert back.probabilities == pytest.approx(result.probabilities)
    assert back.predictive_folds == result.predictive_folds
    assert back.descriptions["goal 5"]["prior"]["goals"] == [5]


def test_plot_has_error_bars(world):
    import matplotlib

    matplotlib.use("Agg")
    env, model, demos = world
    fig = inference.compare(goal_candidates(model, [0, 5], 3.0), demos, method="exact").plot()
    assert len(fig.axes) == 2
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_errors_name_the_candidate(world):
    env, model, demos = world
    with pytest.raises(ModelError, match="non-empty mapping"):
        inference.compare({}, demos)
    with pytest.raises(ModelError, match="candidate 'x': expected a \\(model, prior\\) pair"):
        inference.compare({"x": model}, demos)
    with pytest.raises(ModelError, match="candidate 'x': the prior"):
        inference.compare({"x": (model, "potts")}, demos)
    with pytest.raises(ModelError, match="candidate 'big'"):
        inference.compare({"big": (models.PolicyRecognition(
            models.GridWorld(6, 6), models.NeighborNoise(models.GridWorld(6, 6), 0.9)), None)},
            model.simulate(torch.zeros(6, dtype=torch.long), 1, 3, seed=0), method="exact")
    with pytest.raises(KeyError, match="no candidate 'nope'"):
        inference.compare({"u": (model, None)}, demos, method="exact").log_bayes_factor("u",
                                                                                        "nope")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-200, 50), st.floats(0, 3)), min_size=2, max_size=5))
def test_probability_and_bayes_factor_identities(values):
    names = [f"m{i}" for i in range(len(values))]
    pairs = list(zip(names, values, strict=True))
    c = Comparison(names=names, log_evidence={n: v for n, (v, _) in pairs},
                   stderr={n: s for n, (_, s) in pairs},
                   methods=dict.fromkeys(names, "x"),
                   log_model_prior=dict.fromkeys(names, -math.log(len(names))))
    assert sum(c.probabilities.values()) == pytest.approx(1.0, abs=1e-9)
    a, b, d = names[0], names[1], names[-1]
    assert c.log_bayes_factor(a, b) == -c.log_bayes_factor(b, a)
    assert c.log_bayes_factor(a, b).stderr == c.log_bayes_factor(b, a).stderr
    assert c.log_bayes_factor(a, d) == pytest.approx(
        c.log_bayes_factor(a, b) + c.log_bayes_factor(b, d), abs=1e-9)
    assert c.probabilities[c.best] == max(c.probabilities.values())
    assert all(0 <= se < math.inf for se in c.probability_stderr.values())


def test_mixture_candidates_compare_exactly():
    env = models.GridWorld(1, 2, slip=0.1)
    obs = models.NeighborNoise(env, 0.9)
    cands = mixture_candidates(env, obs, ks=(1, 2))
    demos = cands["K=1"][0].simulate(torch.tensor([3, 2]), 4, 4, seed=0)
    result = inference.compare(cands, demos, method="exact")
    for name, (model, prior) in cands.items():  # (K, S) tables: 4^(K S) of them
        assert result.log_evidence[name] == pytest.approx(
            inference.brute_force(model, demos, prior).log_evidence, abs=1e-9)


def test_estimated_evidence_ranks_the_generating_goal_first(world):
    env, model, demos = world
    cands = goal_candidates(model, [0, 5], beta=3.0)
    est = inference.compare(cands, demos, method="importance", seed=0)
    exact = inference.compare(cands, demos, method="exact")
    assert est.best == exact.best == "goal 5"
    for n in cands:
        assert est.methods[n] == "importance" and est.stderr[n] > 0
        assert abs(est.log_evidence[n] - exact.log_evidence[n]) <= 3 * est.stderr[n] + 0.1
    bf = est.log_bayes_factor("goal 5", "goal 0")
    assert bf.stderr == pytest.approx(math.hypot(est.stderr["goal 5"], est.stderr["goal 0"]))
    assert "±" in est.table()

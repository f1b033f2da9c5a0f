"""The generalisation study's pure parts: metrics, tasks, the resumable cache and the report.

Oracles: the posterior state marginals of the chain engine (which states carry evidence);
the full objective ``log p(y | pi) + log p(pi)`` of every single-state change (which fits are
tie-breaks); Manhattan distances on an open grid (shortest-path actions); hand-computed
means and paired differences (the report).
"""

from __future__ import annotations

import json
import math

import pytest
import torch

import inference
import models
import pgm
from cli.experts import goal_policy
from experiments.generalisation import cache, metrics, problems, report, tasks
from experiments.generalisation.config import Study, fingerprint
from models.priors import Potts, ties

TIMINGS = ("total_seconds", "seconds", "cv_seconds")


@pytest.fixture(scope="module")
def open_grid():
    """A 5x5 grid without walls and one short trajectory: most states have no evidence."""
    env = models.GridWorld(5, 5, slip=0.15)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    expert = goal_policy(env, (4, 4))
    return env, model, expert, model.simulate(expert, 1, 5, seed=1)


def test_state_classes_follow_the_posterior_mass(open_grid):
    env, model, expert, demos = open_grid
    classes = metrics.state_classes(model, demos, expert)
    post = pgm.forward_backward(*model.potentials(demos, expert))
    # departures: posterior mass on steps that a transition follows
    mass = post.state_marginals[:, :-1].sum((0, 1))
    unvisited = ~demos.visited(env.n_states)
    assert torch.equal(classes["unvisited"], unvisited)
    assert torch.equal(classes["none"], unvisited & (mass == 0))
    assert torch.equal(classes["faint"], unvisited & (mass > 0) & (mass < 0.1))
    assert torch.equal(classes["some"], unvisited & (mass >= 0.1))
    assert classes["none"].any() and classes["faint"].any()


def test_ml_is_scored_at_chance_where_its_likelihood_is_flat(open_grid):
    env, model, expert, demos = open_grid
    classes = metrics.state_classes(model, demos, expert)
    fit = inference.em(model, demos, seed=0)
    rec = metrics.score(fit, None, expert, classes, env.n_actions)
    none = classes["none"]
    assert not fit.determined[none].any()  # zero evidence: flat likelihood
    assert rec["acc_none"] == pytest.approx(0.25) and rec["undetermined_none"] == 1.0
    # the raw number is how often the expert's action is EM's tie-break, action 0
    assert rec["raw_none"] == pytest.approx(float((expert[none] == fit.policy[none]).double()
                                                  .mean()))
    assert torch.all(fit.policy[none] == 0)
    for name, mask in classes.items():
        assert rec[f"acc_{name}"] == pytest.approx(inference.policy_accuracy(fit, expert, mask),
                                                   nan_ok=True)
        assert rec[f"n_{name}"] == int(mask.sum())


def _oracle_undetermined(model, demos, prior, policy, state=None) -> torch.Tensor:
    """States where every single-state change ties in the full log posterior."""
    S, A = model.n_states, model.n_actions
    out = torch.zeros(S, dtype=torch.bool)
    for s in range(S):
        scores = []
        for a in range(A):
            p = policy.clone()
            p[s] = a
            log_prior = prior.log_prob(p, A) if state is None else prior.log_joint(p, state, A)
            scores.append(float(model.log_likelihood(demos, p).sum()) + log_prior)
        out[s] = bool(ties(torch.tensor(scores, dtype=torch.float64)).all())
    return out


class _Fit:
    """What :func:`metrics.undetermined` reads of a fit."""

    def __init__(self, model, demos, policy, prior_state=None):
        self.policy, self.prior_state = policy, prior_state
        self.determined = ~ties(model.statistics(demos, policy).q).all(-1)


def test_potts_ties_are_found_as_the_full_objective_finds_them(open_grid):
    env, model, expert, demos = open_grid
    none = metrics.state_classes(model, demos, expert)["none"]
    inner = [s for s in none.nonzero().flatten().tolist()
             if sum(s in e for e in env.neighbors.tolist()) == 4]
    s = inner[0]
    policy = expert.clone()
    around = sorted({t for e in env.neighbors.tolist() if s in e for t in e} - {s})
    policy[around] = torch.arange(4)  # four neighbours, four actions: Potts cannot choose
    for beta in (0.0, 1.0):
        prior = Potts(env.neighbors, beta)
        fit = _Fit(model, demos, policy)
        got = metrics.undetermined(fit, prior, env.n_actions)
        assert torch.equal(got, _oracle_undetermined(model, demos, prior, policy))
        assert got[s]
    assert torch.equal(metrics.undetermined(fit, Potts(env.neighbors, 0.0), 4), ~fit.determined)
    assert 0 < int(got.sum()) < int((~fit.determined).sum())  # beta = 1 decides the others


def test_regions_ties_hold_the_latent_state_fixed(open_grid):
    env, model, expert, demos = open_grid
    prior = models.priors.Regions(env.neighbors, n_regions=2)
    fit = inference.em(model, demos, prior, seed=0, n_restarts=1, polish=False)
    got = metrics.undetermined(fit, prior, env.n_actions)
    assert torch.equal(got, _oracle_undetermined(model, demos, prior, fit.policy,
                                                 fit.prior_state))


def test_shortest_path_actions_reduce_the_manhattan_distance(open_grid):
    env, _, expert, _ = open_grid
    ok = problems.shortest_path_actions(env, (4, 4), expert)
    moves = {0: (-1, 0), 1: (1, 0), 2: (0, -1), 3: (0, 1)}
    for s in range(env.n_states):
        r, c = env.cell_of(s)
        for a, (dr, dc) in moves.items():
            r2, c2 = min(max(r + dr, 0), 4), min(max(c + dc, 0), 4)
            closer = (8 - r2 - c2) == (8 - r - c) - 1
            assert bool(ok[s, a]) == (closer if (r, c) != (4, 4) else
                                      (r2, c2) == (4, 4) or a == int(expert[s]))


TINY = Study(sizes=(4,), n_traj=(1, 2), experts=("goal",), priors=("uniform", "goal-true"),
             seeds=2, name="tiny")


def _strip(records):
    return sorted(json.dumps({k: v for k, v in r.items() if k not in TIMINGS}, sort_keys=True)
                   for r in records)


def test_an_interrupted_run_resumes_with_only_the_missing_fits(tmp_path):
    fp, path = fingerprint(), tmp_path / "tiny.jsonl"
    calls = []

    def counted(task):
        calls.append(task)
        return tasks.run_task(task)

    first = cache.run(TINY, fp, path, resume=False, workers=1, task_fn=counted)
    assert len(first) == 8 and len(calls) == 4 and not any("error" in r for r in first)
    lines = path.read_text().splitlines()
    # an interruption: the last three records lost, one line cut off, and a stale fingerprint
    stale = json.dumps({**json.loads(lines[0]), "fingerprint": "stale", "acc_all": -1})
    path.write_text("\n".join(lines[:5] + [stale, lines[5][:20]]) + "\n")
    calls.clear()
    again = cache.run(TINY, fp, path, resume=True, workers=1, task_fn=counted)
    assert sum(len(t["priors"]) for t in calls) == 3
    assert _strip(again) == _strip(first)  # seeded by the task alone: the same fits
    assert cache.plan(TINY, fp, {tasks.record_key(r) for r in again}) == []


def test_plan_skips_what_is_done_and_puts_the_biggest_first():
    study = Study(sizes=(4, 6), n_traj=(1, 3), experts=("regions",), seeds=1)
    todo = cache.plan(study, "fp", {(4, "regions", 1, 0, "uniform")})
    assert [(t["size"], t["n_traj"]) for t in todo] == [(6, 3), (6, 1), (4, 3), (4, 1)]
    assert todo[-1]["priors"] == ["potts-cv", "goal-marginal", "regions"]
    assert "goal-true" not in todo[0]["priors"]  # a region expert has no goal


def test_a_failed_fit_is_a_record_not_a_crash():
    recs = tasks.run_task({"size": 4, "expert": "goal", "n_traj": 1, "seed": 0,
                           "priors": ["no-such-prior", "uniform"], "fingerprint": "fp"})
    assert "unknown prior" in recs[0]["error"] and "error" not in recs[1]
    assert 0 <= recs[1]["acc_unvisited"] <= 1 and recs[1]["fingerprint"] == "fp"


def _record(seed, prior, acc, raw, **extra):
    rec = {"size": 4, "expert": "goal", "n_traj": 1, "seed": seed, "prior": prior,
           "n_states": 10, "n_visited": 4, "n_none": 3, "n_faint": 2, "n_some": 1,
           "acc_unvisited": acc, "raw_unvisited": raw, "undetermined_unvisited": 0.5,
           "total_seconds": 1.0 + seed}
    return {**rec, **extra}


def test_the_report_scores_and_compares_the_records():
    study = Study(sizes=(4,), n_traj=(1,), experts=("goal",), priors=("uniform", "regions"),
                  seeds=2, name="tiny")
    records = [_record(0, "uniform", 0.25, 0.6), _record(1, "uniform", 0.35, 0.4),
               _record(0, "regions", 0.5, 0.5, undetermined_unvisited=0.0),
               _record(1, "regions", 0.7, 0.7, undetermined_unvisited=0.0),
               _record(5, "regions", 0.0, 0.0),  # a seed the study does not cover
               {**_record(1, "goal-true", 0, 0), "error": "ValueError: boom"}]
    log = [{"command": "python -m experiments.generalisation", "started": "today",
            "commit": "abc", "machine": "here", "workers": 1, "minutes": 1.5,
            "new_results": 5}]
    text = report.build_report(study, records, log, "cmd", reduction="fewer seeds")
    assert "5 results" in text and "**Reduction**: fewer seeds" in text
    assert "no fixed tie-break may be scored as one" in text.lower()
    regions_row = next(line for line in text.splitlines() if line.startswith("| 1 | regions"))
    assert "| 0.600 ± 0.100 |" in regions_row and "undetermined" not in regions_row
    ml_row = next(line for line in text.splitlines() if line.startswith("| 1 | uniform (ML)"))
    assert "| 0.300 ± 0.050 |" in ml_row and "undetermined on 50%" in ml_row
    raw_row = next(line for line in text.splitlines() if line.startswith("| 4x4 | goal | 1 | 0.3"))
    assert "| 0.300 ± 0.050 | 0.500 ± 0.100 |" in raw_row  # fair beside raw
    assert "| 4x4 | goal | 1 | 0.400 ± 0.000 | 0.300 ± 0.000 | 0.200 ± 0.000 |" in text
    assert "regions (+0.300 ± 0.050 over uniform)" in text  # paired: 0.25, 0.35
    assert "## Failed fits (1)" in text and "boom" in text


def test_mean_and_standard_error():
    m, se, k = report.mean_se([1.0, 2.0, math.nan, 4.0])
    assert (m, k) == (pytest.approx(7 / 3), 3)
    assert se == pytest.approx(torch.tensor([1.0, 2.0, 4.0]).std().item() / math.sqrt(3))
    assert report.cell([0.5], total=2) == "0.500 (1)" and report.cell([], total=2) == "—"

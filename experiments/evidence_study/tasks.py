"""The study's tasks (module level, JSON in and out, for :mod:`experiments.runner`).

A *model spec* is a small dict: ``{"prior": "uniform" | "goal" | "potts" | "dirichlet", "goal",
"beta", "alpha", "p_correct"}`` on a *world* ``{"height", "width", "slip", "p_correct"}``
(NeighborNoise observations; a spec's ``p_correct`` overrides the world's).
"""

from __future__ import annotations

import math

import numpy as np
import torch

import inference
import models
from models.priors import Dirichlet, GoalDirected, Potts, Uniform

__all__ = ["build", "calibration_task", "draw_policy", "plugin_probability", "tell_task"]


def build(world: dict, spec: dict):
    """(model, prior) of a spec on a world."""
    env = models.GridWorld(world["height"], world["width"], slip=world["slip"])
    model = models.PolicyRecognition(env, models.NeighborNoise(
        env, spec.get("p_correct", world["p_correct"])))
    kind = spec.get("prior", "uniform")
    if kind == "goal":
        prior = GoalDirected(env, spec["goal"], beta=spec.get("beta", 1.0))
    elif kind == "potts":
        prior = Potts(env.neighbors, spec.get("beta", 1.0))
    elif kind == "dirichlet":
        prior = Dirichlet(spec.get("alpha", 1.0))
    else:
        prior = Uniform()
    return model, prior


def draw_policy(model, prior, rng: np.random.Generator) -> torch.Tensor:
    """A policy drawn from the prior: (S,) actions, or an (S, A) table under a Dirichlet.
    (Uniform: uniform actions; a one-goal GoalDirected: per-state softmax(beta Q); Dirichlet:
    independent rows.) Potts is not drawn here (its draws need MCMC)."""
    S, A = model.n_states, model.n_actions
    if isinstance(prior, Dirichlet):
        alpha = prior.concentration(S, A).numpy()
        return torch.from_numpy(np.stack([rng.dirichlet(a) for a in alpha]))
    if isinstance(prior, GoalDirected):
        probs = prior.log_tables[0].exp().numpy()
        return torch.tensor([rng.choice(A, p=p / p.sum()) for p in probs])
    if isinstance(prior, Uniform):
        return torch.from_numpy(rng.integers(0, A, size=S))
    raise ValueError(f"cannot draw from {prior!r}")


def plugin_probability(pair: str, world: dict, specs: list, demos) -> float:
    """The plug-in answer to P(model 0 | y) that the evidence replaces.

    * goals: ``GoalDirected([g0, g1]).hypothesis_posterior`` at the MAP-EM policy (p(g | pi_hat));
    * stochastic: BIC, ``log p(y | pi_hat) - k/2 log n`` with ``k = S (A - 1)`` free
      parameters for the stochastic table (maximum likelihood, Dirichlet(1) EM) and 0 for the
      deterministic one, n the number of steps;
    * otherwise: the maximised likelihoods' ratio (same parameter count, so BIC = ML ratio).
    """
    if pair == "goals":
        model, _ = build(world, specs[0])
        both = GoalDirected(model.env, [specs[0]["goal"], specs[1]["goal"]],
                            beta=specs[0].get("beta", 1.0))
        fit = inference.em(model, demos, both, n_restarts=3, seed=0)
        return float(both.hypothesis_posterior(fit.policy)[0])
    scores = []
    n = float(demos.lengths.sum())
    for spec in specs:
        model, prior = build(world, spec)
        stochastic = isinstance(prior, Dirichlet)
        fit = inference.em(model, demos, Dirichlet(1.0) if stochastic else None, n_restarts=3,
                           seed=0)
        k = model.n_states * (model.n_actions - 1) if stochastic else 0
        scores.append(fit.log_likelihood - 0.5 * k * math.log(n))
    return 1.0 / (1.0 + math.exp(min(700.0, scores[1] - scores[0])))


def calibration_task(pair: str, world: dict, specs: list, truth: int, seeds: list,
                     n_traj: int, length: int) -> list[dict]:
    """For each seed: draw a policy from model ``truth``'s prior, simulate ``n_traj`` x
    ``length``, and record the exact log evidence of both models, P(model 0 | y) and the
    plug-in answer."""
    torch.set_num_threads(1)
    out = []
    built = [build(world, s) for s in specs]
    for seed in seeds:
        rng = np.random.default_rng([seed, truth])
        model, prior = built[truth]
        demos = model.simulate(draw_policy(model, prior, rng), n_traj, length, seed=seed)
        result = inference.compare({str(i): b for i, b in enumerate(built)}, demos,
                                   method="exact")
        out.append({"seed": seed, "truth": truth,
                    "log_evidence": [result.log_evidence["0"], result.log_evidence["1"]],
                    "p0": result.probabilities["0"],
                    "plugin_p0": plugin_probability(pair, world, specs, demos)})
    return out


def tell_task(question: str, world: dict, specs: list, truth: dict, n_traj: int, length: int,
              seed: int, method: str = "exact") -> dict:
    """One data set of ``n_traj`` x ``length`` from the policy ``truth`` describes
    (``{"policy": [...]}`` fixed actions, or ``{"draw": spec}`` a draw from a spec's prior) and
    the log Bayes factor of ``specs[0]`` against ``specs[1]`` with its standard error."""
    torch.set_num_threads(1)
    gen_model, gen_prior = build(world, truth.get("draw", truth.get("model", {})))
    if "policy" in truth:
        policy = torch.tensor(truth["policy"])
    else:
        policy = draw_policy(gen_model, gen_prior, np.random.default_rng(seed))
    demos = gen_model.simulate(policy, n_traj, length, seed=seed)
    cands = {"a": build(world, specs[0]), "b": build(world, specs[1])}
    result = inference.compare(cands, demos, method=method, seed=seed)
    bf = result.log_bayes_factor("a", "b")
    return {"question": question, "n_traj": n_traj, "seed": seed, "log_bf": float(bf),
            "stderr": bf.stderr, "methods": [result.methods["a"], result.methods["b"]]}

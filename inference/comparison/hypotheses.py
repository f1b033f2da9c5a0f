"""Finite hypothesis sets as candidates of :func:`inference.compare` (name -> (model, prior)).

Each builder returns a ``dict`` to pass to ``compare`` (or to merge with others):

* :func:`goal_candidates`: one ``GoalDirected`` prior per candidate goal — the evidence of each
  goal gives ``p(g | y) ∝ p(g) p(y | g)`` (:func:`goal_posterior`), the Bayesian answer that
  ``GoalDirected.hypothesis_posterior`` (``p(g | pi)`` at one given policy) is not when ``pi``
  is a fitted, plug-in policy;
* :func:`model_variants`: the same model with entries of its description replaced, e.g. the
  observation noise ``{"observation": {"p_correct": 0.7}}`` or the slip ``{"env": {"slip":
  0.2}}`` on a grid of values (rebuilt through :func:`models.model_from_description`);
* :func:`prior_candidates`: one model under several priors (prior families, hyperparameters,
  deterministic ``Uniform`` against stochastic ``Dirichlet``);
* :func:`mixture_candidates`: ``MixturePolicy`` with K = 1, 2, 3 experts.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping

from models.priors import GoalDirected, Prior
from models.protocol import PolicyModel
from pgm.errors import ModelError

__all__ = ["goal_candidates", "goal_posterior", "mixture_candidates", "model_variants",
           "prior_candidates"]


def _check_model(model, who: str) -> None:
    if not isinstance(model, PolicyModel):
        raise ModelError(f"{who} needs a models.PolicyModel, got {type(model).__name__}")


def goal_candidates(model: PolicyModel, goals: Iterable[int], beta: float = 1.0,
                    gamma: float = 0.95) -> dict[str, tuple]:
    """``{"goal g": (model, GoalDirected(model.env, g, beta, gamma=gamma))}`` per goal state."""
    _check_model(model, "goal_candidates")
    env = getattr(model, "env", None)
    if env is None:
        raise ModelError(f"goal_candidates needs a model with an environment (.env) to plan "
                         f"in; {type(model).__name__} has none")
    out = {}
    for g in goals:
        prior = GoalDirected(env, g, beta=beta, gamma=gamma)
        out[f"goal {prior.goals[0]}"] = (model, prior)
    if not out:
        raise ModelError("goal_candidates needs at least one goal")
    return out


def goal_posterior(model: PolicyModel, demos, goals: Iterable[int], beta: float = 1.0, *,
                   goal_probs=None, gamma: float = 0.95, method="auto", seed=None):
    """``p(g | y) ∝ p(g) p(y | g)``, each ``p(y | g)`` the evidence of the goal's
    ``GoalDirected`` prior with the policy integrated out.

    Returns the :class:`~inference.comparison.Comparison` over the goals (names ``"goal g"``;
    ``.probabilities`` is ``p(g | y)``); ``goal_probs`` (G,) is the prior over goals (default
    uniform)."""
    from .core import compare

    goals = list(goals)
    cands = goal_candidates(model, goals, beta, gamma)
    prior = None
    if goal_probs is not None:
        probs = [float(p) for p in goal_probs]
        if len(probs) != len(cands):
            raise ModelError(f"goal_probs has {len(probs)} entries for {len(cands)} goals")
        prior = dict(zip(cands, probs, strict=True))
    return compare(cands, demos, method=method, seed=seed, model_prior=prior)


def _merge(base: dict, change: Mapping, where: str) -> dict:
    out = copy.deepcopy(base)
    for key, value in change.items():
        if key not in out:
            raise ModelError(f"{where}: the description has no entry {key!r} (it has "
                             f"{sorted(out)})")
        if isinstance(value, Mapping):
            if not isinstance(out[key], dict):
                raise ModelError(f"{where}: entry {key!r} is not a mapping to change inside")
            out[key] = _merge(out[key], value, f"{where}[{key!r}]")
        else:
            out[key] = value
    return out


def model_variants(model: PolicyModel, changes: Mapping[str, Mapping],
                   prior: Prior | None = None) -> dict[str, tuple]:
    """``{name: (model with its description changed, prior)}``: ``changes`` maps each name to
    nested replacements of entries of ``model.describe()`` (a missing entry is an error)."""
    from models.recognition import model_from_description

    _check_model(model, "model_variants")
    base = model.describe()
    out = {}
    for name, change in changes.items():
        try:
            out[name] = (model_from_description(_merge(base, change, name)), prior)
        except ModelError as exc:
            raise ModelError(f"model variant {name!r}: {exc}") from exc
    return out


def prior_candidates(model: PolicyModel, priors: Mapping[str, Prior | None]) -> dict[str, tuple]:
    """``{name: (model, prior)}``: one model under each prior."""
    _check_model(model, "prior_candidates")
    return {name: (model, prior) for name, prior in priors.items()}


def mixture_candidates(env, observation, ks: Iterable[int] = (1, 2, 3),
                       prior: Prior | None = None) -> dict[str, tuple]:
    """``{"K=k": (MixturePolicy(env, observation, k), prior)}`` for each number of experts
    (``K=1`` is the plain ``PolicyRecognition(env, observation)``)."""
    from models import MixturePolicy, PolicyRecognition

    return {f"K={k}": (PolicyRecognition(env, observation) if k == 1 else
                       MixturePolicy(env, observation, k), prior) for k in ks}

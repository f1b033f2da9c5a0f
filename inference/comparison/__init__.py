"""Bayesian model comparison: :func:`compare` (evidence, Bayes factors, posterior model
probabilities, Bayesian held-out predictive), its :class:`Comparison` result (saved and loaded
through :func:`inference.save` / :func:`inference.load`) and finite hypothesis sets as
candidates (:mod:`.hypotheses`: goals, observation noise and slip grids, prior families,
deterministic against stochastic, mixtures of K experts)."""

from . import store  # noqa: F401  (registers the "comparison" result kind)
from .core import compare, predictive_log_likelihood
from .hypotheses import (
    goal_candidates,
    goal_posterior,
    mixture_candidates,
    model_variants,
    prior_candidates,
)
from .result import Comparison, LogBayesFactor

__all__ = ["Comparison", "LogBayesFactor", "compare", "goal_candidates", "goal_posterior",
           "mixture_candidates", "model_variants", "predictive_log_likelihood",
           "prior_candidates"]

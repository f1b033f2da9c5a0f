"""Posterior samplers over policies (built on the model protocol).

:func:`sample_posterior` (:mod:`.posterior`) runs the chains and returns
:class:`PosteriorSamples`; :func:`conditional` and :func:`sweep` (:mod:`.collapsed`) are the
collapsed-Gibbs core that Chib's evidence estimator shares; :func:`rhat` and :func:`ess`
(:mod:`.diagnostics`) are ArviZ's rank-normalised diagnostics without ArviZ.
"""

from . import store  # noqa: F401  (registers the "samples" result kind)
from .clustered import adjusted_rand_index, point_partition
from .collapsed import conditional, sweep
from .diagnostics import ess, rhat
from .plots import plot_action_marginals
from .posterior import METHODS, sample_posterior
from .samples import PosteriorSamples

__all__ = ["METHODS", "PosteriorSamples", "adjusted_rand_index", "conditional", "ess",
           "plot_action_marginals", "point_partition", "rhat", "sample_posterior", "sweep"]

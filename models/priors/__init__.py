"""Priors over policies and the M-steps they imply.

A prior over deterministic policies ``pi`` (S,) is a small class with two methods:

* ``log_prob(policy, n_actions) -> float``: ``log p(pi)``;
* ``m_step(Q, current) -> (S,) policy``: ``argmax_pi sum_s Q[s, pi[s]] + log p(pi)`` (or any
  policy that does not lower that objective below ``current``'s), given the expected
  complete-data log-likelihood table ``Q`` (S, A) from the E-step.

A prior over stochastic policies (``stochastic = True``, e.g. :class:`Dirichlet`) scores (S, A)
probability tables and its ``m_step`` takes the expected action counts ``C`` (S, A) instead.
With a prior, EM is generalised EM: the log posterior ``log p(y | pi) + log p(pi)`` never
decreases. A factorised prior decouples the M-step per state; :class:`Independent` applies one
prior to each policy of a model with several. :class:`ClusteredControllers` (states sharing
Dirichlet controllers under a finite, CRP or distance-dependent CRP partition) is sampled, not
maximised (``inference.sample_posterior``).
"""

from .base import Prior, argmax_keep, ties
from .clustered import ClusteredControllers
from .components import Independent, for_table
from .dirichlet import Dirichlet
from .factorised import Categorical, Factorised, Uniform
from .goal import Boltzmann, GoalDirected
from .partitions import CRP, DistanceCRP, FinitePartition
from .potts import Potts
from .regions import Regions, RegionsCRP, RegionState

__all__ = ["CRP", "Boltzmann", "Categorical", "ClusteredControllers", "Dirichlet", "DistanceCRP",
           "Factorised", "FinitePartition", "GoalDirected", "Independent", "Potts", "Prior",
           "RegionState", "Regions", "RegionsCRP", "Uniform", "argmax_keep", "for_table", "ties"]

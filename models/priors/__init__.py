"""Priors over deterministic policies ``pi`` (S,) and the M-steps they imply.

A prior is a small class with two methods:

* ``log_prob(policy, n_actions) -> float``: ``log p(pi)``;
* ``m_step(Q, current) -> (S,) policy``: ``argmax_pi sum_s Q[s, pi[s]] + log p(pi)`` (or any
  policy that does not lower that objective below ``current``'s), given the expected
  complete-data log-likelihood table ``Q`` (S, A) from the E-step.

With a prior, EM is generalised EM: the log posterior ``log p(y | pi) + log p(pi)`` never
decreases. A factorised prior decouples the M-step per state.
"""

from .base import Prior, argmax_keep
from .factorised import Categorical, Factorised, Uniform
from .goal import Boltzmann, GoalDirected
from .potts import Potts
from .regions import Regions, RegionsCRP, RegionState

__all__ = ["Boltzmann", "Categorical", "Factorised", "GoalDirected", "Potts", "Prior",
           "RegionState", "Regions", "RegionsCRP", "Uniform", "argmax_keep"]

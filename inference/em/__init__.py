"""Expectation-maximisation for policy tables (Baum-Welch with a policy M-step).

:func:`em` fits any :class:`models.PolicyModel` (:mod:`inference.em.fit`); its pieces are the
E-step and the soft and hard phases (:mod:`inference.em.steps`), the search moves
(:mod:`inference.em.search`) and polishing (:mod:`inference.em.local`).
"""

from __future__ import annotations

from models.protocol import PolicyModel, Statistics

from .fit import em
from .result import EMResult

__all__ = ["EMResult", "em", "expected_counts"]


def expected_counts(model: PolicyModel, demos, policy, engine: str = "chain") -> Statistics:
    """The E-step statistics of ``model`` under ``policy``: ``model.statistics(demos, policy,
    engine=engine)`` (``.log_likelihood``, ``.q``, ``.action_counts``, and for the Figure 3.1
    model ``.transition_counts`` (S, K) on the successor table and ``.initial_counts`` (S,))."""
    return model.statistics(demos, policy, engine=engine)

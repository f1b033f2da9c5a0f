"""Estimators built on pgm: EM and MAP-EM, exhaustive enumeration, metrics."""

from .brute_force import BruteForceResult, brute_force
from .em import EMResult, em, expected_counts
from .metrics import policy_accuracy

__all__ = ["BruteForceResult", "EMResult", "brute_force", "em", "expected_counts",
           "policy_accuracy"]

"""Estimators built on pgm: EM and MAP-EM, exhaustive enumeration, metrics."""

from .brute_force import BruteForceResult, brute_force
from .em import EMResult, em, expected_counts
from .metrics import policy_accuracy
from .results import FitRecord, load_fit, save_fit
from .selection import (
    SelectionResult,
    cross_validate,
    fit_with_selection,
    held_out_log_likelihood,
    score_trajectories,
    trajectory_folds,
)

__all__ = ["BruteForceResult", "EMResult", "FitRecord", "SelectionResult", "brute_force",
           "cross_validate", "em", "expected_counts", "fit_with_selection",
           "held_out_log_likelihood", "load_fit", "policy_accuracy", "save_fit",
           "score_trajectories", "trajectory_folds"]

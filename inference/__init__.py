"""Estimators built on pgm through the model protocol: EM and MAP-EM, exhaustive enumeration,
hyperparameter selection, metrics, and one path to save and load every result."""

from .brute_force import BruteForceResult, brute_force
from .comparison import Comparison, compare, goal_posterior
from .em import EMResult, em, expected_counts
from .evidence import Evidence, log_evidence
from .metrics import evidence_classes, policy_accuracy
from .results import FitRecord, Loaded, load, load_fit, save, save_fit
from .samplers import PosteriorSamples, adjusted_rand_index, sample_posterior
from .selection import (
    SelectionResult,
    cross_validate,
    fit_with_selection,
    held_out_log_likelihood,
    score_trajectories,
    trajectory_folds,
)
from .vb import VBResult, vb

__all__ = ["BruteForceResult", "Comparison", "EMResult", "Evidence", "FitRecord", "Loaded",
           "PosteriorSamples", "SelectionResult", "VBResult", "adjusted_rand_index",
           "brute_force", "compare", "cross_validate", "em", "evidence_classes",
           "expected_counts", "fit_with_selection", "goal_posterior", "held_out_log_likelihood",
           "load", "load_fit", "log_evidence", "policy_accuracy", "sample_posterior", "save",
           "save_fit", "score_trajectories", "trajectory_folds", "vb"]

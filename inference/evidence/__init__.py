"""Bayesian evidence ``log p(y | model, prior)``: exact on tiny problems, else estimated with a
standard error (:func:`log_evidence`, :class:`Evidence`)."""

from .api import METHODS, log_evidence
from .result import Evidence

__all__ = ["METHODS", "Evidence", "log_evidence"]

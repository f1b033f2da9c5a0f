"""Posterior samplers over policies (built on the model protocol)."""

from .collapsed import conditional, sweep

__all__ = ["conditional", "sweep"]

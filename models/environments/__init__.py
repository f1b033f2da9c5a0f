"""Environments: controlled Markov processes (an MDP without reward) that an agent moves in.

Conventions used throughout the framework:

* ``S`` states, numbered ``0 .. S-1``; ``A`` actions, numbered ``0 .. A-1``.
* ``transitions`` has shape ``(A, S, S)`` and ``transitions[a, s, s'] = p(s' | s, a)``; it is a
  float64 ``torch.Tensor`` and every row ``transitions[a, s, :]`` sums to one.
* ``coords`` (optional) has shape ``(S, 2)``: a position for each state, e.g. ``(row, col)``.
* ``neighbors`` (optional) has shape ``(E, 2)``, int64: undirected edges ``(i, j)`` with ``i < j``
  between states that are spatially adjacent (used by smoothness priors over policies).

Three ways to get one:

* :class:`Environment` from any ``(A, S, S)`` array;
* :class:`GridWorld` for a rectangular grid with walls, slip and an optional stay action;
* :func:`from_gymnasium` for a finite gymnasium environment with a transition table ``P``
  (FrozenLake, CliffWalking, Taxi).

:meth:`Environment.describe` returns a JSON-serialisable dict and
:func:`environment_from_description` rebuilds the environment from it.

Modules: :mod:`.base` (Environment), :mod:`.grid` (GridWorld), :mod:`.gym` (from_gymnasium),
:mod:`.description` (environment_from_description).
"""

from .base import DENSE_LIMIT_BYTES, Environment
from .description import environment_from_description
from .grid import GRID_MAX_CELLS, GridWorld
from .gym import GYM_MAX_CELLS, from_gymnasium

__all__ = ["DENSE_LIMIT_BYTES", "GRID_MAX_CELLS", "GYM_MAX_CELLS", "Environment", "GridWorld",
           "environment_from_description", "from_gymnasium"]

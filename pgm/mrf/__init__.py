"""MAP labelings of a Potts Markov random field (the M-step of MAP-EM under a smoothness prior).

Every function here maximises the same energy over labelings ``pi`` in ``{0..A-1}^S``::

    F(pi) = sum_s U[s, pi_s] + beta * sum_e w_e [pi_{i_e} == pi_{j_e}]

with

* ``unary``   (S, A) float64: ``U[s, a]``, a log-potential; ``-inf`` forbids label ``a`` at state
  ``s`` (every state needs at least one finite label; NaN and ``+inf`` are rejected);
* ``edges``   (E, 2) int64: undirected state pairs ``(i_e, j_e)``, ``i_e != j_e`` (parallel edges
  add up; ``E = 0`` is allowed);
* ``weights`` (E,) float64: ``w_e >= 0``, finite;
* ``beta``    a finite float ``>= 0``.

Solvers (all pure functions: torch tensors in, an (S,) int64 tensor out, numpy/scipy inside):

* :func:`icm` -- iterated conditional modes, a local ascent (cheap, stops at a single-site
  optimum);
* :func:`alpha_expansion` -- Boykov-Veksler-Zabih expansion moves, each an exact s-t min cut
  (``scipy.sparse.csgraph.maximum_flow``); it starts from ICM's result, so it is never worse
  than :func:`icm` from the same start, and its local optimum is within a factor 2 of the
  global one for Potts energies (Boykov et al. 2001);
* :func:`max_product_bp` -- damped loopy max-product (max-sum) belief propagation, decoded by
  max-marginals and polished by ICM; exact on trees (forests), never worse than :func:`icm`
  from the same start;
* :func:`solve` dispatches on ``method``; :func:`potts_score` evaluates ``F``.

Labels with ``U = -inf`` are never chosen where a finite option exists: every solver ends with
(or is) ICM, whose first sweep moves each state off an impossible label, and expansion moves
only ever raise ``F``.
"""


from __future__ import annotations

from ..checks import TIE_RTOL  # noqa: F401  (the tie rule of the solvers, re-exported)
from .problem import METHODS, _Problem  # noqa: F401  (_Problem: the tests)
from .solvers import (
           _expansion_move,  # noqa: F401  (the tests)
           alpha_expansion,
           icm,
           max_product_bp,
           potts_score,
           solve,
)

__all__ = ["METHODS", "TIE_RTOL", "alpha_expansion", "icm", "max_product_bp", "potts_score",
           "solve"]

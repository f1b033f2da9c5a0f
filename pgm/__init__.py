"""pgm: the modelling language and exact inference for discrete chains.

The functional chain engine (:func:`forward_backward`, :func:`log_likelihood`,
:func:`expected_counts`, :func:`viterbi`, :func:`sample_paths`, each with a ``backend=``
argument: :mod:`pgm.backends`), its transition operators (:mod:`pgm.operators`: dense,
batched, :class:`TimeVarying`, :class:`RowSparse`), the evidence and transition choices
(:func:`choose_evidence`, :func:`choose_transitions`), the TraceEnum path for any Pyro model
(:mod:`pgm.enum`) and rendering of networks (:mod:`pgm.render`). ``pgm`` knows nothing about
policies.
"""

from . import backends, enum, operators, render
from .chain import (
                    Counts,
                    Posterior,
                    expected_counts,
                    forward_backward,
                    log_likelihood,
                    sample_paths,
                    viterbi,
)
from .errors import ImpossibleData, ModelError
from .evidence import SparseEvidence
from .operators import Batched, Dense, TimeVarying
from .select import choose_evidence, choose_transitions
from .sparse import RowSparse

__all__ = ["Batched", "Counts", "Dense", "ImpossibleData", "ModelError", "Posterior",
           "RowSparse", "SparseEvidence", "TimeVarying", "backends", "choose_evidence",
           "choose_transitions", "enum", "expected_counts", "forward_backward", "log_likelihood",
           "operators", "render", "sample_paths", "viterbi"]

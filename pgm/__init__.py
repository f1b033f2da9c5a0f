"""pgm: the modelling language and exact inference for discrete chains.

The functional chain engine (:func:`forward_backward`, :func:`log_likelihood`, :func:`viterbi`,
:func:`sample_paths`), the TraceEnum path for any Pyro model (:mod:`pgm.enum`) and rendering of
networks (:mod:`pgm.render`). ``pgm`` knows nothing about policies.
"""

from . import enum, render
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
from .sparse import RowSparse

__all__ = ["Counts", "ImpossibleData", "ModelError", "Posterior", "SparseEvidence", "enum",
           "expected_counts", "forward_backward", "log_likelihood", "render", "RowSparse",
           "sample_paths", "viterbi"]

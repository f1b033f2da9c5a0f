"""The numba backend: each pass over T steps is one compiled call (:mod:`pgm.kernels`), for CPU
float32/float64 tensors and the :class:`~pgm.operators.Dense`, :class:`~pgm.operators.Batched`
and :class:`~pgm.operators.Sparse` operators. Other dtypes and devices run torch's step loops
(as ``backend="auto"`` would); other operators (:class:`~pgm.operators.TimeVarying`) are a
ModelError naming the kind."""

from __future__ import annotations

from torch import Tensor

from .. import kernels
from ..operators import Batched, Dense, Sparse
from . import register
from .torch import TorchBackend

__all__ = ["NumbaBackend"]


class NumbaBackend:
    """Compiled loops (``backend="numba"``; see :mod:`pgm.backends`)."""

    name = "numba"

    @staticmethod
    def supports(trans, like) -> str | None:
        if type(trans) not in (Dense, Batched, Sparse):
            return (f"its compiled loops take dense, batched or row-sparse transitions, not "
                    f"{type(trans).__name__}")
        return None

    @staticmethod
    def evidence(like: Tensor):
        """The compiled sparse-evidence pass for tensors like ``like`` (None off CPU floats)."""
        return kernels.evidence_pass if kernels.usable(like) else None

    @staticmethod
    def forward(chain, store: bool = True) -> tuple[Tensor | None, Tensor]:
        if not kernels.usable(chain.emis):
            return TorchBackend.forward(chain, store)
        return kernels.forward(chain.init, chain.trans, chain.emis, chain.lengths, store)

    @staticmethod
    def smooth(chain, alpha: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
        """gamma and the weights w by torch's loops: the engine calls :meth:`statistics`, which
        needs no w, wherever the compiled pass applies."""
        return TorchBackend.smooth(chain, alpha, scale)

    @staticmethod
    def statistics(chain, alpha: Tensor, scale: Tensor, marginals: bool) -> tuple | None:
        if not kernels.usable(chain.emis):
            return None
        return kernels.backward_counts(chain.trans, chain.emis, scale, alpha, chain.lengths,
                                       marginals, in_place=alpha.is_contiguous())


register(NumbaBackend())

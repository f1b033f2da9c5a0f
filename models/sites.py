"""Pyro site helpers shared by the declared programs (the Figure 3.1 model and its variants).

* :func:`observe`: an observed site, masked where missing, with integer observations cast to
  the distribution's floating dtype;
* :class:`Trajectories`: padded data laid out time first, with the plate over trajectories.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import pyro
import torch
from torch import Tensor

from .demonstrations import Demonstrations

__all__ = ["ENUM", "Trajectories", "logits_or_fixed", "observe"]

ENUM = {"enumerate": "parallel"}


def observe(name: str, distribution, y: Tensor, observed: Tensor) -> None:
    """The observed site ``name``: ``y`` under ``distribution`` masked by ``observed``.

    Integer observations are cast to the floating dtype of the distribution (its mean's):
    a Poisson rate in float64 with an int64 count would otherwise evaluate ``lgamma`` in float32
    (~1e-6 nats off); categorical log-probabilities are unchanged by the cast.
    """
    if not y.is_floating_point():
        try:
            dtype = distribution.mean.dtype
        except NotImplementedError:  # a distribution without a mean: leave the values
            dtype = y.dtype
        if dtype.is_floating_point:
            y = y.to(dtype)
    pyro.sample(name, distribution.mask(observed), obs=y)


@dataclass(frozen=True)
class Trajectories:
    """Padded data of a program, time first: ``y[t]`` (B, ...) with placeholders where
    missing, ``observed[t]`` (B,), ``valid[t]`` (B,) (step t exists) and the plate over
    trajectories (none for one trajectory: Pyro cannot contract a plate of size one,
    pyro-ppl/pyro#3102, so its sites are unbatched)."""

    y: Tensor
    observed: Tensor
    valid: Tensor
    plate: object
    T: int

    @classmethod
    def of(cls, demos: Demonstrations, observation) -> Trajectories:
        y = demos.padded()
        observed = ~observation.missing(y)
        y = observation.fill_missing(y)
        B, T = y.shape[:2]
        valid = torch.arange(T) < demos.lengths[:, None]
        if B == 1:
            return cls(y[0], observed[0], valid[0], contextlib.nullcontext(), T)
        return cls(y.transpose(0, 1), observed.T, valid.T,
                   pyro.plate("trajectories", B, dim=-1), T)

    def step(self, t: int) -> Tensor:
        """(B, 1) (or (1,)): whether step t exists, for choosing a row of logits."""
        return self.valid[t, ..., None]


def logits_or_fixed(step: Tensor, logits: Tensor, fixed: Tensor) -> Tensor:
    """``logits`` where the step exists, else the ``fixed`` row (padding: probability one)."""
    return torch.where(step, logits, fixed)

"""How well a fitted policy matches the truth."""

from __future__ import annotations

import math

import torch

from pgm.errors import ModelError

__all__ = ["policy_accuracy"]


def policy_accuracy(estimated, true, states=None) -> float:
    """Fraction of states where the estimated action equals the true one.

    Args:
        estimated, true: (S,) int policies.
        states: None (all states), an (S,) bool mask, or a 1-D tensor of state indices, e.g.
            ``demos.visited(S)`` or ``~demos.visited(S)``.

    Returns:
        The accuracy in [0, 1], NaN when ``states`` selects no state.
    """
    estimated, true = torch.as_tensor(estimated), torch.as_tensor(true)
    if estimated.shape != true.shape or estimated.dim() != 1:
        raise ModelError(f"policies must both be (S,), got {tuple(estimated.shape)} and "
                         f"{tuple(true.shape)}")
    hit = estimated == true
    if states is not None:
        states = torch.as_tensor(states)
        if states.dtype == torch.bool:
            if states.shape != hit.shape:
                raise ModelError(f"state mask has shape {tuple(states.shape)}, expected "
                                 f"{tuple(hit.shape)}")
            hit = hit[states]
        else:
            if ((states < 0) | (states >= len(hit))).any():
                raise ModelError(f"state indices must lie in 0..{len(hit) - 1}")
            hit = hit[states.long()]
    return float(hit.double().mean()) if len(hit) else math.nan

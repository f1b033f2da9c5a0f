"""How well a fitted policy matches the truth, fairly where the data decide nothing.

Maximum likelihood is *undetermined* at a state whose likelihood is flat in the action (no
evidence there): the action a fit reports is a tie-break, not an estimate. Scoring it as an
estimate inflates or deflates a baseline by how the tie-break happens to line up with the truth.
:func:`policy_accuracy` therefore credits each undetermined state with the accuracy of a
uniformly random tie-break, ``1 / A`` (its expectation), when told which states those are (an
:class:`~inference.EMResult` says so itself in ``.determined``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from pgm.errors import ModelError

__all__ = ["evidence_classes", "policy_accuracy"]

#: Expected departures below this (but above zero) are *faint* evidence: the hard argmax is
#: decided by leaked posterior mass although the action marginals there are about uniform.
FAINT = 0.1


def _policy(x, what: str) -> Tensor:
    if isinstance(x, str) or not hasattr(x, "__len__"):
        raise ModelError(f"{what} must be an (S,) integer policy, got {type(x).__name__}")
    try:
        t = torch.as_tensor(x)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ModelError(f"{what} must be an (S,) integer policy ({exc})") from exc
    if t.layout != torch.strided or t.device.type == "meta":
        raise ModelError(f"{what} must be a dense CPU tensor or array, got layout {t.layout} on "
                         f"{t.device}")
    if t.dtype == torch.bool or t.is_complex():
        raise ModelError(f"{what} must hold integer actions, got dtype {t.dtype}")
    return t.detach().cpu()


def _selection(states, n: int) -> Tensor:
    """The (n,) bool mask of ``states`` (None: all; a bool mask; or state indices)."""
    if states is None:
        return torch.ones(n, dtype=torch.bool)
    states = _policy(states, "states") if not isinstance(states, Tensor) or \
        states.dtype != torch.bool else states
    if states.dtype == torch.bool:
        if states.shape != (n,):
            raise ModelError(f"state mask has shape {tuple(states.shape)}, expected ({n},)")
        return states
    if states.is_floating_point() or ((states < 0) | (states >= n)).any():
        raise ModelError(f"state indices must be integers in 0..{n - 1}")
    mask = torch.zeros(n, dtype=torch.bool)
    mask[states.long().reshape(-1)] = True
    return mask


def policy_accuracy(estimated, true, states=None, *, determined=None,
                    n_actions: int | None = None) -> float:
    """Fraction of the selected states where the estimated action equals the true one.

    Args:
        estimated: (S,) int policy, (S, A) stochastic table (credited ``pi_hat[s, true_s]``,
            the chance that it picks the true action), or an :class:`~inference.EMResult`
            (its policy, its ``determined`` mask and its model's action count).
        true: (S,) int policy.
        states: None (all states), an (S,) bool mask, or a 1-D tensor of state indices, e.g.
            ``demos.visited(S)`` or ``~demos.visited(S)``.
        determined: (S,) bool, states where the estimate is determined by the data; the others
            score ``1 / n_actions`` (the expected accuracy of a random tie-break). None: every
            state counts as determined (unless ``estimated`` is a result that says otherwise).
        n_actions: A, needed with ``determined`` for a plain policy.

    Returns:
        The accuracy in [0, 1], NaN when ``states`` selects no state.
    """
    if hasattr(estimated, "policy") and hasattr(estimated, "determined"):
        if determined is None:
            determined = estimated.determined
        model = getattr(estimated, "model", None)
        if n_actions is None and model is not None:
            n_actions = model.n_actions
        estimated = estimated.policy
    estimated, true = _policy(estimated, "estimated"), _policy(true, "true")
    if true.dim() != 1 or true.is_floating_point():
        raise ModelError(f"true must be an (S,) integer policy, got shape {tuple(true.shape)} "
                         f"and dtype {true.dtype}")
    S = len(true)
    if estimated.is_floating_point() and estimated.dim() == 2 and estimated.shape[0] == S:
        hit = estimated.double()[torch.arange(S), true.long().clamp(0, estimated.shape[1] - 1)]
    elif estimated.shape == true.shape and not estimated.is_floating_point():
        hit = (estimated == true).double()
    else:
        raise ModelError(f"policies must both be (S,) (or the estimate (S, A)), got "
                         f"{tuple(estimated.shape)} and {tuple(true.shape)}")
    if determined is not None:
        determined = _selection(torch.as_tensor(determined, dtype=torch.bool), S)
        if n_actions is None or isinstance(n_actions, bool) or int(n_actions) < 1:
            raise ModelError("n_actions (a positive int) is needed to score undetermined states "
                             "at chance")
        hit = torch.where(determined, hit, torch.tensor(1.0 / int(n_actions),
                                                        dtype=torch.float64))
    hit = hit[_selection(states, S)]
    return float(hit.mean()) if len(hit) else math.nan


def evidence_classes(departures) -> dict[str, Tensor]:
    """(S,) bool masks of the states by the evidence about their action: ``"none"`` (expected
    departures exactly 0), ``"faint"`` (above 0, below :data:`FAINT`) and ``"some"`` (the rest),
    from an (S,) tensor such as ``EMResult.departures``."""
    d = torch.as_tensor(departures, dtype=torch.float64)
    return {"none": d == 0, "faint": (d > 0) & (d < FAINT), "some": d >= FAINT}

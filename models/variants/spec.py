"""``from_spec``: a model from a short text, for command lines (``pgm fit --model mixture:2``)."""

from __future__ import annotations

from pgm.errors import ModelError

from ..environments import GridWorld
from ..recognition import PolicyRecognition
from .actions import ActionEvidence
from .dynamics import LearnedDynamics, SlipDynamics
from .mixture import MixturePolicy
from .switching import SwitchingPolicy

__all__ = ["SPECS", "from_spec"]

#: The accepted forms, with what each builds.
SPECS = {
    "policy_recognition": "the Figure 3.1 model (PolicyRecognition)",
    "mixture:K": "a mixture of K policies, weights learned (MixturePolicy)",
    "switching:M": "M policies selected by a Markov mode, switch learned (SwitchingPolicy)",
    "action_evidence": "known actions (-1: unknown) and action sensors as evidence "
                       "(ActionEvidence)",
    "learned_slip[:start]": "a grid world's slip learned with the policy, from start "
                            "(default 0.1) (LearnedDynamics with SlipDynamics)",
}


def _count(spec: str, arg: str | None) -> int:
    try:
        n = int(arg) if arg is not None else None
    except ValueError:
        n = None
    if n is None or n < 2:
        raise ModelError(f"model spec {spec!r}: the count after ':' must be an integer >= 2, "
                         f"e.g. 'mixture:2'")
    return n


def from_spec(spec: str, env, observation, initial=None):
    """The model ``spec`` names (:data:`SPECS`) on ``env`` with ``observation``.

    ``"mixture:2"`` -> ``MixturePolicy(env, observation, 2, initial=initial)``, and so on;
    ModelError listing the accepted forms for anything else.
    """
    if not isinstance(spec, str):
        raise ModelError(f"a model spec is a string such as 'mixture:2', got {spec!r:.60}")
    kind, _, arg = spec.strip().partition(":")
    arg = arg or None
    if kind == "policy_recognition" and arg is None:
        return PolicyRecognition(env, observation, initial)
    if kind == "mixture":
        return MixturePolicy(env, observation, _count(spec, arg), initial=initial)
    if kind == "switching":
        return SwitchingPolicy(env, observation, _count(spec, arg), initial=initial)
    if kind == "action_evidence" and arg is None:
        return ActionEvidence(env, observation, initial)
    if kind == "learned_slip":
        if not isinstance(env, GridWorld):
            raise ModelError(f"model spec {spec!r} learns a grid world's slip; the environment "
                             f"is a {type(env).__name__}")
        try:
            theta = None if arg is None else [float(arg)]
        except ValueError as exc:
            raise ModelError(f"model spec {spec!r}: the start after ':' must be a number in "
                             f"[0, 1)") from exc
        return LearnedDynamics(SlipDynamics(env), observation, theta, initial)
    raise ModelError(f"unknown model spec {spec!r}; accepted: "
                     + "; ".join(f"{k} ({v})" for k, v in SPECS.items()))

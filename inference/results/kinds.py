"""Result kinds: how each estimator's result becomes JSON data and back.

Every result type registers a *kind* with an ``encode(result, prior) -> dict`` and a
``decode(reader, prior, model) -> result`` (:func:`register_result`); :func:`inference.save`
and :func:`inference.load` go through this one table, so a new estimator's result saves and
loads by registering its two functions. The prior serialises its own latent state
(``prior.state_to_json`` / ``state_from_json``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pgm.errors import ModelError

from ..em import EMResult
from .codec import Reader, array, log_prob, log_probs

__all__ = ["ResultKind", "kind_of", "lookup", "register_result"]


@dataclass(frozen=True)
class ResultKind:
    """A registered result type: its class and its two codec functions."""

    name: str
    cls: type
    encode: Callable
    decode: Callable


_KINDS: dict[str, ResultKind] = {}


def register_result(name: str, cls: type, encode: Callable, decode: Callable) -> None:
    """Register a result class under ``name`` with its encoder and decoder (module docstring)."""
    _KINDS[name] = ResultKind(name, cls, encode, decode)


def kind_of(result) -> ResultKind:
    """The registered kind of ``result`` (ModelError for an unregistered type)."""
    for kind in _KINDS.values():
        if type(result) is kind.cls:
            return kind
    raise ModelError(f"cannot save a {type(result).__name__}: it is not a registered result "
                     f"kind ({sorted(_KINDS)}); register it with "
                     f"inference.results.register_result")


def lookup(name) -> ResultKind:
    if not isinstance(name, str) or name not in _KINDS:
        raise ModelError(f"unknown result kind {name!r:.60}; known kinds: {sorted(_KINDS)}")
    return _KINDS[name]


# ----------------------------------------------------------------------------- EMResult
def _encode_em(result: EMResult, prior) -> dict:
    seed = result.seed
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ModelError(f"cannot save the fit: result.seed is {seed!r}, not an integer")
    seconds = float(result.seconds)
    if not seconds >= 0 or seconds == float("inf"):
        raise ModelError(f"cannot save the fit: result.seconds is {seconds}")
    if result.prior_state is not None and prior is None:
        raise ModelError("cannot save the fit: it has a prior's latent state (prior_state) but "
                         "no prior was given; pass prior= (the prior that was fitted)")
    state = None if result.prior_state is None else prior.state_to_json(result.prior_state)
    return {
        "policy": array(result.policy),
        "log_likelihood": log_prob(result.log_likelihood, "result.log_likelihood"),
        "log_posterior": log_prob(result.log_posterior, "result.log_posterior"),
        "history": log_probs(result.history, "result.history"),
        "soft_history": log_probs(result.soft_history, "result.soft_history"),
        "restarts": log_probs(result.restarts, "result.restarts"),
        "converged": bool(result.converged),
        "n_iter": int(result.n_iter),
        "seed": seed,
        "seconds": seconds,
        "initial": array(result.initial),
        "prior_state": state,
        "departures": array(result.departures),
        "determined": array(result.determined),
        "search": str(result.search),
    }


def _state(r: Reader, prior, model):
    """The prior's latent state, read by the prior (errors name the file and the field)."""
    state = r.get("prior_state", None)
    if state is None:
        return None
    if prior is None:
        raise r.fail("prior_state", "is a latent state, but the file names no prior")
    try:
        return prior.state_from_json(state, model.n_states, model.n_actions)
    except ModelError as exc:
        raise r.fail("prior_state", f"is not a latent state of the prior ({exc})") from exc


def _decode_em(r: Reader, prior, model) -> EMResult:
    policy = r.array("policy")
    if policy is None:
        raise r.fail("policy", "is null, not the fitted policy")
    shape = (*model.policy_shape,) if not policy.is_floating_point() else \
        (*model.policy_shape, model.n_actions)
    if tuple(policy.shape) != shape:
        raise r.fail("policy", f"has shape {tuple(policy.shape)}, but the model's tables are "
                     f"{shape}")
    try:
        model.action_table(policy)
    except ModelError as exc:
        raise r.fail("policy", f"is not a policy of the model ({exc})") from exc
    seed = r.get("seed", None)
    return EMResult(
        policy=policy, log_likelihood=r.log_prob("log_likelihood"),
        log_posterior=r.log_prob("log_posterior"), history=r.log_probs("history"),
        converged=r.boolean("converged"), n_iter=r.integer("n_iter", 0),
        initial=r.array("initial", None), soft_history=r.log_probs("soft_history", []),
        restarts=r.log_probs("restarts", []), seed=None if seed is None else r.integer("seed"),
        seconds=r.number("seconds", 0.0, 0.0),
        prior_state=_state(r, prior, model),
        departures=r.array("departures", None), determined=r.array("determined", None),
        search=str(r.get("search", "em")), model=model)


def _check_objective(result: EMResult, prior, r: Reader) -> None:
    """The stored log posterior must be the log-likelihood plus the prior's log density."""
    if prior is None or result.log_likelihood == -float("inf"):
        return
    log_prior = prior.log_joint(result.policy, result.prior_state, result.model.n_actions) \
        if not result.stochastic else prior.log_prob(result.policy, result.model.n_actions)
    expected = result.log_likelihood + log_prior
    if not abs(result.log_posterior - expected) <= 1e-6 * (1 + abs(expected)):
        raise r.fail("log_posterior", f"is {result.log_posterior!r}, but log_likelihood + "
                     f"log p(policy) = {expected!r}: the fields do not belong together")


def decode_em_checked(r: Reader, prior, model) -> EMResult:
    result = _decode_em(r, prior, model)
    _check_objective(result, prior, r)
    return result


register_result("em", EMResult, _encode_em, decode_em_checked)

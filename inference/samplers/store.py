"""Saving and loading :class:`PosteriorSamples` through :func:`inference.save` / ``load``."""

from __future__ import annotations

from pgm.errors import ModelError

from ..results.codec import Reader, array
from ..results.kinds import register_result
from .samples import PosteriorSamples

__all__: list[str] = []


def _encode(result: PosteriorSamples, prior) -> dict:
    if result.seed is not None and (isinstance(result.seed, bool)
                                    or not isinstance(result.seed, int)):
        raise ModelError(f"cannot save the samples: seed is {result.seed!r}, not an integer")
    return {"policies": array(result.policies),
            "log_likelihood": array(result.log_likelihood),
            "log_prior": array(result.log_prior), "method": str(result.method),
            "conditionals": array(result.conditionals), "labels": array(result.labels),
            "seed": result.seed, "warmup": int(result.warmup), "thin": int(result.thin),
            "acceptance": None if result.acceptance is None else float(result.acceptance),
            "seconds": float(result.seconds)}


def _decode(r: Reader, prior, model) -> PosteriorSamples:
    policies = r.array("policies")
    if policies is None or policies.dim() < 3:
        raise r.fail("policies", "is not a (chains, draws, ...) array of tables")
    shape = tuple(model.policy_shape) + ((model.n_actions,) if policies.is_floating_point()
                                          else ())
    if tuple(policies.shape[2:]) != shape:
        raise r.fail("policies", f"holds tables of shape {tuple(policies.shape[2:])}, but the "
                     f"model's are {shape}")
    try:
        model.action_tables(policies.reshape(-1, *policies.shape[2:])[:1])
    except ModelError as exc:
        raise r.fail("policies", f"holds a table that is not a policy ({exc})") from exc
    C, N = policies.shape[:2]
    fields = {}
    for key in ("log_likelihood", "log_prior"):
        value = r.array(key)
        if value is None or tuple(value.shape) != (C, N):
            raise r.fail(key, f"must be a ({C}, {N}) array, one value per draw")
        fields[key] = value
    conditionals, labels = r.array("conditionals", None), r.array("labels", None)
    if conditionals is not None and tuple(conditionals.shape) != (C, *model.policy_shape,
                                                                  model.n_actions):
        raise r.fail("conditionals", f"has shape {tuple(conditionals.shape)}")
    if labels is not None and tuple(labels.shape) != (C, N, model.n_states):
        raise r.fail("labels", f"has shape {tuple(labels.shape)}")
    seed = r.get("seed", None)
    acceptance = r.get("acceptance", None)
    return PosteriorSamples(policies=policies, method=str(r.get("method")),
                            conditionals=conditionals, labels=labels,
                            seed=None if seed is None else r.integer("seed", 0),
                            warmup=r.integer("warmup", 0), thin=r.integer("thin", 1),
                            acceptance=None if acceptance is None else r.number("acceptance", 0),
                            seconds=r.number("seconds", 0.0, 0.0), **fields)


register_result("samples", PosteriorSamples, _encode, _decode)

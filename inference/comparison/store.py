"""Saving and loading :class:`Comparison` through :func:`inference.save` / ``load``."""

from __future__ import annotations

from ..results.codec import Reader, log_prob, plain
from ..results.kinds import register_result
from .result import Comparison

__all__: list[str] = []


def _numbers(values: dict | None, what: str) -> dict | None:
    if values is None:
        return None
    return {n: log_prob(v, f"{what}[{n!r}]") for n, v in values.items()}


def _encode(result: Comparison, prior) -> dict:
    return {"names": list(result.names),
            "log_evidence": _numbers(result.log_evidence, "log_evidence"),
            "stderr": plain(result.stderr, "stderr"), "methods": dict(result.methods),
            "log_model_prior": _numbers(result.log_model_prior, "log_model_prior"),
            "predictive": _numbers(result.predictive, "predictive"),
            "predictive_stderr": plain(result.predictive_stderr, "predictive_stderr"),
            "predictive_folds": None if result.predictive_folds is None else
            {n: [log_prob(v, "predictive_folds") for v in f]
             for n, f in result.predictive_folds.items()},
            "folds": result.folds, "descriptions": plain(result.descriptions, "descriptions"),
            "diagnostics": plain(result.diagnostics, "diagnostics"),
            "seconds": float(result.seconds)}


def _per_name(r: Reader, key: str, names: list, reader, optional: bool = False):
    values = r.mapping(key, None if optional else ...)
    if values is None:
        if optional:
            return None
        raise r.fail(key, "is null")
    if sorted(values) != sorted(names):
        raise r.fail(key, f"names {sorted(values)}, not the candidates {sorted(names)}")
    return {n: reader(key, values[n], n) for n in names}


def _decode(r: Reader, prior, model) -> Comparison:
    names = r.get("names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise r.fail("names", "is not a non-empty list of candidate names")

    def lp(key, v, n):
        return r.log_prob(key, v, f"entry {n!r} ")

    def se(key, v, n):
        if v is None:  # NaN or inf was written as null
            return float("nan")
        if isinstance(v, bool) or not isinstance(v, int | float) or v < 0:
            raise r.fail(key, f"entry {n!r} is {v!r}, not a standard error")
        return float(v)

    methods = _per_name(r, "methods", names, lambda k, v, n: str(v))
    folds = r.get("folds", None)
    pf = r.mapping("predictive_folds", None)
    return Comparison(
        names=names, log_evidence=_per_name(r, "log_evidence", names, lp),
        stderr=_per_name(r, "stderr", names, se), methods=methods,
        log_model_prior=_per_name(r, "log_model_prior", names, lp),
        predictive=_per_name(r, "predictive", names, lp, optional=True),
        predictive_stderr=_per_name(r, "predictive_stderr", names, se, optional=True),
        predictive_folds=None if pf is None else
        {n: [r.log_prob("predictive_folds", x) for x in v] for n, v in pf.items()},
        folds=folds, descriptions=r.mapping("descriptions", {}) or {},
        diagnostics=r.mapping("diagnostics", {}) or {}, seconds=r.number("seconds", 0.0, 0.0))


register_result("comparison", Comparison, _encode, _decode)

"""``inference.compare``: candidates ``name -> (model, prior)`` scored by their evidence.

Each candidate's evidence ``log p(y | model, prior)`` comes from :func:`inference.log_evidence`
(one independent seed each, spawned from ``seed``). With ``folds`` it also computes the
**Bayesian** held-out predictive log-likelihood over trajectories,
``log p(y_k | y_{-k}) = log E_{pi ~ p(pi | y_{-k})} p(y_k | pi)``, posterior-averaged, never at a
plug-in policy:

* where the evidence is exact, by the identity ``log p(y_k | y_{-k}) = log p(y) - log
  p(y_{-k})`` (both exact: the mean over the enumerated posterior);
* otherwise by posterior draws on the training folds (:func:`inference.sample_posterior`):
  ``log (1/N) sum_n p(y_k | pi_n)``, its Monte Carlo error from the effective sample size of
  the weights ``p(y_k | pi_n)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from models.demonstrations import Demonstrations
from models.priors import Prior, Uniform
from models.protocol import PolicyModel
from pgm.checks import integer
from pgm.errors import ModelError

from ..selection import trajectory_folds
from .result import Comparison

__all__ = ["compare", "predictive_log_likelihood"]

#: Posterior draws per chain (4 chains) for the sampled held-out predictive.
PREDICTIVE_DRAWS = 500


def _log_evidence(model, demos, prior, method, seed):
    from .. import log_evidence  # inference.evidence (imported late: a sibling package)

    return log_evidence(model, demos, prior, method=method, seed=seed)


def _check_candidates(candidates) -> dict:
    if not isinstance(candidates, Mapping) or not candidates:
        raise ModelError(f"candidates must be a non-empty mapping name -> (model, prior), got "
                         f"{type(candidates).__name__}")
    out = {}
    for name, pair in candidates.items():
        if not isinstance(name, str) or not name:
            raise ModelError(f"candidate names must be non-empty strings, got {name!r:.60}")
        if not isinstance(pair, tuple | list) or len(pair) != 2:
            raise ModelError(f"candidate {name!r}: expected a (model, prior) pair, got "
                             f"{pair!r:.80}")
        model, prior = pair
        if not isinstance(model, PolicyModel):
            raise ModelError(f"candidate {name!r}: the model must be a models.PolicyModel, got "
                             f"{type(model).__name__}")
        if prior is not None and not isinstance(prior, Prior):
            raise ModelError(f"candidate {name!r}: the prior must be a models.priors.Prior or "
                             f"None (Uniform), got {type(prior).__name__}")
        out[name] = (model, prior if prior is not None else Uniform())
    return out


def _log_model_prior(model_prior, names) -> dict[str, float]:
    if model_prior is None:
        return {n: -math.log(len(names)) for n in names}
    if not isinstance(model_prior, Mapping) or sorted(model_prior) != sorted(names):
        raise ModelError(f"model_prior must map every candidate {sorted(names)} to a "
                         f"probability, got {model_prior!r:.120}")
    weights = {}
    for n in names:
        w = model_prior[n]
        if isinstance(w, bool) or not isinstance(w, int | float) or not 0 <= w < math.inf:
            raise ModelError(f"model_prior[{n!r}] = {w!r} is not a non-negative number")
        weights[n] = float(w)
    total = sum(weights.values())
    if not total > 0 or abs(total - 1) > 1e-6:
        raise ModelError(f"model_prior must sum to 1 (it is a distribution over the "
                         f"candidates), got a sum of {total:.6g}")
    return {n: math.log(w) if w > 0 else -math.inf for n, w in weights.items()}


def _seeds(seed, n: int) -> list[int | None]:
    if seed is None:
        return [None] * n
    seed = integer(seed, "seed", 0, 2**63 - 1, hint="Pass None or a non-negative int.")
    return [int(c.generate_state(1, np.uint64)[0] >> 1) for c in np.random.SeedSequence(seed)
            .spawn(n)]


def _methods(method, names) -> dict[str, str]:
    if isinstance(method, Mapping):
        missing = sorted(set(names) - set(method))
        if missing:
            raise ModelError(f"method names no method for candidate(s) {missing}")
        return {n: method[n] for n in names}
    if not isinstance(method, str):
        raise ModelError(f"method must be a string or a mapping name -> string, got "
                         f"{method!r:.60}")
    return {n: method for n in names}


def _log_mean_exp(x: torch.Tensor) -> float:
    top = x.max()
    if not torch.isfinite(top):
        return float(top)
    return float(top + torch.log(torch.exp(x - top).mean()))


def predictive_log_likelihood(model: PolicyModel, train: Demonstrations, test: Demonstrations,
                              prior: Prior | None = None, *, seed: int | None = None,
                              n_samples: int = PREDICTIVE_DRAWS,
                              n_chains: int = 4) -> tuple[float, float]:
    """``log p(test | train) = log E_{pi ~ p(pi | train)} prod_b p(test_b | pi)`` from posterior
    draws on ``train``; returns ``(value, Monte Carlo standard error)``.

    The error is the delta-method ``sd(w) / (mean(w) sqrt(ESS))`` of the weights
    ``w_n = p(test | pi_n)`` (ESS: bulk effective sample size of the chains)."""
    from ..samplers import ess, sample_posterior

    samples = sample_posterior(model, train, prior, n_samples=n_samples, n_chains=n_chains,
                               seed=seed)
    draws = samples.draws
    log_w = model.score(test, draws).sum(-1)  # (C N,)
    value = _log_mean_exp(log_w)
    if not math.isfinite(value):
        return value, 0.0
    w = torch.exp(log_w - log_w.max()).reshape(samples.n_chains, samples.n_samples).numpy()
    n_eff = float(ess(w)) if w.std() > 0 else float(w.size)
    n_eff = w.size if not math.isfinite(n_eff) else max(n_eff, 1.0)
    return value, float(w.std(ddof=1) / w.mean() / math.sqrt(n_eff)) if w.size > 1 else 0.0


def _fold_list(folds, n: int, seed) -> list[list[int]]:
    if isinstance(folds, int) and not isinstance(folds, bool):
        if n < 2:
            raise ModelError(f"held-out predictive over trajectories needs at least 2 "
                             f"trajectories, got {n}")
        return trajectory_folds(n, folds, seed)
    if not isinstance(folds, Sequence) or not folds:
        raise ModelError(f"folds must be a number of folds (>= 2) or a list of lists of "
                         f"trajectory indices, got {folds!r:.60}")
    flat = sorted(int(i) for f in folds for i in f)
    if flat != list(range(n)):
        raise ModelError(f"folds must partition the {n} trajectories 0..{n - 1} (each once)")
    return [sorted(int(i) for i in f) for f in folds]


def _predictive(model, prior, demos, folds, exact_all, seed):
    """(per-fold values, per-fold standard errors) of one candidate."""
    values, errors = [], []
    seeds = _seeds(seed, len(folds)) if seed is not None else [None] * len(folds)
    for fold, s in zip(folds, seeds, strict=True):
        held = set(fold)
        train = demos[[b for b in range(len(demos)) if b not in held]]
        if exact_all is not None:
            ev = _log_evidence(model, train, prior, "exact", s)
            values.append(exact_all - ev.log_evidence)
            errors.append(0.0)
        else:
            v, e = predictive_log_likelihood(model, train, demos[fold], prior, seed=s)
            values.append(v)
            errors.append(e)
    return values, errors


def _total(values: list[float], errors: list[float]) -> tuple[float, float]:
    """The sum over folds and its standard error: fold-to-fold spread (``sqrt(K) sd``) and the
    Monte Carlo errors, in quadrature."""
    total, K = float(sum(values)), len(values)
    if not math.isfinite(total):
        return total, math.nan
    spread = float(np.std(values, ddof=1)) * math.sqrt(K) if K > 1 else 0.0
    return total, math.sqrt(spread ** 2 + sum(e * e for e in errors))


def compare(candidates: Mapping, demos: Demonstrations, method="auto", seed: int | None = None,
            model_prior: Mapping | None = None, folds=None, *,
            progress: bool = False) -> Comparison:
    """Score each candidate ``name -> (model, prior)`` by its evidence (module docstring).

    Args:
        candidates: name -> ``(model, prior)`` (prior None: Uniform); models may differ.
        demos: the demonstrations every candidate explains.
        method: :func:`inference.log_evidence`'s method for all, or a mapping name -> method.
        seed: None or an int; each candidate (and fold) gets its own spawned seed.
        model_prior: name -> p(m), summing to one (default uniform).
        folds: None (no held-out predictive), a number K of folds over trajectories, or the
            folds themselves (lists of trajectory indices partitioning ``range(len(demos))``).
        progress: print one line per candidate as it finishes.

    Returns:
        :class:`~inference.comparison.Comparison` (``.log_evidence``, ``.stderr``,
        ``.probabilities``, ``.log_bayes_factor(a, b)``, ``.table()``, ``.plot()``).
    """
    start = time.perf_counter()
    cands = _check_candidates(candidates)
    if not isinstance(demos, Demonstrations):
        raise ModelError(f"demos must be models.Demonstrations, got {type(demos).__name__}")
    names = list(cands)
    log_prior = _log_model_prior(model_prior, names)
    methods = _methods(method, names)
    seeds = _seeds(seed, 2 * len(names))
    fold_list = None if folds is None else _fold_list(folds, len(demos), seed)
    out = {k: {} for k in ("ev", "se", "method", "diag", "desc", "pred", "pred_se", "pred_f")}
    for i, name in enumerate(names):
        model, prior = cands[name]
        try:
            ev = _log_evidence(model, demos, prior, methods[name], seeds[2 * i])
        except ModelError as exc:
            raise type(exc)(f"candidate {name!r}: {exc}") from exc
        out["ev"][name], out["se"][name] = float(ev.log_evidence), float(ev.stderr)
        out["method"][name] = str(ev.method)
        out["diag"][name] = dict(getattr(ev, "diagnostics", None) or {})
        out["desc"][name] = {"model": model.describe(), "prior": prior.describe()}
        if fold_list is not None:
            exact = out["ev"][name] if ev.method == "exact" else None
            try:
                vals, errs = _predictive(model, prior, demos, fold_list, exact, seeds[2 * i + 1])
            except ModelError as exc:
                raise type(exc)(f"candidate {name!r}, held-out predictive: {exc}") from exc
            out["pred_f"][name] = vals
            out["pred"][name], out["pred_se"][name] = _total(vals, errs)
        if progress:
            print(f"{name}: log evidence {ev.log_evidence:.3f} ± {ev.stderr:.3f} "
                  f"({ev.method})", flush=True)
    return Comparison(names=names, log_evidence=out["ev"], stderr=out["se"],
                      methods=out["method"], log_model_prior=log_prior,
                      predictive=out["pred"] if fold_list else None,
                      predictive_stderr=out["pred_se"] if fold_list else None,
                      predictive_folds=out["pred_f"] if fold_list else None, folds=fold_list,
                      descriptions=out["desc"], diagnostics=out["diag"],
                      seconds=time.perf_counter() - start)

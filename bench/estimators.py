"""Estimator workloads: time an estimator call and measure its error against a reference.

Gibbs sweeps, evidence estimators and composed-variant E-steps are rows of this kind. An
estimator call returns an :class:`Estimate` (a value, optionally its own standard error and
extra numbers such as an effective sample size ``"ESS"``); the reference is an exact value or
a long run (with its own standard error). :class:`EstimatorWorkload` turns a problem builder,
a reference and named estimator calls into a workload function. Each estimator is a case (our
timing), with the reference as its peer (its time: peer/ours is the speed-up over the
reference) and the errors (:func:`errors`) as the row's checks:

    |error| = |value - reference|                  (max over entries for arrays)
    z = |error| / sqrt(stderr^2 + stderr_ref^2)    (RMS over entries for arrays; about 1 when
                                                    the estimator's error bars are honest)
    ESS/s = ESS / seconds                          (when the estimate reports an "ESS")

Adding one is a few small functions: the problem builder ``setup(cfg) -> (label, problem)``,
``reference(problem, cfg) -> Estimate`` and one ``(problem, cfg) -> Estimate`` per estimator
(its docstring's first line names the engine); then an entry in :data:`ESTIMATOR_WORKLOADS`
and its title in ``bench.TITLES`` / ``bench.WORKLOADS``. S1 (posterior path sampling against
exact marginals) is the first.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import torch

import pgm

from ._timing import measure
from .harness import Config, Result
from .problems import ChainProblem, gridworld


@dataclass
class Estimate:
    """An estimator's output: ``value`` (float or array), its own ``stderr`` (same shape, or
    None when it gives none) and ``extra`` numbers for the row (e.g. {"ESS": 812.0})."""

    value: Any
    stderr: Any = None
    extra: dict[str, float] = field(default_factory=dict)


def errors(est: Estimate, ref: Estimate) -> dict[str, float]:
    """The error of ``est`` against ``ref`` (see the module docstring), plus ``est.extra``."""
    value = np.asarray(est.value, dtype=np.float64)
    err = np.abs(value - np.asarray(ref.value, dtype=np.float64))
    scalar = err.ndim == 0
    out = {"|error|" if scalar else "max |error|": float(err.max())}
    if est.stderr is not None:
        var = np.asarray(est.stderr, dtype=np.float64) ** 2
        if ref.stderr is not None:
            var = var + np.asarray(ref.stderr, dtype=np.float64) ** 2
        var = np.broadcast_to(var, err.shape).reshape(-1)
        ok = var > 0
        if ok.any():
            z = err.reshape(-1)[ok] / np.sqrt(var[ok])
            out["error / stderr" if scalar else "RMS error / stderr"] = float(
                np.sqrt(np.mean(z**2)))
    return out | dict(est.extra)


def _engine(fn: Callable) -> str:
    """The first line of the estimator's docstring (of the wrapped function for a partial)."""
    fn = getattr(fn, "func", fn)
    doc = (fn.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else getattr(fn, "__name__", "estimator")


@dataclass
class EstimatorWorkload:
    """A workload of estimator rows: ``setup(cfg) -> (label, problem)``, the ``reference``
    (timed once, after ``reference_warmup`` untimed calls: 0 for a long run), and
    ``estimators(cfg)`` by row name (each timed like our engine: ``cfg.repeat`` runs after a
    warm-up; the last run's estimate is scored)."""

    name: str
    setup: Callable[[Config], tuple[str, Any]]
    reference: Callable[[Any, Config], Estimate]
    reference_label: str
    estimators: Callable[[Config], dict[str, Callable[[Any, Config], Estimate]]]
    reference_warmup: int = 0

    def __call__(self, cfg: Config) -> dict:
        label, problem = self.setup(cfg)
        r = Result(self.name, cfg, label)
        with r.phase("reference"):
            t_ref, ref = measure(lambda: self.reference(problem, cfg), 1,
                                 warmup=self.reference_warmup, budget=cfg.budget)
        r.info["reference"] = self.reference_label
        for name, fn in self.estimators(cfg).items():
            with r.phase(name):
                t, est = measure(lambda fn=fn: fn(problem, cfg), cfg.repeat, budget=cfg.budget)
            checks = errors(est, ref)
            if "ESS" in est.extra:
                checks["ESS/s"] = est.extra["ESS"] / t.seconds
            case = r.case(name, t, _engine(fn), phase=name)
            r.peer(case, f"reference: {self.reference_label}", t_ref, checks=checks,
                   phase="reference")
            r.metrics[name] = checks
        return r.data


# ------------------------------------------------------------------------------------- S1
def _s1_setup(cfg: Config) -> tuple[str, ChainProblem]:
    p = gridworld(6, 2, 50) if cfg.quick else gridworld(8, 4, 100)
    return p.label, p


def _s1_exact(p: ChainProblem, cfg: Config) -> Estimate:
    return Estimate(pgm.forward_backward(*p.potentials()).state_marginals.numpy())


def _s1_sampled(n: int, p: ChainProblem, cfg: Config) -> Estimate:
    """pgm.sample_paths (forward filtering, backward sampling): state frequencies"""
    paths = pgm.sample_paths(*p.potentials(), num_samples=n,
                             generator=torch.Generator().manual_seed(n))
    B, T, S = p.shape
    flat = (torch.arange(B * T).reshape(B, T) * S + paths.clamp(min=0)).reshape(-1)
    freq = (torch.bincount(flat, minlength=B * T * S).double() / n).reshape(B, T, S).numpy()
    return Estimate(freq, np.sqrt(freq * (1 - freq) / n))


def _s1_estimators(cfg: Config) -> dict[str, Callable[[Any, Config], Estimate]]:
    sizes = (100, 1000) if cfg.quick else (100, 1000, 4000)
    return {f"{n} posterior paths": partial(_s1_sampled, n) for n in sizes}


ESTIMATOR_WORKLOADS: dict[str, EstimatorWorkload] = {
    "S1": EstimatorWorkload("S1", _s1_setup, _s1_exact, "exact marginals (forward-backward)",
                            _s1_estimators, reference_warmup=1),
}

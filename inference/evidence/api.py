"""``inference.log_evidence``: the marginal likelihood of a model and prior, by one of several
methods, with a standard error.

Methods (``METHODS``):

* ``"exact"``: enumeration of every deterministic table (:func:`.exact.enumerate_exact`), or
  for a Dirichlet prior the count programme (:func:`.exact.dirichlet_exact`);
* ``"chib"``: Chib–Jeliazkov from collapsed Gibbs (:mod:`.chib`);
* ``"ais"``: annealed importance sampling with the exact likelihood (:mod:`.ais`);
* ``"importance"``: importance sampling from the Gibbs sampler's per-state marginals
  (:mod:`.importance`), with its ESS;
* ``"elbo"``: the variational lower bound (:func:`inference.vb`; Dirichlet only), reported as
  a bound (``diagnostics["bound"] = True``, ``stderr = 0``);
* ``"auto"``: ``"exact"`` when affordable, else ``"chib"`` and ``"ais"`` (two estimators that
  fail in different ways) combined by inverse variance, with a warning when they disagree by
  more than ``3 * sqrt(se_1^2 + se_2^2) + 0.1`` nats.

The prior density is the normalised one (:mod:`.priors`); a normaliser that was only
estimated (Potts' log Z on a large graph) sets ``normaliser_estimated`` and adds its standard
error to ``stderr``.
"""

from __future__ import annotations

import importlib
import inspect
import math
import secrets
import time
import warnings

from models.demonstrations import Demonstrations
from models.priors import Prior
from models.protocol import PolicyModel
from pgm.checks import integer
from pgm.errors import ModelError

from . import exact
from .priors import family, normaliser_status, table_prior
from .result import Evidence

__all__ = ["METHODS", "log_evidence"]

#: The methods of each prior family ("auto" aside).
METHODS = {"deterministic": ("exact", "chib", "ais", "importance"),
           "dirichlet": ("exact", "chib", "ais", "importance", "elbo")}
#: Slack (nats) added to three combined standard errors before "auto" warns of disagreement.
AGREEMENT_NATS = 0.1


def _estimator(fam: str, method: str):
    """The estimator function of a family and method: ``<module>.<family>`` (the ELBO:
    ``importance.elbo``)."""
    module = importlib.import_module(f".{'importance' if method == 'elbo' else method}",
                                     __package__)
    return getattr(module, "elbo" if method == "elbo" else fam)


def _check(model, demos, prior, method, seed) -> str:
    if not isinstance(model, PolicyModel):
        raise ModelError(f"model must implement models.PolicyModel, got {type(model).__name__}")
    if not isinstance(demos, Demonstrations):
        raise ModelError(f"demos must be models.Demonstrations, got {type(demos).__name__}")
    if prior is not None and not isinstance(prior, Prior):
        raise ModelError(f"prior must be a models.priors.Prior or None, got {prior!r:.60}")
    model.check(demos)
    if seed is not None:
        integer(seed, "seed", 0, 2**63 - 1, hint="Pass None or a non-negative int.")
    fam = family(model, table_prior(model, prior))
    allowed = ("auto", *METHODS[fam])
    if method not in allowed:
        raise ModelError(f"log_evidence has no method {method!r} for {type(model).__name__} "
                         f"with {prior!r} ({fam} policies); choose one of {allowed}")
    return fam


def _exact_affordable(model, fam, options) -> bool:
    if fam == "deterministic":
        return exact.n_tables(model) <= options.get("max_policies", exact.MAX_POLICIES)
    return False  # the count programme's size is only known by running it: tried in _run


def _accepted(fn, options: dict, strict: bool, method: str) -> dict:
    """The options ``fn`` takes; with ``strict``, ModelError naming any it does not."""
    names = [p.name for p in inspect.signature(fn).parameters.values()
             if p.kind is inspect.Parameter.KEYWORD_ONLY]
    unknown = sorted(set(options) - set(names))
    if strict and unknown:
        raise ModelError(f"log_evidence method {method!r} takes the options {names}, not "
                         f"{unknown}")
    return {k: v for k, v in options.items() if k in names}


def _run(model, demos, prior, fam, method, seed, options, strict=True):
    if method == "exact":
        if fam == "deterministic":
            fn = exact.enumerate_exact
            return (*fn(model, demos, prior, **_accepted(fn, options, strict, method)), 0.0)
        alpha = prior.concentration(model.n_states, model.n_actions)
        fn = exact.dirichlet_exact
        return (*fn(model, demos, alpha, **_accepted(fn, options, strict, method)), 0.0)
    fn = _estimator(fam, method)
    return fn(model, demos, prior, seed, **_accepted(fn, options, strict, method))


def _auto(model, demos, prior, fam, seed, options):
    if _exact_affordable(model, fam, options) or fam == "dirichlet":
        try:
            return "exact", _run(model, demos, prior, fam, "exact", seed, options, False)
        except ModelError:
            if fam == "deterministic":
                raise
    a = _run(model, demos, prior, fam, "chib", seed, options, False)
    other = (seed ^ 0x5DEECE66D) & (2**63 - 1)  # ais draws from streams apart from chib's
    b = _run(model, demos, prior, fam, "ais", other, options, False)
    se = math.hypot(a[2], b[2])
    gap = abs(a[0] - b[0])
    if not gap <= 3 * se + AGREEMENT_NATS:
        warnings.warn(f"log_evidence: chib ({a[0]:.4f} ± {a[2]:.4f}) and ais ({b[0]:.4f} ± "
                      f"{b[2]:.4f}) disagree by {gap:.3g} nats, more than 3 combined standard "
                      f"errors + {AGREEMENT_NATS} for {type(model).__name__} with {prior!r}; "
                      f"run longer chains or more temperatures", RuntimeWarning, stacklevel=3)
    wa, wb = (1 / max(a[2], 1e-12) ** 2, 1 / max(b[2], 1e-12) ** 2)
    value = (wa * a[0] + wb * b[0]) / (wa + wb)
    diag = {"chib": a[0], "chib_stderr": a[2], "ais": b[0], "ais_stderr": b[2],
            "disagreement": gap, **{f"chib_{k}": v for k, v in a[1].items()},
            **{f"ais_{k}": v for k, v in b[1].items()}}
    return "chib+ais", (value, diag, max(math.sqrt(1 / (wa + wb)), 0.0))


def log_evidence(model: PolicyModel, demos: Demonstrations, prior: Prior | None = None,
                 method: str = "auto", seed: int | None = None, **options) -> Evidence:
    """``log p(y | model, prior)``, the policy integrated out (module docstring).

    Args:
        model: a :class:`models.PolicyModel` (deterministic tables: any; Dirichlet: a model of
            one table, ``"exact"``/``"chib"``/``"importance"`` need PolicyRecognition).
        demos: the observations.
        prior: a deterministic-policy prior (None: Uniform; over (K, S) tables each policy
            gets it independently) or :class:`models.priors.Dirichlet`.
        method: ``"auto"`` or one of :data:`METHODS` of the prior's family.
        seed: None (fresh, recorded in ``diagnostics["seed"]``) or an int; the estimators
            are reproducible given it.
        options: method settings, e.g. ``max_policies`` (exact), ``n_sweeps`` / ``n_chains``
            (chib), ``n_particles`` / ``n_temperatures`` (ais), ``n_draws`` (importance).

    Returns:
        :class:`Evidence`.
    """
    fam = _check(model, demos, prior, method, seed)
    prior = table_prior(model, prior)
    seed = secrets.randbits(63) if seed is None else int(seed)
    t0 = time.perf_counter()
    if method == "auto":
        method, (value, diag, se) = _auto(model, demos, prior, fam, seed, options)
    else:
        value, diag, se = _run(model, demos, prior, fam, method, seed, options)
    estimated, norm_se = normaliser_status(prior, model.n_states, model.n_actions) \
        if fam == "deterministic" else (False, 0.0)
    diag = {**diag, "seed": seed}
    if estimated:
        diag["normaliser_stderr"] = norm_se
    return Evidence(float(value), float(math.hypot(se, norm_se)), method, diag, estimated,
                    time.perf_counter() - t0)

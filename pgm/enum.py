"""Exact inference for any Pyro model whose discrete latent sites are enumerated.

A model is any callable that declares its latent discrete sites with
``infer={"enumerate": "parallel"}`` (inside ``pyro.markov`` for chains, so the cost is linear
in time) and its data with ``obs=``. These functions run it through Pyro's TraceEnum machinery
with an empty guide, which makes the ELBO exact:

* :func:`log_likelihood`: ``log p(y) = -TraceEnum_ELBO.differentiable_loss`` (differentiable:
  the gradient of ``log p(y)`` with respect to a log potential is the expected number of times
  that potential is used, which is how EM gets its E-step from this path);
* :func:`marginals`: ``p(z | y)`` for every enumerated site (``compute_marginals``);
* :func:`map_states`: the jointly most probable assignment (``infer_discrete``, temperature 0);
* :func:`sample_states`: one exact joint posterior sample (``infer_discrete``, temperature 1).

This is the reference and teaching path: it costs about a millisecond per time step whatever
the state count. :mod:`pgm.chain` is the fast engine for chains and must agree with it.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from collections.abc import Callable

import pyro.poutine as poutine
import torch
from pyro.infer import TraceEnum_ELBO, infer_discrete
from pyro.infer.traceenum_elbo import _compute_dice_elbo
from pyro.poutine.util import site_is_subsample
from torch import Tensor

from .errors import ModelError

__all__ = ["check_enumerated", "log_likelihood", "marginals", "map_states", "sample_states",
           "stack_sites"]


def _empty_guide(*args, **kwargs) -> None:
    """The guide of an exact enumeration: every latent site is enumerated in the model."""


def _elbo(model_fn: Callable, args, kwargs, max_plate_nesting: int | None) -> TraceEnum_ELBO:
    if max_plate_nesting is None:
        max_plate_nesting = _plate_nesting(model_fn, args, kwargs)
    return TraceEnum_ELBO(max_plate_nesting=max_plate_nesting)


def _run(fn: Callable, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Found vars in model but not guide.*")
        warnings.filterwarnings("ignore", message=".*not in guide.*")
        try:
            return fn(*args, **kwargs)
        except ModelError:
            raise
        except (ValueError, RuntimeError, NotImplementedError, KeyError, IndexError) as exc:
            raise ModelError(f"TraceEnum inference failed: {exc}") from exc


def _enumerated_names(trace) -> list[str]:
    return [name for name, site in trace.nodes.items()
            if site["type"] == "sample" and not site["is_observed"]
            and site["infer"].get("enumerate") == "parallel"]


def check_enumerated(trace) -> None:
    """ModelError naming the first latent site of an enumerated model ``trace`` that is not
    enumerated: TraceEnum would sample it, and the "exact" ELBO would be a one-sample
    estimate instead of ``log p(y)``."""
    for name, site in trace.nodes.items():
        if site["type"] == "sample" and not site["is_observed"] \
                and not site_is_subsample(site) and site["infer"].get("_enumerate_dim") is None:
            raise ModelError(f"site {name!r} is latent but not enumerated: declare it with "
                             f"infer={{'enumerate': 'parallel'}} (or observe it with obs=); "
                             f"TraceEnum would sample it and not sum it out")


def _plate_nesting(model_fn: Callable, args, kwargs) -> int:
    """Deepest plate nesting of the model, read off one prior trace."""
    trace = _run(poutine.trace(model_fn).get_trace, *args, **kwargs)
    return max((len(site["cond_indep_stack"]) for site in trace.nodes.values()
                if site["type"] == "sample"), default=0)


def log_likelihood(model_fn: Callable, *args, max_plate_nesting: int | None = None,
                   **kwargs) -> Tensor:
    """Exact log marginal likelihood ``log p(y)`` (a 0-dim tensor, summed over all plates).

    The result stays attached to the autograd graph of any input that requires grad, so
    ``torch.autograd.grad(log_likelihood(...), potential)`` gives expected sufficient statistics.
    """
    elbo = _elbo(model_fn, args, kwargs, max_plate_nesting)

    def exact(*args, **kwargs) -> Tensor:
        # TraceEnum_ELBO.loss rounds to a Python float and differentiable_loss refuses inputs
        # without gradients; the dice ELBO of one trace is the exact log-likelihood either way.
        model_trace, guide_trace = next(elbo._get_traces(model_fn, _empty_guide, args, kwargs))
        check_enumerated(model_trace)
        return torch.as_tensor(_compute_dice_elbo(model_trace, guide_trace))

    return _run(exact, *args, **kwargs)


def marginals(model_fn: Callable, *args, max_plate_nesting: int | None = None,
              **kwargs) -> OrderedDict[str, Tensor]:
    """Posterior marginals ``p(z | y)`` of every enumerated site, in model order.

    Returns:
        {site name: probabilities} with the site's batch shape (e.g. (B,) for a plate over
        trajectories) plus a last axis over the site's values.
    """
    prior = _run(poutine.trace(model_fn).get_trace, *args, **kwargs)
    names = _enumerated_names(prior)
    # A site with one value has marginal 1; Pyro cannot enumerate it (its size-1 dimension
    # broadcasts away), so it is fixed at that value, which leaves every other marginal as is.
    single = {name: torch.zeros_like(prior.nodes[name]["value"]) for name in names
              if _n_values(prior.nodes[name]["fn"]) == 1}
    elbo = _elbo(model_fn, args, kwargs, max_plate_nesting)
    dists = _run(elbo.compute_marginals, poutine.condition(model_fn, data=single), _empty_guide,
                 *args, **kwargs) if len(single) < len(names) else {}
    return OrderedDict((name, dists[name].probs.detach() if name not in single else
                        torch.ones(*single[name].shape, 1, dtype=torch.float64))
                       for name in names)


def _n_values(fn) -> int | None:
    """The number of values of an enumerable distribution (None when it cannot say)."""
    try:
        return int(fn.enumerate_support(expand=False).shape[0])
    except (NotImplementedError, AttributeError):
        return None


def _discrete(model_fn: Callable, temperature: int, args, kwargs,
              max_plate_nesting: int | None) -> OrderedDict[str, Tensor]:
    nesting = _plate_nesting(model_fn, args, kwargs) if max_plate_nesting is None \
        else max_plate_nesting
    decoder = infer_discrete(model_fn, first_available_dim=-1 - nesting,
                             temperature=temperature)
    trace = _run(poutine.trace(decoder).get_trace, *args, **kwargs)
    return OrderedDict((name, trace.nodes[name]["value"].detach())
                       for name in _enumerated_names(trace))


def map_states(model_fn: Callable, *args, max_plate_nesting: int | None = None,
               **kwargs) -> OrderedDict[str, Tensor]:
    """Jointly most probable values of all enumerated sites given the data (Viterbi).

    Returns {site name: value} with each site's batch shape.
    """
    return _discrete(model_fn, 0, args, kwargs, max_plate_nesting)


def sample_states(model_fn: Callable, *args, seed: int | None = None,
                  max_plate_nesting: int | None = None, **kwargs) -> OrderedDict[str, Tensor]:
    """One exact joint posterior sample of all enumerated sites (forward filter, backward sample).

    ``seed`` makes the draw reproducible without touching the global RNG state.
    """
    with torch.random.fork_rng():
        if seed is not None:
            torch.manual_seed(seed)
        return _discrete(model_fn, 1, args, kwargs, max_plate_nesting)


def stack_sites(sites: dict[str, Tensor], prefix: str, batched: bool = True) -> Tensor:
    """Stack sites named ``{prefix}_0, {prefix}_1, ...`` along a time axis.

    ``batched``: per-step values are (B, ...) (a plate over trajectories) and the result is
    (B, T, ...); otherwise they are unbatched (...) and the result is (1, T, ...).
    """
    steps = []
    while f"{prefix}_{len(steps)}" in sites:
        steps.append(sites[f"{prefix}_{len(steps)}"])
    if not steps:
        raise ModelError(f"no sites named {prefix}_0, {prefix}_1, ... among {list(sites)[:5]}")
    return torch.stack(steps, dim=1) if batched else torch.stack(steps)[None]

"""dynamax and pomegranate as peers (``pip install '.[bench-peers]'``), as :class:`Peer` specs.

Every peer gets our numbers: the start vector, the dense transition matrix ``dense_probs()``
(rows summing to 1 in float64) and our (B, T, S) evidence ``log_obs`` as its per-step
log-likelihoods, converted outside the timed call; no end-state probabilities.

* **dynamax** (jax, float64 via ``JAX_ENABLE_X64=1``, one thread via ``XLA_FLAGS``, set by the
  worker before jax loads): ``hmm_filter`` (log-likelihood), ``hmm_smoother`` (Bayesian
  smoother, marginals), ``hmm_smoother`` and ``hmm_two_filter_smoother`` with
  ``compute_trans_probs=True`` (the summed pairwise posteriors), and ``parallel_hmm_smoother``
  (associative scan; O(T S^3) work). Each is ``jax.jit`` (of ``jax.vmap`` over trajectories when
  B > 1), timed after one untimed compile call, with ``jax.block_until_ready``.
* **pomegranate** (torch): ``DenseHMM`` and ``SparseHMM`` called with ``emissions=`` (placeholder
  Categorical distributions) and ``ends`` = 1. ``DenseHMM`` is cast with ``.double()`` (its
  ``dtype`` follows a float32 buffer, so its backward pass ran in float32). Stock ``SparseHMM``
  allocates float32 messages and edge log-probabilities; :func:`float64_sparse_hmm` makes those
  float64 at run time (pomegranate itself is not edited); the stock float32 model is a row too.
  ``forward`` + ``backward`` gives the log-likelihood and marginals; ``forward_backward`` adds
  the counts (DenseHMM materialises (B, T, S, S) for them).
"""

from __future__ import annotations

import functools
import importlib
from contextlib import contextmanager

import numpy as np
import torch

from ._timing import apply_threads
from .peer_rows import Peer, Share

#: {module: (torch threads before, after)} for each peer import that changed torch's thread
#: count (and was set back): reported in the workload's info
THREAD_RESETS: dict[str, tuple[int, int]] = {}


def _import(module: str):
    """Import a peer's module keeping this process's thread count: importing pomegranate loads
    apricot, whose numba OpenMP pool resets torch's intra-op threads to every core."""
    n = torch.get_num_threads()
    mod = importlib.import_module(module)
    after = torch.get_num_threads()
    if after != n:
        THREAD_RESETS[module] = (n, after)
        apply_threads(n)
    return mod


# ------------------------------------------------------------------------------ dynamax
_DYNAMAX = {  # name -> (module, function, keyword arguments)
    "filter": ("inference", "hmm_filter", {}),
    "smoother": ("inference", "hmm_smoother", {"compute_trans_probs": False}),
    "smoother+pairwise": ("inference", "hmm_smoother", {"compute_trans_probs": True}),
    "two-filter+pairwise": ("inference", "hmm_two_filter_smoother",
                            {"compute_trans_probs": True}),
    "parallel": ("parallel_inference", "hmm_smoother", {}),
}

#: transitions floored at this (rows renormalised) for the parallel smoother's second run
FLOOR = 1e-300


def _dynamax_prepare(which: str, share: Share):
    module, name, kwargs = _DYNAMAX[which]
    fn = getattr(_import(f"dynamax.hidden_markov_model.{module}"), name)
    import jax
    import jax.numpy as jnp

    p = share.problem
    init, P = jnp.asarray(p.init), jnp.asarray(p.dense_probs())
    L = jnp.asarray(share.log_obs.numpy())
    fn = getattr(fn, "__wrapped__", fn)  # see dynamax_flag_check: jit the plain function

    def single(i, P, L):
        return fn(i, P, L, **kwargs)
    if share.n == 1:
        run, L = jax.jit(single), L[0]
    else:
        run = jax.jit(jax.vmap(single, in_axes=(None, None, 0)))

    def call():
        return jax.block_until_ready(run(init, P, L))

    if which != "parallel":
        return call
    floored = np.asarray(p.dense_probs()) + FLOOR
    floored = jnp.asarray(floored / floored.sum(-1, keepdims=True))

    def extra(out) -> dict[str, float]:
        """The same call with no structural zeros in T: is the NaN theirs or the data's?"""
        again = jax.block_until_ready(run(init, floored, L))
        ours = float(share.ours.log_likelihood.sum())
        mine = float(np.sum(np.asarray(again.marginal_loglik)))
        return {f"rel diff (log-lik) with T + {FLOOR:g}": abs(mine - ours) / abs(ours)}

    return call, extra


def dynamax_flag_check() -> str:
    """What dynamax's own jitted ``hmm_smoother(..., compute_trans_probs=False)`` does on a
    2-state example (1.0.3: the flag is not a static argument of its ``jit``, so it raises)."""
    import jax.numpy as jnp

    hmm_smoother = _import("dynamax.hidden_markov_model").hmm_smoother
    P = jnp.array([[0.7, 0.3], [0.3, 0.7]])
    try:
        hmm_smoother(jnp.array([0.5, 0.5]), P, jnp.zeros((3, 2)), compute_trans_probs=False)
    except Exception as e:  # noqa: BLE001 - the error type is the finding
        return (f"raises {type(e).__name__}; bench jits the undecorated function "
                f"(hmm_smoother.__wrapped__) with the flag fixed")
    return "works"


def _summed_counts(out) -> np.ndarray:
    counts = np.asarray(out.trans_probs)
    return counts.sum(0) if counts.ndim == 3 else counts


def dynamax_peer(which: str) -> Peer:
    """One dynamax call (a key of ``_DYNAMAX``) as a peer."""
    module, name, kwargs = _DYNAMAX[which]
    label = f"dynamax {'parallel_' if module.startswith('parallel') else ''}{name}"
    if kwargs.get("compute_trans_probs"):
        label += " + trans_probs"
    smooth = which != "filter"
    return Peer(label, functools.partial(_dynamax_prepare, which),
                log_lik=lambda o: float(np.sum(np.asarray(o.marginal_loglik))),
                marginals=(lambda o: np.asarray(o.smoothed_probs)) if smooth else None,
                counts=_summed_counts if which in ("smoother+pairwise", "two-filter+pairwise",
                                                   "parallel") else None,
                warmup=1, package="dynamax")


# ------------------------------------------------------------------------------ pomegranate
def _float64(make, *args, dtype=None, **kwargs):
    if dtype is None or dtype == torch.float32:
        dtype = torch.float64
    return make(*args, dtype=dtype, **kwargs)


class _Float64Torch:
    """``torch`` as ``pomegranate.hmm.sparse_hmm`` sees it under :func:`float64_sparse_hmm`:
    tensors it allocates as float32 (or default dtype) are made float64; the rest is torch."""

    _MAKERS = ("full", "empty", "zeros", "ones")

    def __getattr__(self, name: str):
        value = getattr(torch, name)
        if name in self._MAKERS:
            value = functools.partial(_float64, value)
        setattr(self, name, value)  # later look-ups are plain attributes
        return value


_TORCH64 = _Float64Torch()


@contextmanager
def float64_sparse_hmm():
    """Run pomegranate's SparseHMM (construction and calls) in float64: its module's ``torch``
    is swapped for :class:`_Float64Torch` inside the block and restored after it."""
    from pomegranate.hmm import sparse_hmm

    saved = sparse_hmm.torch
    sparse_hmm.torch = _TORCH64
    try:
        yield
    finally:
        sparse_hmm.torch = saved


def pomegranate_model(share: Share, kind: str):
    """A pomegranate HMM with our start vector and transitions: ``kind`` is "dense"
    (DenseHMM), "sparse" (SparseHMM in float64) or "sparse32" (stock SparseHMM, float32)."""
    Categorical = _import("pomegranate.distributions").Categorical
    hmm = _import("pomegranate.hmm")
    p = share.problem
    S = p.init.shape[0]
    P = p.dense_probs()
    dists = [Categorical(np.full((1, 2), 0.5)) for _ in range(S)]
    ends = np.ones(S)
    if kind == "dense":
        return hmm.DenseHMM(dists, edges=P, starts=p.init, ends=ends).double()
    rows, cols = np.nonzero(P)
    edges = [(dists[i], dists[j], float(P[i, j])) for i, j in zip(rows, cols, strict=True)]
    if kind == "sparse32":
        return hmm.SparseHMM(dists, edges=edges, starts=p.init, ends=ends)
    with float64_sparse_hmm():
        return hmm.SparseHMM(dists, edges=edges, starts=p.init, ends=ends).double()


def _messages(m, emissions):
    """forward + backward: (log-likelihoods (B,), marginals (B, T, S))."""
    f = m.forward(emissions=emissions)
    b = m.backward(emissions=emissions)
    r = f + b
    return (torch.logsumexp(f[:, -1] + m.ends, dim=1),
            torch.exp(r - torch.logsumexp(r, dim=2, keepdim=True)))


def _pomegranate_prepare(kind: str, what: str, share: Share):
    m = pomegranate_model(share, kind)
    emissions = share.log_obs.contiguous()
    if what == "forward":
        def call():
            return torch.logsumexp(m.forward(emissions=emissions)[:, -1] + m.ends, dim=1)
    elif what == "messages":
        def call():
            return _messages(m, emissions)
    else:  # the model rides along with the output: the counts reader needs its edge index
        def call():
            return (*m.forward_backward(emissions=emissions), m)
    if kind != "sparse":
        return call

    def patched():
        with float64_sparse_hmm():
            return call()
    return patched


def _estep_counts(out) -> np.ndarray:
    """(S, S) summed counts from ``forward_backward``'s per-trajectory transitions: (B, S, S)
    for DenseHMM, (B, n_edges) for SparseHMM (scattered onto its edge index)."""
    t, model = out[0], out[-1]
    if t.dim() == 3:
        return t.sum(0).numpy()
    S = model.n_distributions
    counts = np.zeros((S, S))
    np.add.at(counts, (model._edge_idx_starts.numpy(), model._edge_idx_ends.numpy()),
              t.sum(0).numpy())
    return counts


_LABELS = {"dense": "DenseHMM", "sparse": "SparseHMM (float64-patched)",
           "sparse32": "SparseHMM (stock float32)"}
_WHAT = {"forward": "forward", "messages": "forward + backward",
         "estep": "forward_backward (+ counts)"}
_READERS = {  # what -> (log-likelihood, marginals, counts) readers of the call's output
    "forward": (lambda o: float(o.sum()), None, None),
    "messages": (lambda o: float(o[0].sum()), lambda o: o[1].numpy(), None),
    "estep": (lambda o: float(o[4].sum()), lambda o: torch.exp(o[1]).numpy(), _estep_counts),
}


def pomegranate_peer(kind: str, what: str) -> Peer:
    """pomegranate ``kind`` ("dense", "sparse", "sparse32") running ``what``: "forward"
    (log-likelihood), "messages" (forward + backward: marginals) or "estep"
    (``forward_backward``: marginals and counts)."""
    log_lik, marginals, counts = _READERS[what]
    return Peer(f"pomegranate {_LABELS[kind]} {_WHAT[what]}",
                functools.partial(_pomegranate_prepare, kind, what), log_lik=log_lik,
                marginals=marginals, counts=counts, package="pomegranate")

"""The support form of a Figure 3.1 chain, for the compiled samplers (:mod:`._kernels`).

For each step ``(b, t)`` only the states the observation allows are kept (``sup`` (B, T, W),
-1 padded) with their evidence scaled by the step's largest likelihood (``ev``; the log of the
scale summed per trajectory in ``shift``). A missing observation allows every state. The
transitions are the environment's successor table. Built once per (model, demos) and cached
while both live.

It applies to :class:`models.PolicyRecognition` (one policy table, the hidden chain = the
states), which is where the fast paths run; other models take the generic paths through the
model protocol (:meth:`~models.PolicyModel.score`, :func:`pgm.sample_paths`).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from models.recognition import PolicyRecognition

from ._kernels import successor_edges

__all__ = ["Support", "support_form", "supported"]

#: Support forms kept per model, then per demonstrations object (weakly).
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class Support:
    """The support form (module docstring); numpy arrays for the kernels."""

    sup: np.ndarray  # (B, T, W) int64 states allowed at each step, -1 padded
    ev: np.ndarray  # (B, T, W) float64 scaled evidence
    shift: np.ndarray  # (B,) sum over steps of the log scales
    lengths: np.ndarray  # (B,) int64
    idx: np.ndarray  # (S, K) int64 successor states
    succ: np.ndarray  # (A, S, K) float64 successor probabilities per action
    init: np.ndarray  # (S,) float64 initial distribution
    t_ptr: np.ndarray  # (S + 1,) CSR pointer of the touch lists
    t_b: np.ndarray  # trajectory of each touch
    t_lo: np.ndarray  # first step t <= L - 2 at which the state is possible
    t_hi: np.ndarray  # last such step
    eptr: np.ndarray  # (B T + 1,) CSR pointer of the edges of step (b, t) at b * T + t
    edges: np.ndarray  # (E, 3) uint32 (w, k, w'): successor k of slot w at t is slot w' at t + 1

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.sup.shape


def supported(model) -> bool:
    """Whether the compiled paths apply: a :class:`~models.PolicyRecognition` model."""
    return isinstance(model, PolicyRecognition)


def support_form(model: PolicyRecognition, demos) -> Support:
    """The (cached) support form of ``demos`` under ``model``."""
    per_model = _CACHE.setdefault(model, weakref.WeakKeyDictionary())
    if demos not in per_model:
        per_model[demos] = _build(model, demos)
    return per_model[demos]


def _build(model: PolicyRecognition, demos) -> Support:
    log_obs = model.observation_log_likelihood(demos).numpy()  # (B, T, S), 0 where missing
    B, T, S = log_obs.shape
    lengths = demos.lengths.numpy().astype(np.int64)
    valid = np.arange(T)[None, :] < lengths[:, None]
    allowed = np.isfinite(log_obs) & valid[..., None]
    W = max(1, int(allowed.sum(-1).max()))
    order = np.argsort(~allowed, axis=-1, kind="stable")[..., :W]  # allowed states first
    keep = np.take_along_axis(allowed, order, -1)
    values = np.where(keep, np.take_along_axis(log_obs, order, -1), -np.inf)
    top = np.where(valid, values.max(-1), 0.0)
    ev = np.where(keep, np.exp(values - top[..., None]), 0.0)
    sup = np.where(keep, order, -1).astype(np.int64)
    index, succ = model.env.successor_table()
    t_ptr, t_b, t_lo, t_hi = _touches(sup, lengths, S)
    idx = index.numpy().astype(np.int64)
    eptr, edges = successor_edges(sup, lengths, idx)
    return Support(sup, np.ascontiguousarray(ev), top.sum(-1), lengths, idx,
                   succ.numpy().astype(np.float64), model.initial.numpy().astype(np.float64),
                   t_ptr, t_b, t_lo, t_hi, eptr, edges)


def _touches(sup: np.ndarray, lengths: np.ndarray, S: int):
    """CSR lists per state of (trajectory, first step, last step) among steps t <= L - 2 at
    which the state is allowed: where its action can change the likelihood."""
    B, T, W = sup.shape
    inside = np.arange(T)[None, :, None] < (lengths[:, None, None] - 1)
    b, t, w = np.nonzero((sup >= 0) & inside)
    s = sup[b, t, w]
    key = s * B + b
    first = np.full(S * B, T, dtype=np.int64)
    last = np.full(S * B, -1, dtype=np.int64)
    np.minimum.at(first, key, t)
    np.maximum.at(last, key, t)
    hit = np.flatnonzero(last >= 0)
    states, trajs = np.divmod(hit, B)
    t_ptr = np.zeros(S + 1, dtype=np.int64)
    np.add.at(t_ptr, states + 1, 1)
    return np.cumsum(t_ptr), trajs.astype(np.int64), first[hit], last[hit]


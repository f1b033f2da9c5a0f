"""Cached forward-backward messages under one deterministic policy, for collapsed Gibbs.

Changing ``pi_s`` changes row ``s`` of the state chain only, and only at the steps where the
observations allow ``s``. For a trajectory whose steps ``lo..hi`` (``hi <= L - 2``) are the
first and last such steps, with filter ``alpha`` and an independently scaled backward message
``beta`` under the current policy,

    p(y | pi') / p(y | pi) = [prod_{u=lo+1}^{hi+1} c'_u / c_u] (alpha'_{hi+1} . beta_{hi+1})
                             / (alpha_{hi+1} . beta_{hi+1}),

where ``alpha'`` is the filter re-run from ``alpha_lo`` (which does not involve row ``s``) under
``pi'`` and ``beta_{hi+1}`` does not involve row ``s`` either. So the full conditional of
``pi_s`` costs O(window x W x K) per trajectory that can visit ``s`` (none for a state no
observation allows), and only an accepted change re-runs those trajectories' messages. The
result is exact: the same numbers as scoring every candidate on every trajectory.

The candidates run together, ``LANES`` at a time, over each step's edge list (transitions
between allowed states only), each filter scaled by the current policy's normalisers ``1 / c_u``
(kept as ``cinv``) and rescaled exactly when it drifts. Inside the compiled sweep an accepted
change only marks the messages it invalidates (forward after ``lo``, backward up to ``hi + 1``,
per touched trajectory); a later update recomputes what it reads, and the sweep ends with every
message current: the cache is then the same as after eager refreshes.
"""

from __future__ import annotations

import weakref

import numpy as np

from pgm.errors import ImpossibleData

from . import _kernels as K
from .support import Support, support_form

__all__ = ["MessageCache", "messages"]

_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: Beyond this fraction of changed entries a sync recomputes every trajectory.
_REBUILD = 0.25


class MessageCache:
    """Messages of one (model, demos) pair under :attr:`policy` (module docstring)."""

    def __init__(self, support: Support, n_actions: int):
        self.s = support
        B, T, W = support.shape
        self.A = n_actions
        self.alpha = np.zeros((B, T, W))
        self.beta = np.zeros((B, T, W))
        self.logc = np.zeros((B, T))
        self.cinv = np.zeros((B, T))  # exp(-logc)
        self.policy: np.ndarray | None = None
        self.rows = np.zeros(support.idx.shape)  # successor rows of the policy's chain
        self._v, self._tmp = np.empty((W, K.LANES)), np.empty((W, K.LANES))
        self._out = np.empty(n_actions)

    def rebuild(self, policy: np.ndarray) -> None:
        """Every trajectory's messages under ``policy`` (ImpossibleData if one is impossible)."""
        s = self.s
        self.policy = policy.astype(np.int64).copy()
        self.rows[:] = s.succ[self.policy, np.arange(len(self.policy))]
        for b in range(len(s.lengths)):
            if not K.forward(b, -1, int(s.lengths[b]) - 1, s.sup, s.ev, s.eptr, s.edges,
                             self.rows, s.init, self.alpha, self.logc, self.cinv):
                self.policy = None
                raise ImpossibleData(f"trajectory {b} is impossible under the policy")
            K.backward(b, int(s.lengths[b]) - 1, 0, s.sup, s.ev, s.lengths, s.eptr, s.edges,
                       self.rows, self.beta)

    def sync(self, policy: np.ndarray) -> None:
        """Bring the messages to ``policy`` (changed entries refreshed one by one, or all)."""
        if self.policy is None:
            return self.rebuild(policy)
        changed = np.flatnonzero(self.policy != policy)
        if len(changed) > _REBUILD * len(policy):
            return self.rebuild(policy)
        s = self.s
        for state in changed.tolist():
            self.policy[state] = policy[state]
            if not K.refresh(state, s.t_ptr, s.t_b, s.t_lo, s.t_hi, s.sup, s.ev, s.lengths,
                             s.eptr, s.edges, s.succ, self.policy, self.rows, s.init,
                             self.alpha, self.logc, self.cinv, self.beta):
                self.policy = None
                raise ImpossibleData("a trajectory is impossible under the policy")

    def deltas(self, state: int) -> np.ndarray:
        """(A,) ``log p(y | pi with pi_state = a) - log p(y | pi)`` (-inf: impossible)."""
        s = self.s
        K.score_entry(state, self.A, s.t_ptr, s.t_b, s.t_lo, s.t_hi, s.sup, s.ev, s.eptr,
                      s.edges, s.succ, self.policy, self.rows, self.alpha, self.logc, self.cinv,
                      self.beta, self._v, self._tmp, self._out)
        return self._out.copy()

    def log_likelihood(self) -> float:
        """``log p(y | policy)`` summed over trajectories."""
        valid = np.arange(self.logc.shape[1])[None, :] < self.s.lengths[:, None]
        return float(np.where(valid, self.logc, 0.0).sum() + self.s.shift.sum())

    def sweep(self, order: np.ndarray, u: np.ndarray, unary: np.ndarray, pairs) -> np.ndarray:
        """A compiled sweep (:func:`._kernels.compiled_sweep`); returns the (n, A) log
        conditionals of the updates."""
        s = self.s
        record = np.empty((len(order), self.A))
        K.compiled_sweep(order, u, self.A, unary, *pairs, s.t_ptr, s.t_b, s.t_lo, s.t_hi, s.sup,
                         s.ev, s.lengths, s.eptr, s.edges, s.succ, self.policy, self.rows,
                         s.init, self.alpha, self.logc, self.cinv, self.beta, record)
        return record


def messages(model, demos) -> MessageCache:
    """The message cache of (model, demos), kept while both live."""
    per_model = _CACHE.setdefault(model, weakref.WeakKeyDictionary())
    if demos not in per_model:
        per_model[demos] = MessageCache(support_form(model, demos), model.n_actions)
    return per_model[demos]

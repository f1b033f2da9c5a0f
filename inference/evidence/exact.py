"""Exact evidence on tiny problems.

Deterministic tables: ``log p(y) = logsumexp_pi [log p(y | pi) + log p(pi)]`` over all
``A^size`` tables, enumerated in lexicographic chunks and scored by the model's batched
``score`` (a running log-sum-exp, so memory stays one chunk).

Dirichlet tables (:class:`models.PolicyRecognition`): ``pi`` integrates out in closed form
given the hidden states and actions, ``p(y) = sum_{s, a} p(y, s | a) Polya(n(s, a) | alpha)``
with ``n`` the (S, A) action counts (the last action of each trajectory carries no transition,
so it sums out). A forward programme over (count table, current state) pairs sums the paths:
weights ``(M, S)`` per distinct count table, merged after every step.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pgm.errors import ModelError

from ..samplers.chains import log_polya
from .priors import log_prior_many

__all__ = ["MAX_COUNT_TABLES", "MAX_POLICIES", "dirichlet_exact", "enumerate_exact",
           "n_tables"]

#: Default budget of deterministic tables enumerated by the exact method.
MAX_POLICIES = 2**18
#: Default budget of distinct count tables the Dirichlet programme may hold at once.
MAX_COUNT_TABLES = 200_000
_CHUNK = 2048


def n_tables(model) -> int:
    """``A^size``: the number of deterministic tables of ``model.policy_shape``."""
    return model.n_actions ** math.prod(model.policy_shape)


def enumerate_exact(model, demos, prior, *, max_policies: int = MAX_POLICIES,
                    batch: int = _CHUNK) -> tuple[float, dict]:
    """(log evidence, diagnostics) by enumerating every deterministic table."""
    shape, A = model.policy_shape, model.n_actions
    size, N = math.prod(shape), n_tables(model)
    if N > max_policies:
        raise ModelError(f"exact evidence for {type(model).__name__} enumerates A^size = "
                         f"{A}^{size} = {N} tables, more than max_policies = {max_policies}; "
                         f"raise max_policies or use method='chib' or 'ais'")
    powers = A ** torch.arange(size - 1, -1, -1, dtype=torch.long)
    parts, top_joint, best = [], -math.inf, None
    for start in range(0, N, batch):
        codes = torch.arange(start, min(start + batch, N), dtype=torch.long)
        tables = ((codes[:, None] // powers) % A).reshape(-1, *shape)
        joint = model.score(demos, tables).sum(-1) + log_prior_many(prior, tables, A)
        parts.append(torch.logsumexp(joint, 0))
        m = float(joint.max())
        if m > top_joint:
            top_joint, best = m, tables[int(joint.argmax())]
    log_ev = float(torch.logsumexp(torch.stack(parts), 0))
    if not math.isfinite(log_ev):
        raise ModelError("no deterministic table gives the demonstrations non-zero probability "
                         "under this prior: the evidence is zero")
    return log_ev, {"n_policies": N, "map_log_joint": top_joint,
                    "map_policy": best.tolist()}


def _chain_parts(model, demos):
    """(T (A, S, S), init (S,), evidence (B, T, S) as probabilities, lengths) of a
    PolicyRecognition model, or ModelError."""
    env = getattr(model, "env", None)
    if env is None or not hasattr(model, "observation_log_likelihood") or \
            len(model.policy_shape) != 1:
        raise ModelError(f"exact Dirichlet evidence sums hidden paths of a "
                         f"models.PolicyRecognition model; {type(model).__name__} is not one "
                         f"(use method='ais' or 'chib')")
    ev = model.observation_log_likelihood(demos).numpy()
    return (env.transitions.numpy(), model.initial.numpy(), np.exp(ev),
            demos.lengths.numpy())


def _merge(keys: np.ndarray, weights: np.ndarray):
    keep = weights.sum(1) > 0
    keys, weights = keys[keep], weights[keep]
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    out = np.zeros((len(uniq), weights.shape[1]))
    np.add.at(out, inv.reshape(-1), weights)
    return uniq, out


def dirichlet_exact(model, demos, alpha: torch.Tensor, *,
                    max_tables: int = MAX_COUNT_TABLES) -> tuple[float, dict]:
    """(log evidence, diagnostics) under ``Dirichlet(alpha)`` by the count programme."""
    T, init, ev, lengths = _chain_parts(model, demos)
    A, S = T.shape[0], T.shape[1]
    a = alpha.numpy()
    keys = np.zeros((1, S * A), dtype=np.int32)  # count tables carried across trajectories
    mass, log_scale, peak = np.ones(1), 0.0, 1
    for b in range(len(lengths)):
        w = mass[:, None] * (init * ev[b, 0])[None]  # (M, S)
        for t in range(int(lengths[b]) - 1):
            new_keys, new_w = [], []
            for s in range(S):
                for act in range(A):
                    step = w[:, s:s + 1] * (T[act, s] * ev[b, t + 1])[None]
                    k = keys.copy()
                    k[:, s * A + act] += 1
                    new_keys.append(k)
                    new_w.append(step)
            keys, w = _merge(np.concatenate(new_keys), np.concatenate(new_w))
            if len(keys) > max_tables:
                raise ModelError(f"exact Dirichlet evidence holds {len(keys)} count tables at "
                                 f"trajectory {b}, step {t + 1}, more than max_tables = "
                                 f"{max_tables}; use method='chib' or 'ais' for this problem")
            peak = max(peak, len(keys))
            top = w.max() if w.size else 0.0
            if top <= 0:
                raise ModelError(f"trajectory {b} is impossible under every policy")
            w, log_scale = w / top, log_scale + math.log(top)
        mass = w.sum(1)
    log_terms = np.array([log_polya(k.reshape(S, A).astype(np.float64), a) for k in keys])
    log_ev = log_scale + float(np.logaddexp.reduce(log_terms + np.log(mass)))
    return log_ev, {"n_count_tables": len(keys), "peak_count_tables": peak}

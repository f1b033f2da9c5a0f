"""Brute-force reference implementations and random instances shared by the tests.

Nothing in here is a test. Everything is deliberately naive: :func:`brute_force_chain`
enumerates every state path of every trajectory (``S ** L`` paths) and works in log space with
numpy float64, so it is only meant for tiny chains (``S ** T`` up to a few thousand).

Conventions are those of :mod:`pgm.chain`: ``s_1 ~ init``, ``y_1`` is emitted by ``s_1`` (no
transition before the first observation), no end-state potential, and every entry of
``log_obs`` at or past a trajectory's length is ignored.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

__all__ = ["BruteForce", "brute_force_chain", "path_log_weight", "random_chain",
           "tiny_moves_chain", "torch_log_forward"]

NEG_INF = -np.inf


@dataclass(frozen=True)
class BruteForce:
    """Exact summaries of a batch of chains, by enumeration.

    Attributes:
        log_likelihood: (B,) log p(y_b) (log of the sum of all path weights).
        state_marginals: (B, T, S) p(s_t = s | y_b), zero past each length.
        transition_counts: (S, S) sum over b and t < L_b - 1 of p(s_t = i, s_{t+1} = j | y_b).
        initial_counts: (S,) sum over b of p(s_1 = s | y_b).
        viterbi_paths: (B, T) int64, one most probable path (lowest lexicographic among ties),
            -1 past each length.
        viterbi_log_joint: (B,) max over paths of log p(s, y_b).
        viterbi_unique: (B,) bool, whether the best path beats the runner-up by more than
            ``1e-7`` nats (only then is comparing paths meaningful).
        path_probs: list of B dicts ``{path tuple (length L_b): p(path | y_b)}`` holding only
            the paths of positive posterior probability.
    """

    log_likelihood: np.ndarray
    state_marginals: np.ndarray
    transition_counts: np.ndarray
    initial_counts: np.ndarray
    viterbi_paths: np.ndarray
    viterbi_log_joint: np.ndarray
    viterbi_unique: np.ndarray
    path_probs: list[dict[tuple[int, ...], float]]


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _broadcast(log_init, log_trans, log_obs, lengths):
    """numpy float64 (B, S), (B, S, S), (B, T, S) and int (B,) versions of the inputs."""
    log_obs = _to_numpy(log_obs)
    B, T, S = log_obs.shape
    log_init = _to_numpy(log_init)
    if log_init.ndim == 1:
        log_init = np.broadcast_to(log_init, (B, S))
    log_trans = _to_numpy(log_trans)
    if log_trans.ndim == 2:
        log_trans = np.broadcast_to(log_trans, (B, S, S))
    if lengths is None:
        lengths = np.full(B, T, dtype=np.int64)
    else:
        if hasattr(lengths, "detach"):
            lengths = lengths.detach().cpu().numpy()
        lengths = np.asarray(lengths, dtype=np.int64)
    assert log_init.shape == (B, S) and log_trans.shape == (B, S, S) and lengths.shape == (B,)
    return log_init, log_trans, log_obs, lengths


def _all_paths(S: int, L: int) -> np.ndarray:
    """(S ** L, L) int array of every state path, in lexicographic order."""
    return np.array(list(itertools.product(range(S), repeat=L)), dtype=np.int64).reshape(-1, L)


def _path_log_weights(paths, log_init_b, log_trans_b, log_obs_b) -> np.ndarray:
    """log p(s, y) of each row of ``paths`` (N, L) for one trajectory."""
    L = paths.shape[1]
    with np.errstate(invalid="ignore"):  # -inf + -inf is fine, never +inf here
        lw = log_init_b[paths[:, 0]].copy()
        for t in range(L):
            lw = lw + log_obs_b[t, paths[:, t]]
            if t + 1 < L:
                lw = lw + log_trans_b[paths[:, t], paths[:, t + 1]]
    return lw


def path_log_weight(log_init, log_trans, log_obs, lengths, b: int, path) -> float:
    """log p(s = path, y_b) of one path of trajectory ``b`` (entries past the length ignored)."""
    log_init, log_trans, log_obs, lengths = _broadcast(log_init, log_trans, log_obs, lengths)
    L = int(lengths[b])
    path = np.asarray([int(s) for s in list(path)[:L]], dtype=np.int64)[None, :]
    return float(_path_log_weights(path, log_init[b], log_trans[b], log_obs[b])[0])


def brute_force_chain(log_init, log_trans, log_obs, lengths=None) -> BruteForce:
    """Exact posterior summaries by enumerating every path of each trajectory separately.

    Arguments are as in :func:`pgm.forward_backward` (torch tensors or numpy arrays; ``log_init``
    (S,) or (B, S), ``log_trans`` (S, S) or (B, S, S), ``log_obs`` (B, T, S), ``lengths`` (B,)).
    Raises ``ValueError`` if some trajectory has zero likelihood.
    """
    log_init, log_trans, log_obs, lengths = _broadcast(log_init, log_trans, log_obs, lengths)
    B, T, S = log_obs.shape
    assert S ** int(lengths.max()) <= 200_000, "brute force is for tiny chains only"
    loglik = np.zeros(B)
    marg = np.zeros((B, T, S))
    counts = np.zeros((S, S))
    init_counts = np.zeros(S)
    vpaths = np.full((B, T), -1, dtype=np.int64)
    vlog = np.zeros(B)
    vunique = np.zeros(B, dtype=bool)
    dists: list[dict[tuple[int, ...], float]] = []
    for b in range(B):
        L = int(lengths[b])
        paths = _all_paths(S, L)
        lw = _path_log_weights(paths, log_init[b], log_trans[b], log_obs[b])
        top = lw.max()
        if not np.isfinite(top):
            raise ValueError(f"brute force: trajectory {b} is impossible")
        w = np.exp(lw - top)
        z = w.sum()
        loglik[b] = top + np.log(z)
        p = w / z
        for t in range(L):
            marg[b, t] = np.bincount(paths[:, t], weights=p, minlength=S)
        for t in range(L - 1):
            counts += np.bincount(paths[:, t] * S + paths[:, t + 1], weights=p,
                                  minlength=S * S).reshape(S, S)
        init_counts += marg[b, 0]
        best = int(np.argmax(lw))  # first maximum = lexicographically lowest path
        vpaths[b, :L] = paths[best]
        vlog[b] = lw[best]
        others = np.delete(lw, best)
        vunique[b] = others.size == 0 or bool(others.max() < top - 1e-7)
        dists.append({tuple(int(s) for s in paths[i]): float(p[i]) for i in np.nonzero(p > 0)[0]})
    return BruteForce(log_likelihood=loglik, state_marginals=marg, transition_counts=counts,
                      initial_counts=init_counts, viterbi_paths=vpaths, viterbi_log_joint=vlog,
                      viterbi_unique=vunique, path_probs=dists)


def torch_log_forward(log_init, log_trans, log_obs, lengths=None):
    """log p(y_b) (B,) by a plain log-space forward pass in torch (differentiable).

    Meant for autograd identities (d log p / d log_trans = expected transition counts, etc.).
    ``-inf`` entries are clamped to ``-1e5`` so that gradients stay finite (exp(-1e5) is exactly
    zero in float64, so values and gradients are unaffected for the instances used in the tests).
    """
    import torch

    B, T, S = log_obs.shape
    if lengths is None:
        lengths = torch.full((B,), T, dtype=torch.long)
    lengths = torch.as_tensor(lengths)
    log_init = log_init.clamp(min=-1e5).expand(B, S)
    log_trans = log_trans.clamp(min=-1e5).expand(B, S, S)
    log_obs = log_obs.clamp(min=-1e5)
    alpha = log_init + log_obs[:, 0]
    for t in range(1, T):
        new = torch.logsumexp(alpha[:, :, None] + log_trans, dim=1) + log_obs[:, t]
        alpha = torch.where((t < lengths)[:, None], new, alpha)
    return torch.logsumexp(alpha, dim=-1)


def _dirichlet_rows(rng: np.random.Generator, n: int, S: int, zero_mask=None) -> np.ndarray:
    """(n, S) rows of Dirichlet(1/2) probabilities with exact zeros where ``zero_mask``."""
    p = rng.dirichlet(np.full(S, 0.5), size=n)
    p = np.maximum(p, 1e-12)  # tiny Dirichlet(1/2) draws: keep them strictly positive
    if zero_mask is not None:
        p = np.where(zero_mask, 0.0, p)
    return p / p.sum(-1, keepdims=True)


def random_chain(rng: np.random.Generator, B: int, T: int, S: int, *, batched_trans: bool = False,
                 sparse: bool = False, mixed_lengths: bool = True, batched_init: bool = False,
                 missing: float = 0.0, neg_inf_obs: float = 0.2, padding: str = "garbage"):
    """Random, always-possible chain potentials (normalised init and transitions).

    A random witness path per trajectory is drawn first and kept possible (its initial state,
    transitions and observations are never zeroed), so no sequence is impossible.

    Args:
        rng: numpy random generator.
        B, T, S: trajectories, padded length, states.
        batched_trans: (B, S, S) transitions instead of (S, S).
        sparse: put exact zeros in the transition matrix (about 40% of the entries) and in the
            initial distribution.
        mixed_lengths: lengths uniform in 1..T (else all T).
        batched_init: (B, S) initial distribution instead of (S,).
        missing: probability that a step's ``log_obs`` row is all zeros (missing observation).
        neg_inf_obs: probability of a ``-inf`` entry in ``log_obs`` (off the witness path).
        padding: what to put past each length in ``log_obs``: "garbage" (random values and
            whole rows of -inf, which the engine must ignore) or "zeros".

    Returns:
        ``(log_init, log_trans, log_obs, lengths)`` as torch float64 / int64 tensors.
    """
    import torch

    if mixed_lengths:
        lengths = rng.integers(1, T + 1, size=B)
    else:
        lengths = np.full(B, T)
    witness = rng.integers(0, S, size=(B, T))

    nt = B if batched_trans else 1
    zero = None
    if sparse and S > 1:
        zero = rng.random((nt, S, S)) < 0.4
        keep = rng.integers(0, S, size=(nt, S))  # keep one entry per row
        zero[np.arange(nt)[:, None], np.arange(S)[None, :], keep] = False
        for b in range(B):
            k = b if batched_trans else 0
            for t in range(int(lengths[b]) - 1):
                zero[k, witness[b, t], witness[b, t + 1]] = False
    trans = _dirichlet_rows(rng, nt * S, S, None if zero is None else zero.reshape(nt * S, S))
    trans = trans.reshape(nt, S, S)
    if not batched_trans:
        trans = trans[0]

    ni = B if batched_init else 1
    izero = None
    if sparse and S > 1:
        izero = rng.random((ni, S)) < 0.4
        if batched_init:
            izero[np.arange(B), witness[:, 0]] = False
        else:
            izero[0, witness[:, 0]] = False
    init = _dirichlet_rows(rng, ni, S, izero)
    if not batched_init:
        init = init[0]

    log_obs = rng.normal(0.0, 2.0, size=(B, T, S)) - 1.0
    ninf = rng.random((B, T, S)) < neg_inf_obs
    ninf[np.arange(B)[:, None], np.arange(T)[None, :], witness] = False
    log_obs[ninf] = NEG_INF
    if missing > 0:
        log_obs[rng.random((B, T)) < missing] = 0.0
    past = np.arange(T)[None, :] >= lengths[:, None]
    if padding == "zeros":
        log_obs[past] = 0.0
    else:
        garbage = rng.normal(0.0, 50.0, size=(B, T, S))
        garbage[rng.random((B, T)) < 0.5] = NEG_INF
        log_obs = np.where(past[..., None], garbage, log_obs)

    with np.errstate(divide="ignore"):
        log_init, log_trans = np.log(init), np.log(trans)
    f64 = torch.float64
    return (torch.tensor(log_init, dtype=f64), torch.tensor(log_trans, dtype=f64),
            torch.tensor(log_obs, dtype=f64), torch.tensor(lengths, dtype=torch.long))


def tiny_moves_chain(gap: float):
    """A chain whose moves 1 -> 1 and 1 -> 2 have probabilities e^-gap and e^-2 gap (found by
    the fuzzer at gap = 355): every step normaliser is ~e^-gap, well inside float range, but
    the scaled pairwise weight of 1 -> 2, ~1 / (c_t c_t+1), reaches 1e308 and beyond while its
    pair marginal is 1/2. Returns (log_init (3,), log_trans (3, 3), log_obs (3, 4, 3)) with
    log_obs 0 on the allowed states and -inf elsewhere."""
    import torch

    f64 = torch.float64
    allowed = [[[1], [1], [1, 2], [1, 2]], [[0, 1, 2], [0, 1, 2], [1, 2], [0, 1]],
               [[0, 1], [1], [0, 1, 2], [1, 2]]]
    log_obs = torch.full((3, 4, 3), NEG_INF, dtype=f64)
    for b, steps in enumerate(allowed):
        for t, states in enumerate(steps):
            log_obs[b, t, states] = 0.0
    log_trans = torch.tensor([[0.0, 0.0, NEG_INF], [NEG_INF, -gap, -2 * gap],
                              [0.0, 0.0, NEG_INF]], dtype=f64)
    return torch.zeros(3, dtype=f64), log_trans, log_obs

"""Inputs of the workloads: one problem feeds our engine and every peer the same numbers.

A :class:`ChainProblem` holds the chain potentials (initial, evidence) and, per engine variant,
the transitions our engine takes, plus the discrete form hmmlearn needs: the start vector, the
dense transition matrix (rows renormalised to sum to 1 in float64), an emission table and the
integer observations, so that hmmlearn's per-step likelihoods are exactly ours.
"""

from __future__ import annotations

import bisect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

import pgm

#: Engine variants of our transitions: "auto" is what ``model.potentials`` picks (the library's
#: dense/sparse rule), "dense" forces an (S, S) matrix, "sparse" a :class:`pgm.RowSparse`.
VARIANTS = ("auto", "dense", "sparse")


def has_sparse() -> bool:
    """Whether this checkout's engine takes row-sparse transitions."""
    return hasattr(pgm, "RowSparse")


@dataclass
class ChainProblem:
    """Potentials for our engine and the same model in hmmlearn's terms.

    Attributes:
        label: a short description (sizes).
        log_init: (S,) float64.  log_obs: (B, T, S) float64.  lengths: (B,) int64.
        transitions: {variant: () -> log_trans}, built lazily and cached.
        init: (S,) numpy start probabilities.  emission_table: () -> (S, Y) numpy table.
        observations: (B, T) numpy int64 symbols (every trajectory has length T).
        dense_probs: () -> (S, S) numpy transition matrix, rows summing to 1.
        model, demos, policy: the policy-recognition pieces (grid problems only).
        setup: seconds spent building each piece.
    """

    label: str
    log_init: Tensor
    log_obs: Tensor
    lengths: Tensor
    transitions: dict[str, Callable[[], Any]]
    init: np.ndarray
    emission_table: Callable[[], np.ndarray]
    observations: np.ndarray
    dense_probs: Callable[[], np.ndarray]
    model: Any = None
    demos: Any = None
    policy: Any = None
    setup: dict[str, float] = field(default_factory=dict)
    _cache: dict[str, Any] = field(default_factory=dict)

    @property
    def emission(self) -> np.ndarray:
        """(S, Y) emission table (built on first use: a dense (S, S) table for NeighborNoise)."""
        if "emission" not in self._cache:
            self._cache["emission"] = self.emission_table()
        return self._cache["emission"]

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.log_obs.shape)  # type: ignore[return-value]

    def log_trans(self, variant: str = "auto"):
        if variant not in self._cache:
            if variant not in self.transitions:
                raise KeyError(f"variant {variant!r} not available for {self.label}")
            self._cache[variant] = self.transitions[variant]()
        return self._cache[variant]

    def potentials(self, variant: str = "auto", n: int | None = None, T: int | None = None):
        """(log_init, log_trans, log_obs, lengths), optionally the first ``n`` trajectories
        cut to their first ``T`` steps."""
        log_obs, lengths = self.log_obs, self.lengths
        if n is not None or T is not None:
            log_obs = log_obs[:n, :T]
            lengths = lengths[:n].clamp(max=log_obs.shape[1])
        return self.log_init, self.log_trans(variant), log_obs, lengths

    def hmm_data(self, n: int | None = None, T: int | None = None):
        """(X (N, 1) int, lengths) for hmmlearn, optionally a sub-problem as in potentials."""
        obs = self.observations[:n, :T]
        return obs.reshape(-1, 1), np.full(obs.shape[0], obs.shape[1])


def renormalised(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return p / p.sum(-1, keepdims=True)


def fast_simulate(model, policy: Tensor, B: int, T: int, seed: int):
    """B trajectories of T steps from ``model`` under a deterministic ``policy``, drawn with
    numpy (vectorised over trajectories; ``model.simulate`` costs ~1 ms a step in Python, which
    dominated a 100000-step workload's setup). Same distribution, other random numbers."""
    from models.demonstrations import Demonstrations

    rng = np.random.default_rng(seed)
    index, succ = model.env.successor_table()
    index = index.numpy()
    probs = succ.numpy()[policy.numpy(), np.arange(len(index))]  # (S, K): p(index[s, k] | s)
    cum = np.cumsum(probs, axis=1)
    cum[:, -1] = 1.0
    obs_cum = np.cumsum(model.observation.probs.numpy(), axis=1)
    obs_cum[:, -1] = 1.0
    states = np.empty((B, T), dtype=np.int64)
    first = rng.choice(len(index), size=B, p=model.initial.numpy())
    u = rng.random((B, T))
    index_rows, cum_rows = index.tolist(), cum.tolist()
    last = index.shape[1] - 1
    for b in range(B):  # plain Python with bisect: ~1 us a step
        s, path, draws = int(first[b]), [], u[b].tolist()
        for t in range(T):
            path.append(s)
            s = index_rows[s][min(bisect.bisect_right(cum_rows[s], draws[t]), last)]
        states[b] = path
    v = rng.random((B, T))
    flat = states.reshape(-1)
    obs = np.empty(B * T, dtype=np.int64)
    for start in range(0, B * T, 1 << 16):  # (chunk, S) comparisons stay small
        part = flat[start:start + (1 << 16)]
        obs[start:start + len(part)] = (v.reshape(-1)[start:start + len(part), None]
                                        > obs_cum[part]).sum(1)
    obs = np.minimum(obs, obs_cum.shape[1] - 1).reshape(B, T)
    return Demonstrations([torch.from_numpy(o.copy()) for o in obs],
                          [torch.from_numpy(x.copy()) for x in states])


def _timed(setup: dict[str, float], name: str, build):
    """``build()``, its seconds recorded as ``setup[name]``."""
    start = time.perf_counter()
    out = build()
    setup[name] = time.perf_counter() - start
    return out


def gridworld(n: int, B: int, T: int, *, seed: int = 0, slip: float = 0.1,
              p_correct: float = 0.8, evidence: bool = True, fast: bool = False) -> ChainProblem:
    """An n x n GridWorld (slip), NeighborNoise observations, a random deterministic policy and
    B simulated trajectories of T steps. ``evidence=False`` skips the (B, T, S) ``log_obs``
    (left empty) for problems too large to hold it; the chunked E-step builds it per chunk.
    ``fast`` draws the data with :func:`fast_simulate` instead of ``model.simulate``."""
    from models.environments import GridWorld
    from models.observations import NeighborNoise
    from models.recognition import PolicyRecognition

    setup = {}
    env = _timed(setup, "environment", lambda: GridWorld(n, n, slip=slip))
    observation = _timed(setup, "observation model", lambda: NeighborNoise(env, p_correct))
    model = PolicyRecognition(env, observation)
    S = env.n_states
    policy = torch.randint(0, env.n_actions, (S,), generator=torch.Generator().manual_seed(seed))
    demos = _timed(setup, "simulation", lambda: fast_simulate(model, policy, B, T, seed) if fast
                   else model.simulate(policy, B, T, seed=seed))
    log_obs = _timed(setup, "log_obs", lambda: model.observation_log_likelihood(demos)
                     if evidence else torch.empty(B, T, 0, dtype=torch.float64))

    def auto():
        if hasattr(model, "chain_log_transitions"):  # the library's dense/sparse choice
            return model.chain_log_transitions(policy)
        return model.transition_matrix(policy).log()

    def successor_probs() -> Tensor:
        from models.policies import policy_successor_probs

        index, succ = env.successor_table()
        return index, policy_successor_probs(succ, model.action_probabilities(policy))

    def sparse():
        index, probs = successor_probs()
        return pgm.RowSparse(index, probs.log())

    def dense_probs_tensor() -> Tensor:
        if has_sparse():
            index, probs = successor_probs()
            return pgm.RowSparse(index, probs).to_dense()
        return model.transition_matrix(policy)

    transitions = {"auto": auto, "dense": lambda: dense_probs_tensor().log()}
    if has_sparse():
        transitions["sparse"] = sparse
    observations = demos.padded().numpy()
    return ChainProblem(
        label=f"{n}x{n} GridWorld (S = {S}, slip {slip}, NeighborNoise {p_correct}), "
              f"B = {B} x T = {T}",
        log_init=model.initial.log(), log_obs=log_obs, lengths=demos.lengths,
        transitions=transitions, init=model.initial.numpy(),
        emission_table=lambda: observation.probs.numpy(), observations=observations,
        dense_probs=lambda: renormalised(dense_probs_tensor().numpy()),
        model=model, demos=demos, policy=policy, setup=setup)


def random_dense(S: int, B: int, T: int, *, Y: int = 16, seed: int = 0) -> ChainProblem:
    """A random dense HMM: transition rows, initial and emission rows ~ Dirichlet(1), Y symbols
    drawn uniformly (so every step has full-support evidence)."""
    rng = np.random.default_rng(seed)
    P = renormalised(rng.dirichlet(np.ones(S), size=S))
    init = renormalised(rng.dirichlet(np.ones(S)))
    emission = renormalised(rng.dirichlet(np.ones(Y), size=S))
    observations = rng.integers(0, Y, size=(B, T))
    log_obs = torch.from_numpy(np.ascontiguousarray(np.log(emission).T[observations]))
    log_P = torch.from_numpy(np.log(P))
    transitions = {"auto": lambda: log_P, "dense": lambda: log_P}
    return ChainProblem(
        label=f"random dense S = {S}, Y = {Y}, B = {B} x T = {T}",
        log_init=torch.from_numpy(np.log(init)), log_obs=log_obs,
        lengths=torch.full((B,), T, dtype=torch.long), transitions=transitions, init=init,
        emission_table=lambda: emission, observations=observations, dense_probs=lambda: P)

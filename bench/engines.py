"""The engines under test, one function per engine (variant), all on a :class:`ChainProblem`.

Ours: :func:`ours_posterior` / :func:`ours_loglik` run :func:`pgm.forward_backward` /
:func:`pgm.log_likelihood` with the transitions of a variant ("auto", "dense", "sparse");
:func:`ours_chunked_estep` runs the E-step over chunks of trajectories (bounded memory);
:func:`ours_sparse_evidence` runs on the model's sparse evidence (what EM uses when it can).
A new engine variant (e.g. a GPU or compiled path) plugs in as another entry of
``problems.VARIANTS`` / ``ChainProblem.transitions`` or another function here.

Peers: hmmlearn's CategoricalHMM (``implementation="scaling"``: its fastest exact path),
Pyro's TraceEnum_ELBO on ``model.pyro_model`` (:mod:`pgm.enum`), a torch matmul roofline.
"""

from __future__ import annotations

import logging
import time
import warnings
from typing import Any

import numpy as np
import torch
from torch import Tensor

import pgm

from .problems import ChainProblem

logging.getLogger("hmmlearn").setLevel(logging.ERROR)


# ---------------------------------------------------------------- ours
def ours_posterior(problem: ChainProblem, variant: str = "auto", n: int | None = None,
                   T: int | None = None) -> pgm.Posterior:
    return pgm.forward_backward(*problem.potentials(variant, n, T))


def ours_loglik(problem: ChainProblem, variant: str = "auto", n: int | None = None,
                T: int | None = None) -> float:
    return float(pgm.log_likelihood(*problem.potentials(variant, n, T)).sum())


def ours_sparse_evidence(problem: ChainProblem, counts: bool = True):
    """One engine call on the model's :class:`pgm.SparseEvidence` (built inside the timed call
    from the observations): :func:`pgm.expected_counts`, or the summed log-likelihood."""
    evidence = problem.model.sparse_evidence(problem.demos)
    if evidence is None:
        raise RuntimeError("this model has no sparse evidence")
    args = (problem.log_init, problem.log_trans("auto"), evidence, problem.lengths)
    return pgm.expected_counts(*args) if counts else float(pgm.log_likelihood(*args).sum())


def dense_counts(counts) -> Tensor:
    """Transition counts as a dense (S, S) tensor (a RowSparse is scattered)."""
    return counts.to_dense() if hasattr(counts, "to_dense") and not isinstance(
        counts, Tensor) else counts


def ours_chunked_estep(problem: ChainProblem, chunk: int, variant: str = "auto",
                       n: int | None = None) -> tuple[float, Tensor]:
    """E-step over the first ``n`` trajectories in chunks of ``chunk``, the evidence of each chunk
    computed from its observations (so memory is O(chunk T S)). Returns the total
    log-likelihood and the (S, S)/(S, K) transition-count values."""
    model, demos = problem.model, problem.demos
    log_trans = problem.log_trans(variant)
    n = len(demos) if n is None else n
    total, counts = 0.0, None
    for start in range(0, n, chunk):
        part = demos[start:min(start + chunk, n)]
        post = pgm.forward_backward(problem.log_init, log_trans,
                                    model.observation_log_likelihood(part), part.lengths)
        del part
        values = post.transition_counts
        values = values if isinstance(values, Tensor) else values.values
        counts = values if counts is None else counts + values
        total += float(post.log_likelihood.sum())
        del post
    return total, counts


# ---------------------------------------------------------------- hmmlearn
def hmm_model(problem: ChainProblem, params: str = ""):
    """hmmlearn's CategoricalHMM with our start, transition and emission tables (frozen)."""
    from hmmlearn import hmm

    S, Y = problem.emission.shape
    m = hmm.CategoricalHMM(n_components=S, n_features=Y, implementation="scaling",
                           init_params="", params=params)
    m.startprob_ = problem.init
    m.transmat_ = problem.dense_probs()
    m.emissionprob_ = problem.emission
    return m


def hmm_score(m, problem: ChainProblem, n: int | None = None, T: int | None = None) -> float:
    X, lengths = problem.hmm_data(n, T)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(m.score(X, lengths))


def hmm_posterior(m, problem: ChainProblem, n: int | None = None, T: int | None = None):
    X, lengths = problem.hmm_data(n, T)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return m.score_samples(X, lengths)


def hmm_estep(m, problem: ChainProblem, n: int | None = None, T: int | None = None):
    """hmmlearn's own E-step (the one ``fit`` runs): forward, backward, posteriors and the
    summed pairwise posteriors xi (``params="st"``); private API ``_do_estep``."""
    X, lengths = problem.hmm_data(n, T)
    m.params = "st"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stats, log_prob = m._do_estep(X, lengths)
    return float(log_prob), stats


# ---------------------------------------------------------------- TraceEnum
def enum_loglik(problem: ChainProblem) -> float:
    ll = pgm.enum.log_likelihood(problem.model.pyro_model, problem.demos, problem.policy,
                                 max_plate_nesting=1)
    return float(ll)


def enum_estep(problem: ChainProblem):
    from inference.em import expected_counts

    return expected_counts(problem.model, problem.demos, problem.policy, engine="enum")


def chain_estep(problem: ChainProblem):
    """The fast engine's E-step on the dense log_obs, projected to the model's statistics (the
    counterpart of enum_estep)."""
    counts = pgm.expected_counts(problem.log_init, problem.log_trans("auto"), problem.log_obs,
                                 problem.lengths)
    return problem.model.project(counts, problem.model.action_table(problem.policy))


# ---------------------------------------------------------------- roofline
def matmul_roofline(B: int, S: int, seconds: float = 1.0, blocks: int = 3) -> dict[str, Any]:
    """GFLOP/s of a float64 torch (B, S) @ (S, S) product (the engine's per-step shape),
    repeated into an ``out=`` buffer; the median of ``blocks`` blocks of about ``seconds``."""
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(B, S, dtype=torch.float64, generator=gen)
    P = torch.rand(S, S, dtype=torch.float64, generator=gen)
    out = torch.empty(B, S, dtype=torch.float64)
    for _ in range(3):
        torch.matmul(x, P, out=out)
    reps = 1
    while True:  # calibrate the repetitions of one block
        start = time.perf_counter()
        for _ in range(reps):
            torch.matmul(x, P, out=out)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds / 4 or reps >= 1 << 22:
            break
        reps *= 2
    reps = max(1, int(reps * seconds / max(elapsed, 1e-9)))
    rates = []
    for _ in range(blocks):
        start = time.perf_counter()
        for _ in range(reps):
            torch.matmul(x, P, out=out)
        elapsed = time.perf_counter() - start
        rates.append(2.0 * B * S * S * reps / elapsed / 1e9)
    rates.sort()
    rate = rates[len(rates) // 2]
    return {"shape": f"({B}, {S}) @ ({S}, {S}) float64", "gflops": rate,
            "seconds_per_call": 2.0 * B * S * S / rate / 1e9, "repetitions": reps * blocks}


def matmul_operands(B: int, S: int) -> tuple[Tensor, Tensor, Tensor]:
    """Random float64 x (B, S), P (S, S) and an output buffer (B, S)."""
    gen = torch.Generator().manual_seed(0)
    return (torch.rand(B, S, dtype=torch.float64, generator=gen),
            torch.rand(S, S, dtype=torch.float64, generator=gen),
            torch.empty(B, S, dtype=torch.float64))


def matmul_block(x: Tensor, P: Tensor, out: Tensor, reps: int) -> float:
    """Seconds for ``reps`` products ``x @ P`` into ``out``."""
    start = time.perf_counter()
    for _ in range(reps):
        torch.matmul(x, P, out=out)
    return time.perf_counter() - start


def gemm_peak(n: int = 2048, seconds: float = 1.0) -> float:
    """GFLOP/s of a square float64 GEMM (the machine's BLAS peak, for context)."""
    return matmul_roofline(n, n, seconds, blocks=1)["gflops"]


def max_abs(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))))


def op_profile(fn, steps: int, top: int = 8) -> dict[str, Any]:
    """Torch profiler view of ``fn()``: aten calls per step (nested calls included) and the
    ``top`` ops by self CPU time, as calls per step and share of the profiled self time."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]):  # the profiler's own start-up
        fn()
    start = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    wall = time.perf_counter() - start
    events = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    self_total = sum(e.self_cpu_time_total for e in events) or 1.0
    events.sort(key=lambda e: e.self_cpu_time_total, reverse=True)
    return {
        "aten calls per step (nested included)": round(sum(e.count for e in events) / steps, 1),
        "profiled wall us per step (profiler overhead included)": round(wall / steps * 1e6, 1),
        "aten self time share of wall": round(self_total / 1e6 / wall, 3),
        "top ops (calls/step, share of aten self time)": {
            e.key: f"{e.count / steps:.2f}/step, {100 * e.self_cpu_time_total / self_total:.0f}%"
            for e in events[:top]}}

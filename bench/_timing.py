"""Timing, memory and comparison helpers shared by the workloads (torch-free at import)."""

from __future__ import annotations

import math
import os
import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS")


def available_cores() -> int:
    """The cores this process may run on (``nproc``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


#: XLA's CPU flags for one thread (jax has no thread-count setting; these stop Eigen's pool
#: and XLA's intra-op parallelism)
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def set_thread_env(n: int) -> None:
    """Set the BLAS/OpenMP thread variables, and jax's (float64, CPU, one thread when n = 1);
    must run before torch, numpy or jax is imported."""
    for name in _THREAD_VARS:
        os.environ[name] = str(n)
    os.environ["JAX_ENABLE_X64"] = "1"
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    if n == 1 and XLA_ONE_THREAD not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {XLA_ONE_THREAD}".strip()


def apply_threads(n: int) -> dict[str, Any]:
    """Limit torch and every BLAS pool to ``n`` threads; returns what was set."""
    import torch

    torch.set_num_threads(n)
    info: dict[str, Any] = {"torch_threads": torch.get_num_threads()}
    try:
        from threadpoolctl import threadpool_info, threadpool_limits

        threadpool_limits(n)
        info["blas_pools"] = sorted({f"{p['internal_api']}:{p['num_threads']}"
                                     for p in threadpool_info()})
    except ImportError:
        info["blas_pools"] = ["threadpoolctl missing: BLAS limited by environment only"]
    info["jax (XLA_FLAGS)"] = os.environ.get("XLA_FLAGS") or "unset: all cores"
    return info


def peak_rss_mb() -> float:
    """This process's resident-set high-water mark in MiB (``getrusage``; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def current_rss_mb() -> float:
    """This process's resident set now, in MiB (0 where /proc is missing)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


def reset_peak() -> bool:
    """Reset the high-water mark to the current RSS (Linux >= 4.0: ``5 > clear_refs``), so the
    next :func:`peak_rss_mb` is the peak of what runs in between. False where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class Phase:
    """``with Phase(store, "ours"):`` records {"start": MiB, "peak": MiB} of the block in
    ``store[name]``; the peak is the block's own where :func:`reset_peak` works, else the
    process's high-water mark so far (``"own": False``)."""

    def __init__(self, store: dict, name: str):
        self.store, self.name = store, name

    def __enter__(self):
        self.own = reset_peak()
        self.start = current_rss_mb()
        return self

    def __exit__(self, *exc):
        self.store[self.name] = {"start": round(self.start, 1), "peak": round(peak_rss_mb(), 1),
                                 "own": self.own}
        return False


@dataclass
class Timing:
    """The median of ``runs`` timed calls (seconds), after ``warmup`` untimed ones."""

    seconds: float
    runs: list[float] = field(default_factory=list)
    warmup: int = 0
    #: how a number that was not measured directly was obtained (None if measured)
    extrapolated: str | None = None
    #: seconds of the first warm-up call (a jit compile shows here), None without warm-up
    first: float | None = None

    def scaled(self, factor: float, how: str) -> Timing:
        return Timing(self.seconds * factor, [r * factor for r in self.runs], self.warmup, how,
                      self.first)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def measure(fn: Callable[[], Any], repeat: int, warmup: int = 1,
            budget: float = 60.0) -> tuple[Timing, Any]:
    """Time ``fn()``: ``warmup`` untimed calls, then up to ``repeat`` timed ones (median).

    When the first call shows that ``repeat`` runs would exceed ``budget`` seconds, fewer runs
    are made (at least one); a warm-up that alone exceeds the budget counts as the only run.
    Returns the timing and the last call's result.
    """
    result = None
    first = None
    for k in range(warmup):
        start = time.perf_counter()
        result = fn()
        if k == 0:
            first = time.perf_counter() - start
        if first > budget:
            return Timing(first, [first], 0, None, first), result
    runs: list[float] = []
    for i in range(max(repeat, 1)):
        estimate = runs[0] if runs else first
        if i > 0 and estimate is not None and sum(runs) + estimate > budget:
            break
        start = time.perf_counter()
        result = fn()
        runs.append(time.perf_counter() - start)
    return Timing(statistics.median(runs), runs, warmup, None, first), result


def rel_diff(ours: float, peer: float) -> float:
    """|ours - peer| / |ours| (inf when either is not finite)."""
    if not (math.isfinite(ours) and math.isfinite(peer)):
        return math.inf
    return abs(ours - peer) / max(abs(ours), 1e-300)

"""C1: the first call. ``pgm demo`` in a fresh process on the kernels that ``scripts/setup.sh``
compiled into numba's on-disk cache (``pgm.kernels.warm_up``), against the same command with
an empty cache (``NUMBA_CACHE_DIR`` set to a new directory, so every kernel compiles first):
what a user would wait for without the setup step."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from ._timing import Timing
from .harness import Config, Result, log

__all__ = ["c1"]


def _demo_command(out: str, quick: bool) -> list[str]:
    pgm = shutil.which("pgm", path=os.path.dirname(sys.executable))
    command = [pgm] if pgm else [sys.executable, "-m", "cli"]
    size = ["--size", "4", "--trajectories", "2", "--length", "10"] if quick else []
    return command + ["demo", "-q", "--output-dir", out, *size]


def _run(quick: bool, cache: str | None = None) -> float:
    """Seconds of one ``pgm demo`` process (numba cache ``cache``, default the installed one)."""
    env = dict(os.environ)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = cache
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run(_demo_command(out, quick), env=env, check=True, capture_output=True)
        return time.perf_counter() - start


def c1(cfg: Config) -> dict:
    r = Result("C1", cfg, "pgm demo -q in a fresh process" + (" (4x4, 2 x 10)" if cfg.quick
                                                               else " (defaults)"))
    _run(cfg.quick)  # untimed: fills the cache if the sources changed since setup
    warm = [_run(cfg.quick) for _ in range(max(cfg.repeat, 1))]
    with tempfile.TemporaryDirectory() as cache:
        cold = _run(cfg.quick, cache)
    log(f"pgm demo: warm {np.median(warm):.3g} s, empty cache {cold:.3g} s")
    case = r.case("pgm demo, kernels compiled at setup", Timing(float(np.median(warm)), warm),
                  "numba's on-disk cache")
    r.peer(case, "pgm demo with an empty numba cache (every kernel compiles)",
           Timing(cold, [cold]))
    r.metrics = r.data["metrics"] = {"warm_seconds": float(np.median(warm)),
                                     "cold_seconds": cold}
    r.note("'peer/ours' is the cold process's time over the warm one's; the difference is "
           "what scripts/setup.sh pays once (it runs pgm.kernels.warm_up).")
    return r.data

"""What every workload builds on: its configuration, the result it returns, and call counting.

A workload is a function ``(Config) -> dict``, run in its own process. It creates a
:class:`Result`, adds a *case* per timed call of ours (:meth:`Result.case`) and a *peer* per
other engine timed on the same inputs (:meth:`Result.peer`), and returns ``Result.data``:
``cases`` (our timing, each peer's timing, the ratio peer/ours, the relative difference of the
log-likelihoods and other agreement checks), ``info`` (sizes, per-step times, fits),
``metrics`` (what the targets are judged on), ``memory`` (peak RSS per phase, MiB), ``notes``
and ``skipped`` (peers not installed).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

from . import TITLES
from ._timing import Phase, Timing, rel_diff


@dataclass
class Config:
    quick: bool = False
    repeat: int = 3
    #: seconds one measurement (warm-up excluded) may take before fewer runs are made
    budget: float = 60.0


def log(msg: str) -> None:
    print(f"  [{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def kind(log_trans) -> str:
    """'dense' for an (S, S) tensor, else the sparse type and its row width K."""
    import torch

    if isinstance(log_trans, torch.Tensor):
        return "dense"
    K = getattr(getattr(log_trans, "index", None), "shape", (0, "?"))[1]
    return f"{type(log_trans).__name__} (K = {K})"


class Result:
    """Collects one workload's numbers (see the module docstring)."""

    def __init__(self, name: str, cfg: Config, setup: str):
        self.data: dict[str, Any] = {
            "workload": name, "title": TITLES[name], "setup": setup, "quick": cfg.quick,
            "repeat": cfg.repeat, "cases": [], "info": {}, "metrics": {}, "memory": {},
            "notes": [], "skipped": []}
        self.memory = self.data["memory"]
        self.info = self.data["info"]
        self.metrics = self.data["metrics"]

    def phase(self, name: str) -> Phase:
        return Phase(self.memory, name)

    def note(self, text: str) -> None:
        self.data["notes"].append(text)

    def skip(self, peer: str, why: str) -> None:
        """Record a peer that did not run (e.g. not installed)."""
        self.data["skipped"].append(f"{peer}: {why}")
        log(f"  {peer}: skipped ({why})")

    def case(self, name: str, ours: Timing, engine: str, log_lik: float | None = None,
             phase: str | None = None) -> dict:
        case = {"case": name, "engine": engine, "ours": ours.as_dict(), "log_lik": log_lik,
                "memory": phase, "peers": []}
        self.data["cases"].append(case)
        log(f"{name}: ours ({engine}) {ours.seconds:.4g} s")
        return case

    def peer(self, case: dict, name: str, timing: Timing, log_lik: float | None = None,
             ours_log_lik: float | None = None, checks: dict | None = None,
             phase: str | None = None) -> dict:
        """Add a peer; its log-likelihood is compared with ``ours_log_lik`` (default the case's,
        or pass ours on the peer's sub-problem)."""
        ref = case["log_lik"] if ours_log_lik is None else ours_log_lik
        peer = {"peer": name, "timing": timing.as_dict(),
                "ratio": timing.seconds / case["ours"]["seconds"],
                "rel_diff": None if log_lik is None or ref is None else rel_diff(ref, log_lik),
                "checks": checks or {}, "memory": phase}
        case["peers"].append(peer)
        extra = f" ({timing.extrapolated})" if timing.extrapolated else ""
        diff = "" if peer["rel_diff"] is None else f", rel diff {peer['rel_diff']:.1e}"
        log(f"  {name}: {timing.seconds:.4g} s{extra}, ratio {peer['ratio']:.3g}{diff}")
        return peer


def ratio(case: dict, peer: str) -> float | None:
    """peer/ours of the first peer of ``case`` whose name starts with ``peer`` (None if absent)."""
    return next((p["ratio"] for p in case["peers"] if p["peer"].startswith(peer)), None)


class CallCounter:
    """Counts and times calls of pgm.expected_counts / pgm.log_likelihood (patched in place:
    models.chains looks them up on the pgm module at call time)."""

    names = ("expected_counts", "log_likelihood")

    def __init__(self):
        self.calls = dict.fromkeys(self.names, 0)
        self.seconds = dict.fromkeys(self.names, 0.0)
        self.saved = {}

    def reset(self):
        for name in self.names:
            self.calls[name], self.seconds[name] = 0, 0.0

    def __enter__(self):
        import pgm

        for name in self.names:
            original = getattr(pgm, name)
            self.saved[name] = original

            def wrapped(*args, _name=name, _original=original, **kwargs):
                start = time.perf_counter()
                try:
                    return _original(*args, **kwargs)
                finally:
                    self.calls[_name] += 1
                    self.seconds[_name] += time.perf_counter() - start
            setattr(pgm, name, wrapped)
        return self

    def __exit__(self, *exc):
        import pgm

        for name, original in self.saved.items():
            setattr(pgm, name, original)
        return False

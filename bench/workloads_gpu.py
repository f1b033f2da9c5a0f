"""G1: the GPU backends, torch's step loops and the log-space parallel scan on CUDA tensors,
against numba's compiled loops on the CPU, on W2's chain (S = 100, one trajectory of 10^5
steps) and W4's S = 256 batch (64 trajectories x 1000 steps).

Without a CUDA device the rows are recorded as not measured, with that reason (the tests run
the same code on the CPU: ``g1(cfg, device="cpu")``).
"""

from __future__ import annotations

import torch

import pgm

from . import engines as E
from ._timing import measure
from .harness import Config, Result, log
from .problems import gridworld, random_dense

__all__ = ["g1"]

BACKENDS = ("torch", "scan")


def _problems(cfg: Config):
    if cfg.quick:
        return [("W2's chain, T = 200", gridworld(4, 1, 200, fast=True)),
                ("W4's batch, S = 16", random_dense(16, 4, 50))]
    return [("W2's chain, T = 100000", gridworld(10, 1, 100000, fast=True)),
            ("W4's batch, S = 256", random_dense(256, 64, 1000))]


def _on(device: str, backend: str, args):
    """forward_backward on ``device``, waiting for the device to finish."""
    def run():
        post = pgm.forward_backward(*args, backend=backend)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return post
    return run


def g1(cfg: Config, device: str | None = None) -> dict:
    """The G1 workload (module docstring); ``device`` defaults to CUDA when there is one."""
    device = device or ("cuda" if torch.cuda.is_available() else None)
    r = Result("G1", cfg, "no CUDA device: nothing to run" if device is None else
               f"forward-backward on {device}: W2's chain and W4's batch (dense transitions), "
               f"the {' and '.join(BACKENDS)} backends")
    if device is None:
        for backend in BACKENDS:
            r.skip(f"{backend} backend on CUDA", "not measured: no CUDA device on this machine")
        r.metrics = r.data["metrics"] = {"measured": False}
        return r.data
    ratios = {}
    for label, p in _problems(cfg):
        args = p.potentials("dense")
        with r.phase(f"numba CPU {label}"):
            cpu, ref = measure(_on("cpu", "numba", args), cfg.repeat, budget=cfg.budget)
        moved = [a.to(device) for a in args]
        for backend in BACKENDS:
            try:
                t, post = measure(_on(device, backend, moved), cfg.repeat, budget=cfg.budget)
            except (RuntimeError, pgm.ModelError) as exc:  # e.g. the scan out of device memory
                r.skip(f"{backend} backend on {device}, {label}", f"failed: {exc}"[:300])
                continue
            case = r.case(f"{label}: forward-backward", t, f"{backend} backend on {device}",
                          float(post.log_likelihood.sum()))
            r.peer(case, "numba on the CPU", cpu, float(ref.log_likelihood.sum()),
                   checks={"max |marginal diff|": E.max_abs(post.state_marginals.cpu(),
                                                            ref.state_marginals)})
            ratios[f"{label}, {backend}"] = case["peers"][0]["ratio"]
            log(f"  {backend} on {device}: {t.seconds:.4g} s")
            del post
        del moved
    r.info["device"] = torch.cuda.get_device_name() if device.startswith("cuda") else device
    r.note("'peer/ours' > 1: the GPU backend beats numba's compiled loops on the CPU. The scan "
           "does O(T S^3) work in O(log T) rounds (it is for long chains with few states).")
    r.metrics = r.data["metrics"] = {"measured": True, "ratios": ratios}
    return r.data

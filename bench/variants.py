"""Benchmark: a composed variant's E-step on the fast engine against its own TraceEnum E-step.

The target (issue 12): on a 10x10 grid, K = 2 policies, 20 trajectories x 50 steps, the fast
E-step (``model.statistics(demos, policy)``: the product chain on the engine, sparse evidence
from neighbour noise) is at least 100x faster than the TraceEnum E-step of the same model
(``model.statistics(demos, policy, engine="enum")``: the Pyro program on the original
variables, counts by autograd of zero tilts), side by side in one process, one thread.
Both must give the same statistics (checked here: ``|dQ|`` and ``|dC|`` are printed).

    python -m bench.variants                 # mixture, switching, action evidence
    python -m bench.variants --repeat 5 --only mixture
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from models import (
    ActionEvidence,
    GridWorld,
    HeadingSensor,
    MixturePolicy,
    NeighborNoise,
    SwitchingPolicy,
)

__all__ = ["main", "run"]

#: The benchmark problem of issue 12.
HEIGHT = WIDTH = 10
N_TRAJECTORIES, LENGTH = 20, 50


def _models(env: GridWorld) -> dict:
    obs = NeighborNoise(env, 0.8)
    return {"mixture": MixturePolicy(env, obs, 2, [0.4, 0.6]),
            "switching": SwitchingPolicy(env, obs, 2, [[0.9, 0.1], [0.2, 0.8]]),
            "action_evidence": ActionEvidence(env, HeadingSensor(env, obs, 0.8))}


def _median_seconds(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run(name: str, model, repeat: int) -> dict:
    """Time the two E-steps of ``model`` on the benchmark problem (one warm-up call each)."""
    gen = torch.Generator().manual_seed(0)
    policy = torch.randint(0, model.n_actions, model.policy_shape, generator=gen)
    demos = model.simulate(policy, N_TRAJECTORIES, LENGTH, seed=1)
    fast = model.statistics(demos, policy)  # warm-up: compiled loops, cached evidence
    slow = model.statistics(demos, policy, engine="enum")
    finite = torch.isfinite(fast.q)
    assert torch.equal(finite, torch.isfinite(slow.q))
    t_fast = _median_seconds(lambda: model.statistics(demos, policy), repeat)
    t_slow = _median_seconds(lambda: model.statistics(demos, policy, engine="enum"), repeat)
    return {"model": name, "hidden states": model.n_hidden, "fast s": t_fast,
            "TraceEnum s": t_slow, "speed-up": t_slow / t_fast,
            "max abs dQ": float((fast.q[finite] - slow.q[finite]).abs().max()),
            "max abs dC": float((fast.action_counts - slow.action_counts).abs().max()),
            "rel. diff. log-lik": abs(fast.log_likelihood - slow.log_likelihood)
            / abs(fast.log_likelihood)}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs (median)")
    parser.add_argument("--only", default=None, help="comma-separated model names")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    env = GridWorld(HEIGHT, WIDTH, slip=0.1)
    chosen = _models(env)
    if args.only:
        chosen = {k: v for k, v in chosen.items() if k in args.only.split(",")}
    print(f"{HEIGHT}x{WIDTH} grid, {N_TRAJECTORIES} trajectories x {LENGTH} steps, "
          f"{args.threads} thread(s), median of {args.repeat} (target: speed-up >= 100x, "
          "identical statistics)\n")
    rows = [run(name, model, args.repeat) for name, model in chosen.items()]
    keys = list(rows[0]) if rows else []
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(f"{v:.3g}" if isinstance(v, float) else str(v)
                                for v in row.values()) + " |", flush=True)
    return rows


if __name__ == "__main__":
    main()

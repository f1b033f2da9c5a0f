"""Does EM with its defaults reach the maximum-likelihood policy on tiny problems?

Random problems from :func:`models.random.random_problem` (2-5 states, 2-4 actions, structural
zeros in the transitions, zero emissions, 20% missing observations, 1-4 trajectories of 2-12
steps; the data drawn from a random policy) are fitted by :func:`inference.em` and compared with
the brute-force maximum of ``log p(y | pi)`` over every policy (``inference.brute_force``).
A *miss* is a fit more than 1e-9 (relative) below it; ``ImpossibleData`` counts as a crash.

    python experiments/tiny_em.py --n 200                  # the defaults (search="auto")
    python experiments/tiny_em.py --n 200 --search local   # without enumeration
"""

from __future__ import annotations

import argparse
import math
import time

import torch

import inference
from models.random import random_problem
from pgm import ImpossibleData


def gap(seed: int, search: str) -> float:
    """Brute-force maximum minus EM's log-likelihood on problem ``seed`` (inf: EM raised)."""
    problem = random_problem(seed)
    best = float(inference.brute_force(problem.model, problem.demos).log_likelihood.max())
    try:
        fit = inference.em(problem.model, problem.demos, search=search)
    except ImpossibleData:
        return math.inf
    return best - fit.log_likelihood


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="problems (seeds 0..n-1)")
    parser.add_argument("--search", default="auto", choices=("auto", "local"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    start = time.perf_counter()
    misses = []
    for seed in range(args.n):
        g = gap(seed, args.search)
        if g > 1e-9 * (1 + abs(g)):
            misses.append((seed, g))
    worst = max((g for _, g in misses), default=0.0)
    print(f"{args.n} problems, search={args.search}: {len(misses)} misses "
          f"({sum(math.isinf(g) for _, g in misses)} crashes), worst gap {worst:.3g} nats, "
          f"{time.perf_counter() - start:.0f} s")
    for seed, g in misses:
        print(f"  seed {seed}: {g:.4g} nats below the maximum")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

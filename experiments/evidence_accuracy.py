"""Accuracy of the evidence estimators against exact values on tiny problems.

For each grid (2x3: 3 trajectories x 6 steps; 3x3: 4 x 8), prior and estimator, runs
:func:`inference.log_evidence` with several seeds and prints a markdown table of the error
against ``method="exact"`` (mean and largest |error|, mean standard error, largest
|error| / stderr, mean seconds), plus a Dirichlet chain (3 states, 2 actions).

    python -m experiments.evidence_accuracy            # 2x3 and 3x3, 3 seeds
    python -m experiments.evidence_accuracy --quick    # 2x3 only, 2 seeds
    python -m experiments.evidence_accuracy --grids 3x3 --priors uniform,potts --no-dirichlet
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import inference
import models
from models.priors import Dirichlet, GoalDirected, Potts, Regions, Uniform

DETERMINISTIC = ("chib", "importance", "ais")
STOCHASTIC = ("chib", "importance", "ais", "elbo")


def grid_problem(rows: int, cols: int, n_traj: int, length: int):
    env = models.GridWorld(rows, cols, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    truth = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(0))
    return env, model, model.simulate(truth, n_traj, length, seed=1)


def priors(env):
    return {"uniform": Uniform(), "potts(0.8)": Potts(env.neighbors, 0.8),
            "goal(2 goals)": GoalDirected(env, [0, env.n_states - 1], beta=1.0),
            "regions(K=2)": Regions(env.neighbors, 2, beta=0.7, epsilon=0.1)}


def dirichlet_problem():
    g = torch.Generator().manual_seed(2)
    T = torch.rand(2, 3, 3, generator=g, dtype=torch.float64) + 0.05
    T[0, :, 0] += 2.0
    T[1, :, 1:] += 1.0
    obs = torch.rand(3, 3, generator=g, dtype=torch.float64) + 0.1
    obs[torch.arange(3), torch.arange(3)] += 1.5
    env = models.Environment(T / T.sum(-1, keepdim=True))
    model = models.PolicyRecognition(env, models.TabularObservation(obs / obs.sum(-1,
                                                                                keepdim=True)))
    return model, model.simulate(torch.tensor([0, 1, 0]), 3, 5, seed=1)


def row(label, prior_name, method, exact, runs):
    err = np.array([r.log_evidence - exact for r in runs])
    se = np.array([r.stderr for r in runs])
    z = np.abs(err) / np.where(se > 0, se, np.nan)
    secs = np.mean([r.seconds for r in runs])
    zmax = "bound" if runs[0].bound else f"{np.nanmax(z):.2f}"
    return (f"| {label} | {prior_name} | {method} | {exact:.4f} | {err.mean():+.4f} | "
            f"{np.abs(err).max():.4f} | {se.mean():.4f} | {zmax} | {secs:.2f} |")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--grids", default=None, help="comma list of 2x3, 3x3")
    parser.add_argument("--priors", default=None, help="comma list of uniform, potts, goal, "
                        "regions")
    parser.add_argument("--no-dirichlet", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # small batched tables: one thread is fastest on shared cores
    seeds = range(args.seeds or (2 if args.quick else 3))
    grids = [("2x3", (2, 3, 3, 6))] + ([] if args.quick else [("3x3", (3, 3, 4, 8))])
    if args.grids:
        grids = [g for g in [("2x3", (2, 3, 3, 6)), ("3x3", (3, 3, 4, 8))]
                 if g[0] in args.grids.split(",")]
    wanted = args.priors.split(",") if args.priors else None
    print("| grid | prior | estimator | exact | mean error | max abs error | mean stderr | "
          "max abs error / stderr | seconds |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, spec in grids:
        env, model, demos = grid_problem(*spec)
        for name, prior in priors(env).items():
            if wanted and name.split("(")[0] not in wanted:
                continue
            t0 = time.perf_counter()
            exact = inference.log_evidence(model, demos, prior, method="exact")
            print(f"| {label} | {name} | exact | {exact.log_evidence:.4f} | 0 | 0 | 0 | - | "
                  f"{time.perf_counter() - t0:.2f} |", flush=True)
            for method in DETERMINISTIC:
                runs = [inference.log_evidence(model, demos, prior, method=method, seed=s)
                        for s in seeds]
                print(row(label, name, method, exact.log_evidence, runs), flush=True)
    if args.no_dirichlet:
        return
    model, demos = dirichlet_problem()
    prior = Dirichlet(torch.tensor([[1.5, 0.7], [2.0, 2.0], [1.0, 3.0]], dtype=torch.float64))
    exact = inference.log_evidence(model, demos, prior, method="exact").log_evidence
    for method in STOCHASTIC:
        runs = [inference.log_evidence(model, demos, prior, method=method, seed=s)
                for s in seeds]
        print(row("chain S=3 A=2", "dirichlet", method, exact, runs), flush=True)


if __name__ == "__main__":
    main()

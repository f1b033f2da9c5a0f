"""Stochastic-policy study: point estimates versus posteriors, and clustered controllers.

A 5x5 GridWorld (slip 0.1), NeighborNoise observations (p_correct 0.8), N = 1, 2, 5, 10, 20
trajectories of 10 steps, many seeds. Experts:

* ``dirichlet``: every row drawn from Dirichlet(2) (the prior the Bayesian methods assume);
* ``epsilon``: epsilon-greedy around the shortest path to the far corner (epsilon = 0.3);
* ``clustered``: three spatial regions (left two columns; right three, top and bottom), each
  with one controller drawn from Dirichlet(0.5).

Methods: ``ml`` (MAP-EM under Dirichlet(1), i.e. stochastic maximum likelihood), ``map``
(MAP-EM under Dirichlet(2)), ``vb`` (variational Bayes mean), ``posterior`` (blocked Gibbs
posterior mean under Dirichlet(2)); for the clustered expert also ``finite3``, ``crp`` and
``ddcrp`` (clustered controllers, controllers Dirichlet(1)). Metrics: total-variation error
``0.5 sum_a |pi_hat(s, a) - pi(s, a)|`` averaged over the states the expert left at least once
(visited) and the others; coverage of 90% equal-tailed credible intervals of each ``pi(s, a)``
(posterior methods); the adjusted Rand index of the Dahl partition against the true regions.

Each (expert, N, seed, method) result is a line of a JSONL cache; ``--resume`` continues.

    python experiments/stochastic.py --quick      # smoke test
    python experiments/stochastic.py --seeds 20   # the study of results/stochastic.md
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

import inference
import models
from cli.experts import goal_policy
from models.priors import CRP, ClusteredControllers, Dirichlet, DistanceCRP, FinitePartition

RESULTS = Path(__file__).resolve().parent / "results"
SIDE, LENGTH, SLIP, P_CORRECT, EPSILON = 5, 10, 0.1, 0.8, 0.3
BASE = ("ml", "map", "vb", "posterior")
CLUSTERED = ("finite3", "crp", "ddcrp")


def environment():
    env = models.GridWorld(SIDE, SIDE, slip=SLIP)
    return env, models.PolicyRecognition(env, models.NeighborNoise(env, P_CORRECT))


def regions(env) -> np.ndarray:
    z = np.zeros(env.n_states, dtype=np.int64)
    for s in range(env.n_states):
        r, c = env.cell_of(s)
        z[s] = 0 if c < 2 else (1 if r < SIDE // 2 + 1 else 2)
    return z


def expert(env, kind: str, seed: int):
    """(true table (S, A), true labels or None)."""
    rng = np.random.default_rng([seed, 1])
    S, A = env.n_states, env.n_actions
    if kind == "dirichlet":
        return torch.from_numpy(rng.dirichlet(np.full(A, 2.0), size=S)), None
    if kind == "epsilon":
        greedy = goal_policy(env, (SIDE - 1, SIDE - 1))
        table = np.full((S, A), EPSILON / A)
        table[np.arange(S), greedy.numpy()] += 1 - EPSILON
        return torch.from_numpy(table), None
    z = regions(env)
    theta = rng.dirichlet(np.full(A, 0.5), size=3)
    return torch.from_numpy(theta[z]), z


def clustered_prior(env, name: str):
    if name == "finite3":
        return ClusteredControllers(FinitePartition(3, 1.0), 1.0)
    if name == "crp":
        return ClusteredControllers(CRP(1.0), 1.0)
    return ClusteredControllers(DistanceCRP.from_env(env, alpha=0.3, scale=0.5), 1.0)


def run_task(task: dict) -> dict:
    """One (expert, N, seed, method) result."""
    torch.set_num_threads(1)
    env, model = environment()
    truth, labels = expert(env, task["expert"], task["seed"])
    demos = model.simulate(truth, task["n"], LENGTH, seed=task["seed"] * 1000 + task["n"])
    left = np.zeros(env.n_states, dtype=bool)
    for s in demos.states:
        left[s[:-1].numpy()] = True
    t0 = time.perf_counter()
    method, rec = task["method"], dict(task)
    lo = hi = None
    if method in ("ml", "map"):
        estimate = inference.em(model, demos, Dirichlet(1.0 if method == "ml" else 2.0),
                                max_iter=300).policy
    elif method == "vb":
        estimate = inference.vb(model, demos, Dirichlet(2.0)).policy
    else:
        prior = Dirichlet(2.0) if method == "posterior" else clustered_prior(env, method)
        s = inference.sample_posterior(model, demos, prior, n_samples=task["draws"],
                                       n_chains=2, seed=task["seed"])
        estimate = s.action_marginals
        lo, hi = s.credible_intervals(0.9)
        rec["max_rhat"] = s.summary()["max_rhat"]
        if s.labels is not None:
            rec["ari"] = inference.adjusted_rand_index(s.point_partition().numpy(), labels)
    rec["seconds"] = time.perf_counter() - t0
    tv = 0.5 * (estimate - truth).abs().sum(-1).numpy()
    for name, mask in (("visited", left), ("unvisited", ~left)):
        rec[f"tv_{name}"] = float(tv[mask].mean()) if mask.any() else None
        if lo is not None:
            inside = ((truth >= lo) & (truth <= hi)).numpy()[mask]
            rec[f"coverage_{name}"] = float(inside.mean()) if mask.any() else None
    return rec


def plan(args) -> list[dict]:
    tasks = []
    for kind in args.experts:
        methods = BASE + (CLUSTERED if kind == "clustered" else ())
        ns = args.n_clustered if kind == "clustered" else args.n
        for n in ns:
            for seed in range(args.seeds):
                for method in methods:
                    tasks.append({"expert": kind, "n": n, "seed": seed, "method": method,
                                  "draws": args.draws})
    return tasks


def key(task: dict) -> tuple:
    return (task["expert"], task["n"], task["seed"], task["method"], task["draws"])


def run(args) -> list[dict]:
    RESULTS.mkdir(exist_ok=True)
    cache = RESULTS / f"{args.name}.jsonl"
    if not args.resume and cache.exists():
        cache.unlink()
    done = {}
    if cache.exists():
        for line in cache.read_text().splitlines():
            rec = json.loads(line)
            done[key(rec)] = rec
    todo = [t for t in plan(args) if key(t) not in done]
    print(f"{len(done)} cached, {len(todo)} to run", flush=True)
    with open(cache, "a") as f, mp.get_context("spawn").Pool(args.workers) as pool:
        for n_done, rec in enumerate(pool.imap_unordered(run_task, todo), 1):
            f.write(json.dumps(rec) + "\n")
            f.flush()
            done[key(rec)] = rec
            if n_done % 50 == 0:
                print(f"{n_done}/{len(todo)}", flush=True)
    wanted = {key(t) for t in plan(args)}
    return [r for k, r in done.items() if k in wanted]


def _mean_se(xs) -> str:
    xs = np.array([x for x in xs if x is not None], dtype=np.float64)
    if len(xs) == 0:
        return "-"
    se = xs.std(ddof=1) / np.sqrt(len(xs)) if len(xs) > 1 else 0.0
    return f"{xs.mean():.3f} ± {se:.3f}"


def report(records: list[dict], args, seconds: float) -> str:
    groups = defaultdict(list)
    for r in records:
        groups[r["expert"], r["n"], r["method"]].append(r)
    lines = [f"# Stochastic-policy study ({args.name})", "",
             f"Command: `python experiments/stochastic.py {' '.join(sys.argv[1:])}`; "
             f"{len(records)} results, {args.seeds} seeds, wall time {seconds / 60:.1f} min "
             f"on {args.workers} workers (a finished run).", "",
             f"{SIDE}x{SIDE} GridWorld (slip {SLIP}), NeighborNoise {P_CORRECT}, trajectories "
             f"of {LENGTH} steps; posterior methods: 2 chains x {args.draws} draws. "
             "Mean ± standard error over seeds. TV: total-variation error per state; "
             "coverage: fraction of entries pi(s, a) inside their 90% credible interval.", ""]
    for kind in args.experts:
        cols = ["N", "method", "TV visited", "TV unvisited", "coverage visited",
                "coverage unvisited"] + (["ARI"] if kind == "clustered" else []) + ["seconds"]
        lines += [f"## Expert: {kind}", "", "| " + " | ".join(cols) + " |",
                  "|" + "---|" * len(cols)]
        ns = args.n_clustered if kind == "clustered" else args.n
        methods = BASE + (CLUSTERED if kind == "clustered" else ())
        for n in ns:
            for m in methods:
                g = groups.get((kind, n, m), [])
                row = [str(n), m] + [_mean_se([r.get(k) for r in g]) for k in
                                     ("tv_visited", "tv_unvisited", "coverage_visited",
                                      "coverage_unvisited")]
                if kind == "clustered":
                    row.append(_mean_se([r.get("ari") for r in g]))
                row.append(_mean_se([r["seconds"] for r in g]))
                lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--n", type=int, nargs="+", default=[1, 2, 5, 10, 20])
    parser.add_argument("--n-clustered", type=int, nargs="+", default=[1, 5, 20])
    parser.add_argument("--experts", nargs="+", default=["dirichlet", "epsilon", "clustered"])
    parser.add_argument("--draws", type=int, default=400)
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--name", default="stochastic")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--quick", action="store_true", help="2 seeds, N = 1, 5, 100 draws")
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.n, args.n_clustered, args.draws = 2, [1, 5], [5], 100
        args.name = "stochastic-quick"
    t0 = time.perf_counter()
    records = run(args)
    text = report(records, args, time.perf_counter() - t0)
    (RESULTS / f"{args.name}.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()

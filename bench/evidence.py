"""Benchmark: ``inference.log_evidence`` by each estimator on W1-sized data (one thread).

W1: a 20x20 GridWorld (slip 0.1), NeighborNoise 0.8, 50 trajectories x 100 steps from a random
deterministic policy (``--trajectories`` / ``--length`` shrink it). For each prior (Uniform,
Potts(1), Dirichlet(1)) and each estimator (``chib``, ``ais``, ``importance``; ``elbo`` for
Dirichlet, a bound), at its default settings: seconds, the estimate ± its standard error, and
the error against a **reference** run (the same estimator family's longest: ``chib`` with
``--reference-scale`` times the default sweeps, by default), with the error in units of the
estimator's standard error. Exact evidence is out of reach at this size (4^400 tables).

    python -m bench.evidence                          # W1, every prior and estimator
    python -m bench.evidence --trajectories 10 --length 30 --priors uniform
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

import inference  # noqa: E402
import models  # noqa: E402
from models.priors import Dirichlet, Potts, Uniform  # noqa: E402

__all__ = ["main", "run"]

ESTIMATORS = {"deterministic": ("chib", "ais", "importance"),
              "dirichlet": ("chib", "ais", "importance", "elbo")}


def problem(n_trajectories: int = 50, length: int = 100, side: int = 20, seed: int = 0):
    """(env, model, demos) of W1 (or a smaller variant)."""
    env = models.GridWorld(side, side, slip=0.1)
    model = models.PolicyRecognition(env, models.NeighborNoise(env, 0.8))
    policy = torch.randint(0, 4, (env.n_states,), generator=torch.Generator().manual_seed(seed))
    return env, model, model.simulate(policy, n_trajectories, length, seed=seed)


def _priors(env, names):
    table = {"uniform": Uniform(), "potts": Potts(env.neighbors, 1.0),
             "dirichlet": Dirichlet(1.0)}
    return {n: table[n] for n in names}


def _one(model, demos, prior, method, seed, **options) -> dict:
    start = time.perf_counter()
    try:
        ev = inference.log_evidence(model, demos, prior, method=method, seed=seed, **options)
    except Exception as exc:  # reported in the table, the other rows go on
        return {"method": method, "error": f"{type(exc).__name__}: {exc}"[:160]}
    return {"method": method, "value": ev.log_evidence, "stderr": ev.stderr,
            "seconds": time.perf_counter() - start, "bound": bool(ev.diagnostics.get("bound"))}


def run(args):
    """Yield one row per (prior, estimator) as it is measured."""
    env, model, demos = problem(args.trajectories, args.length, args.side)
    for name, prior in _priors(env, args.priors).items():
        family = "dirichlet" if isinstance(prior, Dirichlet) else "deterministic"
        ref = _one(model, demos, prior, args.reference, 12345, **_reference_options(
            args.reference, family, args.reference_scale))
        for method in ESTIMATORS[family]:
            row = {"prior": name, **_one(model, demos, prior, method, 0)}
            if "value" in row and "value" in ref:
                row["error"] = row["value"] - ref["value"]
                row["ref"] = ref
            yield row


#: The default work of each estimator (inference.evidence's defaults), scaled for the reference.
DEFAULT_WORK = {("chib", "deterministic"): ("n_sweeps", 300),
                ("chib", "dirichlet"): ("n_sweeps", 1000),
                ("ais", "deterministic"): ("n_temperatures", 200),
                ("ais", "dirichlet"): ("n_temperatures", 200),
                ("importance", "deterministic"): ("n_draws", 4000),
                ("importance", "dirichlet"): ("n_draws", 4000)}


def _reference_options(method: str, family: str, scale: float) -> dict:
    """Settings of the long reference run: ``scale`` times the default work."""
    key, work = DEFAULT_WORK[method, family]
    return {key: int(work * scale)}


def _fmt(row) -> str:
    if "value" not in row:
        return f"| {row['prior']} | {row['method']} | — | — | — | — | {row.get('error', '')} |"
    err = row.get("error")
    se = row["stderr"]
    units = f"{abs(err) / se:.1f}" if err is not None and se > 0 else "—"
    bound = " (bound)" if row["bound"] else ""
    return (f"| {row['prior']} | {row['method']}{bound} | {row['seconds']:.1f} | "
            f"{row['value']:.3f} ± {se:.3f} | "
            f"{'—' if err is None else f'{err:+.3f}'} | {units} | |")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trajectories", type=int, default=50)
    p.add_argument("--length", type=int, default=100)
    p.add_argument("--side", type=int, default=20)
    p.add_argument("--priors", nargs="+", default=["uniform", "potts", "dirichlet"],
                   choices=("uniform", "potts", "dirichlet"))
    p.add_argument("--reference", default="chib", choices=("chib", "ais", "importance"))
    p.add_argument("--reference-scale", type=float, default=5.0,
                   help="the reference run does this many times the default work")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    start = time.perf_counter()
    print(f"## log_evidence on {args.side}x{args.side}, {args.trajectories} x {args.length} "
          f"steps; reference: {args.reference} x{args.reference_scale:g}\n")
    print("| prior | estimator | seconds | log evidence ± se | error vs reference | "
          "abs. error / se | note |\n|---|---|---|---|---|---|---|")
    rows = []
    for row in run(args):
        rows.append(row)
        print(_fmt(row), flush=True)
    refs = {r["prior"]: r["ref"] for r in rows if "ref" in r}
    for prior, ref in refs.items():
        print(f"\nreference ({prior}): {ref['value']:.3f} ± {ref['stderr']:.3f} in "
              f"{ref['seconds']:.1f} s")
    print(f"\ntotal {(time.perf_counter() - start) / 60:.1f} min")


if __name__ == "__main__":
    main()

"""``python -m experiments.evidence_study {calibration,tell} [options]`` (see the package)."""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from ..runner import Task, run_sweep
from . import __doc__ as DOC
from . import report, tasks

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "results"
CACHE = ROOT / "build" / "evidence_study"

SMALL = {"height": 2, "width": 3, "slip": 0.1, "p_correct": 0.8}
LINE = {"height": 1, "width": 3, "slip": 0.1, "p_correct": 0.8}
#: Calibration pairs: world, the two models, data-set size, the plug-in it is compared with.
PAIRS = {
    "goals": {"world": SMALL, "specs": [{"prior": "goal", "goal": 2, "beta": 1.0},
                                        {"prior": "goal", "goal": 5, "beta": 1.0}],
              "n_traj": 2, "length": 5, "plugin": "p(g | MAP-EM policy)",
              "description": "goal 2 against goal 5 (adjacent corners), GoalDirected beta 1, "
                             "2x3 grid, 2 trajectories x 5 steps"},
    "stochastic": {"world": LINE, "specs": [{"prior": "uniform"},
                                            {"prior": "dirichlet", "alpha": 1.0}],
                   "n_traj": 2, "length": 4, "plugin": "BIC",
                   "description": "deterministic (Uniform) against stochastic (Dirichlet(1)), "
                                  "1x3 grid, 2 trajectories x 4 steps"},
    "noise": {"world": SMALL, "specs": [{"prior": "uniform", "p_correct": 0.9},
                                        {"prior": "uniform", "p_correct": 0.7}],
              "n_traj": 2, "length": 5, "plugin": "maximised likelihood ratio",
              "description": "NeighborNoise p_correct 0.9 against 0.7, Uniform prior, 2x3 grid, "
                             "2 trajectories x 5 steps"},
}
#: "What can the data tell?": the truth, the two candidates (truth first), the Ns.
QUESTIONS = {
    "goal identification": {
        "world": SMALL, "truth": {"draw": {"prior": "goal", "goal": 5, "beta": 2.0}},
        "specs": [{"prior": "goal", "goal": 5, "beta": 2.0},
                  {"prior": "goal", "goal": 3, "beta": 2.0}], "ns": [1, 2, 4, 8, 16],
        "text": "log p(y | goal 5) - log p(y | goal 3) on the 2x3 grid (GoalDirected beta 2), "
                "policies drawn from the goal-5 prior, trajectories of 5 steps."},
    "deterministic vs stochastic": {
        "world": LINE, "truth": {"draw": {"prior": "uniform"}},
        "specs": [{"prior": "uniform"}, {"prior": "dirichlet", "alpha": 1.0}],
        "ns": [1, 2, 3], "length": 3,
        "text": "log p(y | deterministic, Uniform) - log p(y | Dirichlet(1)) on the 1x3 grid, "
                "a uniformly drawn deterministic policy, trajectories of 3 steps (the exact "
                "Dirichlet evidence's count tables limit N)."},
    "prior family": {
        "world": SMALL, "truth": {"policy": [3, 3, 1, 3, 3, 0]},
        "specs": [{"prior": "potts", "beta": 1.0}, {"prior": "uniform"}], "ns": [1, 2, 4, 8, 16],
        "text": "log p(y | Potts(1)) - log p(y | Uniform) on the 2x3 grid, a smooth policy "
                "(right, right, down / right, right, up), trajectories of 5 steps."},
    "observation noise": {
        "world": SMALL, "truth": {"draw": {"prior": "uniform"}},
        "specs": [{"prior": "uniform", "p_correct": 0.8}, {"prior": "uniform", "p_correct": 0.6}],
        "ns": [1, 2, 4, 8, 16],
        "text": "log p(y | p_correct 0.8) - log p(y | p_correct 0.6), data with p_correct 0.8, "
                "Uniform prior, 2x3 grid, trajectories of 5 steps."},
}


def calibration(args) -> dict:
    jobs, chunk = [], 25
    for pair, cfg in PAIRS.items():
        for truth in (0, 1):
            for start in range(0, args.datasets, chunk):
                seeds = list(range(start, min(start + chunk, args.datasets)))
                jobs.append(Task(tasks.calibration_task, {
                    "pair": pair, "world": cfg["world"], "specs": cfg["specs"], "truth": truth,
                    "seeds": seeds, "n_traj": cfg["n_traj"], "length": cfg["length"]}))
    results = run_sweep(jobs, CACHE / "calibration", workers=args.workers,
                        address=args.address, desc="calibration")
    out = {}
    for pair, cfg in PAIRS.items():
        recs = [r for job, rs in zip(jobs, results, strict=True)
                if job.params["pair"] == pair for r in rs]
        truth0 = np.array([r["truth"] == 0 for r in recs])
        out[pair] = {"description": cfg["description"], "n": len(recs),
                     "plugin_name": cfg["plugin"],
                     "evidence": report.reliability(np.array([r["p0"] for r in recs]), truth0),
                     "plugin": report.reliability(np.array([r["plugin_p0"] for r in recs]),
                                                  truth0)}
    return out


def tell(args) -> dict:
    jobs = [Task(tasks.tell_task, {"question": q, "world": cfg["world"], "specs": cfg["specs"],
                                   "truth": cfg["truth"], "n_traj": n,
                                   "length": cfg.get("length", 5),
                                   "seed": seed, "method": args.method})
            for q, cfg in QUESTIONS.items() for n in cfg["ns"] for seed in range(args.seeds)]
    return report.tell_summary(run_sweep(jobs, CACHE / "tell", workers=args.workers,
                                         address=args.address, desc="tell"))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments.evidence_study",
                                description=DOC.split("\n\n")[0])
    p.add_argument("study", choices=("calibration", "tell"))
    p.add_argument("--datasets", type=int, default=200,
                   help="calibration: data sets simulated from each model (default 200)")
    p.add_argument("--seeds", type=int, default=8, help="tell: seeds per N (default 8)")
    p.add_argument("--method", default="exact", help="tell: evidence method (default exact)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--address", default=None,
                   help="run on Ray: 'local', 'auto' or 'ray://HOST:PORT' (default: processes)")
    p.add_argument("--resume", action="store_true", help="keep the per-task cache")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    start = time.perf_counter()
    cache = CACHE / args.study
    if not args.resume and cache.exists():
        shutil.rmtree(cache)
    summary = calibration(args) if args.study == "calibration" else tell(args)
    minutes = (time.perf_counter() - start) / 60
    command = "python -m experiments.evidence_study " + shlex.join(
        sys.argv[1:] if argv is None else list(argv))
    RESULTS.mkdir(parents=True, exist_ok=True)
    base = RESULTS / f"evidence-{args.study}"
    base.with_suffix(".json").write_text(json.dumps(
        {"command": command, "minutes": round(minutes, 1), "summary": summary}, indent=1) + "\n")
    if args.study == "calibration":
        body = "\n\n".join(report.reliability_markdown(k, v) for k, v in summary.items())
        report.plot(summary, {}, base.with_suffix(".png"))
        title = "Calibration of the posterior model probability (exact evidence)"
    else:
        body = report.tell_markdown(summary, QUESTIONS)
        report.plot({}, summary, base.with_suffix(".png"))
        title = "What can the data tell? Log Bayes factors for the truth against N"
    base.with_suffix(".md").write_text(f"# {title}\n\n`{command}` ({minutes:.1f} min; "
                                       f"plot: {base.name}.png, not committed)\n\n{body}\n")
    print(f"wrote {base.with_suffix('.md').relative_to(ROOT)} and .json, .png "
          f"({minutes:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

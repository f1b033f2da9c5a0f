"""Generalisation study: how well does each prior predict the expert's action off the data?

For grid worlds of a few sizes, two kinds of expert (goal-directed shortest paths; region-
structured policies), N observed trajectories and many seeds, fit the policy with each prior by
(MAP-)EM and measure

* policy accuracy on the states the expert visited (left at least once) and on the others;
* held-out log-likelihood per time step of fresh trajectories simulated from the true policy;
* wall time of the fit (and, for the cross-validated Potts prior, of the selection).

Every (size, expert, N, seed, prior) result is one line of a JSONL cache, so an interrupted
run continues with ``--resume``. The aggregate (mean ± standard error over seeds) goes to a
markdown file and a plot of accuracy on unvisited states against N.

    python experiments/generalisation.py --quick            # smoke test, < 2 min
    python experiments/generalisation.py                    # the full study
    python experiments/generalisation.py --resume           # continue an interrupted run
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import multiprocessing as mp
import os
import platform
import shlex
import signal
import subprocess
import sys
import time
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import inference
import models
from cli.experts import deterministic_moves, goal_policy
from models.planning import goal_reward, value_iteration
from models.priors import Boltzmann, GoalDirected, Potts

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).resolve().parent / "results"

PRIORS = ("uniform", "potts-cv", "goal-true", "goal-marginal", "regions")
EXPERTS = ("goal", "regions")

#: the model and the estimators; part of the cache fingerprint.
SETTINGS = {
    "slip": 0.15,
    "p_correct": 0.8,
    "length_per_side": 2,  # trajectory length = 2 * grid side
    "n_test": 20,  # fresh trajectories for the held-out log-likelihood
    "perturb": 0.05,  # fraction of states of a region expert given another action
    "potts_values": [0.0, 0.5, 1.0, 2.0, 4.0],  # the CV grid of beta
    "potts_default": 1.0,  # beta when N = 1 (no cross-validation possible)
    "cv_folds": 3,
    "goal_beta": 3.0,
    "goal_lattice": 3,  # candidate goals: every 3rd row and column (+ corners, + true goal)
    "regions_kwargs": {"n_regions": 4, "beta": 1.0, "epsilon": 0.05},
    # polish=False: the same estimator at every size and N (em's default polishes only when a
    # round is cheap, i.e. on small grids and small training folds), and 2-3x faster CV
    "em": {"n_restarts": 1, "polish": False},
}


# ------------------------------------------------------------------------------ the problems
def walls_for(n: int) -> list[tuple[int, int]]:
    """A horizontal wall segment through the middle and a vertical one to its right."""
    horizontal = [(n // 2, c) for c in range(n // 4, n // 2 + 1)]
    vertical = [(r, 3 * n // 4) for r in range(n // 4, n // 2)]
    return horizontal + vertical


_ENVS: dict = {}


def environment(n: int):
    """(env, model) for an n x n grid (cached per process)."""
    if n not in _ENVS:
        env = models.GridWorld(n, n, walls=walls_for(n), slip=SETTINGS["slip"])
        model = models.PolicyRecognition(env, models.NeighborNoise(env, SETTINGS["p_correct"]))
        _ENVS[n] = env, model
    return _ENVS[n]


def free_cells(env) -> list[tuple[int, int]]:
    return [env.cell_of(s) for s in range(env.n_states)]


def make_expert(env, kind: str, seed: int) -> tuple[torch.Tensor, dict]:
    """The true (S,) policy and a description of it (goal cell, region layout)."""
    rng = np.random.default_rng([seed, 7])
    cells = free_cells(env)
    if kind == "goal":
        goal = tuple(int(x) for x in cells[rng.integers(len(cells))])
        return goal_policy(env, goal), {"goal": list(goal)}
    if kind == "regions":
        # quadrants around a random split point, one action each, arranged as a vortex
        # (clockwise or not) so that the agent circulates through all four instead of piling
        # up against a border; then a few states get another action
        n = env.height
        coords = env.coords.long()
        r, c = coords[:, 0], coords[:, 1]
        r0, c0 = (int(x) for x in rng.integers(n // 3, 2 * n // 3 + 1, size=2))
        quadrant = torch.where(r < r0, torch.where(c < c0, 0, 1), torch.where(c < c0, 3, 2))
        clockwise = bool(rng.integers(2))
        up, down, left, right = 0, 1, 2, 3  # GridWorld's action order
        actions = torch.tensor([right, down, left, up] if clockwise else [down, left, up, right])
        policy = actions[quadrant].clone()
        flip = torch.as_tensor(rng.random(env.n_states) < SETTINGS["perturb"])
        other = torch.as_tensor(rng.integers(1, env.n_actions, env.n_states))
        policy[flip] = (policy[flip] + other[flip]) % env.n_actions
        return policy, {"split": [r0, c0], "clockwise": clockwise,
                        "perturbed": int(flip.sum())}
    raise ValueError(f"unknown expert kind {kind!r}")


def shortest_path_actions(env, goal: tuple[int, int], expert: torch.Tensor) -> torch.Tensor:
    """(S, A) bool: the actions that move one step closer to ``goal`` without slip (any of
    them is as good as the expert's, which ``goal_policy`` picks by a fixed tie-break order).

    At the goal itself: the expert's action and any action that keeps the agent in place.
    """
    moves = torch.tensor(deterministic_moves(env))  # (S, A) successor without slip
    S, A = moves.shape
    dist = torch.full((S,), -1)
    g = env.state_of(*goal)
    dist[g], frontier, d = 0, [g], 0
    while frontier:  # breadth-first over reversed moves
        d += 1
        reach = torch.isin(moves, torch.tensor(frontier)) & (dist[:, None] < 0)
        frontier = reach.any(-1).nonzero().flatten().tolist()
        dist[frontier] = d
    ok = dist[moves] == (dist[:, None] - 1)
    ok[g] = moves[g] == g
    ok[g, expert[g]] = True
    return ok


def candidate_goals(env, true_goal: tuple[int, int] | None) -> list[int]:
    """States on a coarse lattice, the four corners' nearest free cells, and the true goal."""
    n, step = env.height, SETTINGS["goal_lattice"]
    cells = free_cells(env)
    index = {tuple(int(x) for x in cell): s for s, cell in enumerate(cells)}
    picks = {index[(r, c)] for r in range(step // 2, n, step) for c in range(step // 2, n, step)
             if (r, c) in index}
    for corner in ((0, 0), (0, n - 1), (n - 1, 0), (n - 1, n - 1)):
        picks.add(min(index.values(),
                      key=lambda s: abs(cells[s][0] - corner[0]) + abs(cells[s][1] - corner[1])))
    if true_goal is not None:
        picks.add(index[tuple(true_goal)])
    return sorted(picks)


_Q_VALUES: dict = {}


def goal_prior(env, goals: list[int]):
    """GoalDirected(env, goals, beta) with each goal's value iteration done once per process.

    Equal to ``GoalDirected(env, goals, beta=SETTINGS["goal_beta"])`` (Boltzmann in the same
    Q* tables, uniform over the goals); the candidate lattice is shared by every task.
    """
    if len(goals) == 1:
        return GoalDirected(env, goals, beta=SETTINGS["goal_beta"])
    for g in goals:
        if (env.height, g) not in _Q_VALUES:
            reward, terminal = goal_reward(env, g)
            _Q_VALUES[env.height, g] = value_iteration(env, reward, terminal=terminal)
    return Boltzmann(torch.stack([_Q_VALUES[env.height, g] for g in goals]),
                     beta=SETTINGS["goal_beta"])


def regions_class():
    """The Regions prior if models/priors/regions.py exists (it is being written), else None."""
    try:
        from models.priors.regions import Regions
    except ImportError:
        return None
    return Regions


def available_priors(expert: str) -> list[str]:
    names = [p for p in PRIORS if p != "regions" or regions_class() is not None]
    if expert != "goal":
        names.remove("goal-true")  # a region expert has no goal
    return names


# ------------------------------------------------------------------------------ one task
def _seed_of(*parts) -> int:
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:4], "little")


def run_task(task: dict) -> list[dict]:
    """Fit every prior in ``task["priors"]`` on one data set; one record per prior."""
    n, kind, N, seed = task["size"], task["expert"], task["n_traj"], task["seed"]
    env, model = environment(n)
    S = env.n_states
    expert, info = make_expert(env, kind, seed)
    length = SETTINGS["length_per_side"] * n
    demos = model.simulate(expert, N, length, seed=_seed_of("train", n, kind, N, seed))
    test = model.simulate(expert, SETTINGS["n_test"], length, seed=_seed_of("test", n, kind, seed))
    visited = demos.visited(S)
    em_kwargs = dict(SETTINGS["em"])
    records = []
    for name in task["priors"]:
        rec = {"size": n, "expert": kind, "n_traj": N, "seed": seed, "prior": name,
               "fingerprint": task["fingerprint"], "expert_info": info,
               "n_visited": int(visited.sum()), "n_states": S}
        try:
            start = time.perf_counter()
            if name == "uniform":
                fit = inference.em(model, demos, None, seed=seed, **em_kwargs)
            elif name == "potts-cv":
                if "potts_beta" in task:  # a backfill: the beta cross-validation chose before
                    rec["beta"] = task["potts_beta"]
                    fit = inference.em(model, demos, Potts(env.neighbors, rec["beta"]),
                                       seed=seed, **em_kwargs)
                elif N >= 2:
                    fit, sel = inference.fit_with_selection(
                        model, demos, lambda b: Potts(env.neighbors, b),
                        SETTINGS["potts_values"], n_folds=SETTINGS["cv_folds"], seed=seed,
                        **em_kwargs)
                    rec["beta"] = sel.best
                    rec["cv_seconds"] = sel.seconds
                else:
                    rec["beta"] = SETTINGS["potts_default"]
                    fit = inference.em(model, demos, Potts(env.neighbors, rec["beta"]),
                                       seed=seed, **em_kwargs)
            elif name in ("goal-true", "goal-marginal"):
                goal = info.get("goal")
                if name == "goal-true":
                    goals = [env.state_of(*goal)]
                else:
                    goals = candidate_goals(env, goal)
                prior = goal_prior(env, goals)
                rec["n_goals"] = len(goals)
                fit = inference.em(model, demos, prior, seed=seed, **em_kwargs)
                if len(goals) > 1:
                    post = prior.hypothesis_posterior(fit.policy)
                    top = goals[int(post.argmax())]
                    rec["map_goal"] = list(env.cell_of(top))
                    rec["goal_found"] = goal is not None and list(env.cell_of(top)) == goal
            elif name == "regions":
                prior = regions_class()(env.neighbors, **SETTINGS["regions_kwargs"])
                fit = inference.em(model, demos, prior, seed=seed, **em_kwargs)
            else:
                raise ValueError(f"unknown prior {name!r}")
            rec["total_seconds"] = time.perf_counter() - start
            rec["seconds"] = fit.seconds
            rec["acc_visited"] = inference.policy_accuracy(fit.policy, expert, visited)
            rec["acc_unvisited"] = inference.policy_accuracy(fit.policy, expert, ~visited)
            rec["acc_all"] = inference.policy_accuracy(fit.policy, expert)
            if kind == "goal":
                ok = shortest_path_actions(env, tuple(info["goal"]), expert)
                hit = ok[torch.arange(S), fit.policy]
                rec["sp_visited"] = float(hit[visited].double().mean()) if visited.any() \
                    else math.nan
                rec["sp_unvisited"] = float(hit[~visited].double().mean()) \
                    if (~visited).any() else math.nan
            ll = inference.score_trajectories(model, test, fit.policy)
            rec["heldout_ll_per_step"] = float(ll.sum()) / int(test.lengths.sum())
            rec["train_ll_per_step"] = fit.log_likelihood / int(demos.lengths.sum())
        except Exception as exc:  # noqa: BLE001 - one failed fit must not stop a long study
            rec["error"] = f"{type(exc).__name__}: {exc}"
        records.append(_jsonable(rec))
    return records


def _jsonable(rec: dict) -> dict:
    out = {}
    for k, v in rec.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None if math.isnan(v) else ("-inf" if v < 0 else "inf")
        out[k] = v
    return out


def _init_worker() -> None:
    torch.set_num_threads(1)


# ------------------------------------------------------------------------------ the study
def fingerprint(args) -> str:
    blob = json.dumps({"settings": SETTINGS, "walls": "v1"}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def load_cache(path: Path, fp: str) -> list[dict]:
    if not path.exists():
        return []
    records = {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut off by an interruption
        if rec.get("fingerprint") == fp:  # the last line of a key wins
            records[rec["size"], rec["expert"], rec["n_traj"], rec["seed"], rec["prior"]] = rec
    return list(records.values())


def plan(args, fp: str, done: set) -> list[dict]:
    tasks = []
    for n in args.sizes:
        for kind in args.experts:
            for N in args.n_traj_for(n):
                for seed in range(args.seeds):
                    todo = [p for p in available_priors(kind) if p in args.priors and
                            (n, kind, N, seed, p) not in done]
                    if todo:
                        tasks.append({"size": n, "expert": kind, "n_traj": N, "seed": seed,
                                      "priors": todo, "fingerprint": fp})
    # biggest first, so the two workers finish together
    tasks.sort(key=lambda t: -(t["size"] ** 4) * t["n_traj"] * len(t["priors"]))
    return tasks


def run(args) -> list[dict]:
    fp = fingerprint(args)
    cache = RESULTS / f"{args.name}.jsonl"
    RESULTS.mkdir(parents=True, exist_ok=True)
    if not args.resume and cache.exists():
        cache.unlink()
    records = load_cache(cache, fp)
    done = {(r["size"], r["expert"], r["n_traj"], r["seed"], r["prior"]) for r in records}
    tasks = plan(args, fp, done)
    if records:
        print(f"resuming: {len(records)} cached results, {len(tasks)} tasks to go")
    if tasks:
        workers = min(args.workers, len(tasks))
        with open(cache, "a") as f, tqdm(total=len(tasks), desc="fits", unit="task",
                                          smoothing=0.05) as bar:
            if workers > 1:
                ctx = mp.get_context("spawn")
                with ctx.Pool(workers, initializer=_init_worker) as pool:
                    for recs in pool.imap_unordered(run_task, tasks):
                        _write(f, recs, records)
                        bar.update()
            else:
                _init_worker()
                for task in tasks:
                    _write(f, run_task(task), records)
                    bar.update()
    return records


BACKFILLED = ("sp_visited", "sp_unvisited")


def backfill(args) -> list[dict]:
    """Add the shortest-path accuracies to cached goal-expert results that lack them.

    Refits each such data set (the Potts prior at the beta that cross-validation chose, so
    without repeating the selection) and copies only the new fields into the cached records,
    keeping their timings; a refit whose accuracy differs from the cached one is reported.
    """
    fp = fingerprint(args)
    cache = RESULTS / f"{args.name}.jsonl"
    records = load_cache(cache, fp)
    by_key = {(r["size"], r["expert"], r["n_traj"], r["seed"], r["prior"]): r for r in records}
    todo = defaultdict(list)
    for key, rec in by_key.items():
        if rec["expert"] == "goal" and "error" not in rec and "sp_unvisited" not in rec:
            todo[key[:4]].append(rec)
    tasks = []
    for (n, kind, N, seed), recs in todo.items():
        task = {"size": n, "expert": kind, "n_traj": N, "seed": seed, "fingerprint": fp,
                "priors": [r["prior"] for r in recs]}
        for r in recs:
            if r["prior"] == "potts-cv":
                task["potts_beta"] = r["beta"]
        tasks.append(task)
    tasks.sort(key=lambda t: -(t["size"] ** 4) * t["n_traj"] * len(t["priors"]))
    print(f"backfill: {len(tasks)} data sets to refit")
    mismatches = []
    with open(cache, "a") as f, tqdm(total=len(tasks), desc="backfill", unit="task") as bar:
        ctx = mp.get_context("spawn")
        with ctx.Pool(args.workers, initializer=_init_worker) as pool:
            for recs in pool.imap_unordered(run_task, tasks):
                merged = []
                for new in recs:
                    key = (new["size"], new["expert"], new["n_traj"], new["seed"], new["prior"])
                    old = dict(by_key[key])
                    if "error" in new:
                        mismatches.append(f"{key}: {new['error']}")
                        continue
                    if new["acc_all"] != old["acc_all"]:
                        mismatches.append(f"{key}: accuracy {old['acc_all']} -> {new['acc_all']}")
                    old.update({k: new[k] for k in BACKFILLED if k in new})
                    merged.append(old)
                _write(f, merged, records)
                bar.update()
    for line in mismatches:
        print("backfill mismatch:", line)
    args.n_updated = sum(len(t["priors"]) for t in tasks) - len(mismatches)
    return load_cache(cache, fp)


def _write(f, recs: list[dict], records: list[dict]) -> None:
    for rec in recs:
        f.write(json.dumps(rec) + "\n")
    f.flush()
    os.fsync(f.fileno())
    records.extend(recs)


# ------------------------------------------------------------------------------ the report
METRICS = (("acc_visited", "acc. visited"), ("acc_unvisited", "acc. unvisited"),
           ("heldout_ll_per_step", "held-out LL / step"), ("total_seconds", "fit s (median)"))


def _value(rec, key) -> float:
    v = rec.get(key)
    if v is None:
        return math.nan
    if isinstance(v, str):
        return float(v)
    return float(v)


def mean_se(xs) -> tuple[float, float, int]:
    xs = np.asarray([x for x in xs if not math.isnan(x)], dtype=float)
    if len(xs) == 0:
        return math.nan, math.nan, 0
    se = xs.std(ddof=1) / math.sqrt(len(xs)) if len(xs) > 1 else math.nan
    return float(xs.mean()), float(se), len(xs)


def aggregate(records: list[dict]) -> dict:
    groups = defaultdict(list)
    for rec in records:
        groups[(rec["size"], rec["expert"], rec["n_traj"], rec["prior"])].append(rec)
    return groups


def _cell(m, se, n_seeds, total, digits) -> str:
    if math.isnan(m):
        return "—"
    text = f"{m:.{digits}f} ± {se:.{digits}f}" if not math.isnan(se) else f"{m:.{digits}f}"
    return text + (f" ({n_seeds})" if n_seeds != total else "")


def git_commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True,
                               text=True, check=True).stdout.strip()
        return head + (" (working tree with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({cpu}), "
            f"Python {platform.python_version()}, torch {torch.__version__}")


def write_report(args, records: list[dict], seconds: float) -> Path:
    groups = aggregate(records)
    errors = [r for r in records if "error" in r]
    lines = [
        "# Generalisation study",
        "",
        f"{len(records)} results (cache `experiments/results/{args.name}.jsonl`), fitted by:",
        "",
    ]
    for run_ in read_log(args) or [{"command": args.command, "started": "unknown",
                                    "commit": "unknown", "machine": machine(),
                                    "workers": args.workers, "minutes": math.nan,
                                    "new_results": len(records), "kind": "fit"}]:
        what = "results" if run_["kind"] == "fit" else "results updated (shortest-path metric)"
        lines += [f"- command: `{run_['command']}`",
                  f"  - date: {run_['started']}; wall time {run_['minutes']} min; "
                  f"{run_['new_results']} {what}",
                  f"  - machine: {run_['machine']}; {run_['workers']} worker process(es), one "
                  f"torch thread each",
                  f"  - git commit: {run_['commit']}"]
    lines += [
        f"- report written {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} by "
        f"`{args.command}`",
        "",
        "## Setup",
        "",
        f"- grids: {', '.join(f'{n}x{n}' for n in args.sizes)}, slip {SETTINGS['slip']}, "
        f"walls: a horizontal segment through the middle row and a vertical one to its right "
        f"(`walls_for`); NeighborNoise observations, p_correct {SETTINGS['p_correct']}; "
        f"uniform initial state.",
        f"- trajectory length {SETTINGS['length_per_side']} x side; N = "
        + "; ".join(f"{', '.join(map(str, args.n_traj_for(n)))} ({n}x{n})" for n in args.sizes)
        + f"; {args.seeds} seeds (expert and data redrawn per seed).",
        "- experts: **goal**: `cli.experts.goal_policy` toward a random free cell (shortest path; "
        "ties broken up, down, left, right); **regions**: four quadrants around a random split "
        "point (rows and columns n/3..2n/3), one action each, arranged as a vortex (clockwise or "
        "counter-clockwise, drawn per seed: TL right, TR down, BR left, BL up, or the reverse) so "
        f"the agent circulates through all four; {SETTINGS['perturb']:.0%} of states given "
        "another action.",
        "- priors: **uniform** = maximum likelihood; **potts-cv**: Potts on the grid's "
        f"4-neighbour graph, beta chosen from {SETTINGS['potts_values']} by "
        f"{SETTINGS['cv_folds']}-fold (capped at N) cross-validation over the training "
        f"trajectories (`inference.fit_with_selection`), beta = {SETTINGS['potts_default']} "
        f"when N = 1; **goal-true**: GoalDirected(true goal, beta = {SETTINGS['goal_beta']}), "
        "goal experts only; **goal-marginal**: GoalDirected marginalised (uniformly) over "
        f"candidate goals: every {SETTINGS['goal_lattice']}rd cell of a lattice, the free cells "
        "nearest the corners and, for goal experts, the true goal; **regions**: "
        + (f"`models.priors.regions.Regions(neighbors, {SETTINGS['regions_kwargs']})`"
           if regions_class() is not None else "not available (models/priors/regions.py did "
           "not exist when this ran)") + ".",
        f"- EM: `inference.em` defaults, {SETTINGS['em']}, seed = the data seed.",
        "- metrics: policy accuracy on visited states (left at least once by the true agent in "
        "the training trajectories) and on the others; for goal experts also the *shortest-path "
        "accuracy* on unvisited states: the fraction where the fitted action is one of the "
        "actions that move one step closer to the goal (the expert picks one of them by a fixed "
        "tie-break order, which no prior can know); held-out log-likelihood per step of "
        f"{SETTINGS['n_test']} fresh trajectories from the true policy; wall time of the whole "
        "fit (for potts-cv: cross-validation + refit), the median over seeds (the machine was "
        "shared, and a stalled process would dominate a mean).",
        "- cells: mean ± standard error over seeds; (k) = only k seeds had a value (e.g. no "
        "unvisited state left).",
    ]
    reduction = args.reduction or next(
        (r["reduction"] for r in reversed(read_log(args)) if r.get("reduction")), "")
    if reduction:
        lines += ["", f"**Reduction**: {reduction}"]
    for n in args.sizes:
        for kind in args.experts:
            lines += ["", f"## {n}x{n}, {kind} expert", ""]
            metrics = list(METRICS)
            if kind == "goal":
                metrics.insert(2, ("sp_unvisited", "shortest-path acc. unvisited"))
            header = ["N", "prior"] + [label for _, label in metrics] + ["notes"]
            lines.append("| " + " | ".join(header) + " |")
            lines.append("|" + "|".join(["---"] * len(header)) + "|")
            for N in args.n_traj_for(n):
                for prior in available_priors(kind):
                    if prior not in args.priors:
                        continue
                    recs = [r for r in groups.get((n, kind, N, prior), []) if "error" not in r]
                    if not recs:
                        continue
                    cells = [str(N), prior]
                    for key, _ in metrics:
                        values = [_value(r, key) for r in recs]
                        if key == "total_seconds":  # robust to a stalled process
                            cells.append(f"{np.median(values):.2f}")
                            continue
                        cells.append(_cell(*mean_se(values), len(recs), 3))
                    cells.append(_notes(recs, prior))
                    lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Best prior on unvisited states", "",
              "The prior with the highest mean accuracy on unvisited states, and its margin "
              "over the runner-up: mean ± standard error of the per-seed difference (both fitted "
              "on the same data).", ""]
    lines += _winners(args, groups)
    if "goal" in args.experts:
        lines += ["", "The same for goal experts by shortest-path accuracy on unvisited states "
                  "(any action that moves one step closer to the goal counts):", ""]
        lines += _winners(args, groups, "sp_unvisited", ["goal"])
    if errors:
        lines += ["", f"## Failed fits ({len(errors)})", ""]
        for r in errors[:20]:
            lines.append(f"- {r['size']}x{r['size']} {r['expert']} N={r['n_traj']} "
                         f"seed={r['seed']} {r['prior']}: {r['error']}")
    path = RESULTS / f"{args.name}.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _notes(recs, prior) -> str:
    if prior == "potts-cv":
        betas = [r["beta"] for r in recs if "beta" in r]
        return f"beta {np.mean(betas):.2f} (median {np.median(betas):.1f})" if betas else ""
    if prior == "goal-marginal":
        found = [r["goal_found"] for r in recs if r.get("goal_found") is not None]
        if found and recs[0]["expert"] == "goal":
            return f"{recs[0].get('n_goals')} goals; MAP goal right {np.mean(found):.0%}"
        return f"{recs[0].get('n_goals')} goals"
    return ""


def _winners(args, groups, key: str = "acc_unvisited", experts=None) -> list[str]:
    """Per panel and N: the prior with the best mean ``key``, and its paired margin over the
    runner-up (mean ± standard error of the per-seed difference, on the same data)."""
    experts = experts or args.experts
    out = ["| grid | expert | " + " | ".join(f"N={N}" for N in args.all_n_traj) + " |",
           "|---|---|" + "|".join(["---"] * len(args.all_n_traj)) + "|"]
    for n in args.sizes:
        for kind in experts:
            row = [f"{n}x{n}", kind]
            for N in args.all_n_traj:
                stats = []
                for prior in available_priors(kind):
                    recs = [r for r in groups.get((n, kind, N, prior), []) if "error" not in r]
                    by_seed = {r["seed"]: _value(r, key) for r in recs}
                    m, _, k = mean_se(list(by_seed.values()))
                    if k:
                        stats.append((m, prior, by_seed))
                if len(stats) < 2:
                    row.append("—")
                    continue
                stats.sort(key=lambda x: -x[0])
                (_, p1, s1), (_, p2, s2) = stats[0], stats[1]
                diff = [s1[k] - s2[k] for k in s1 if k in s2]
                d, se, _ = mean_se(diff)
                row.append(f"{p1} (+{d:.3f} ± {se:.3f} over {p2})")
            out.append("| " + " | ".join(row) + " |")
    return out


def plot(args, records: list[dict]) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    groups = aggregate(records)
    colors = {p: f"C{i}" for i, p in enumerate(PRIORS)}
    fig, axes = plt.subplots(len(args.sizes), len(args.experts), squeeze=False,
                             figsize=(5.2 * len(args.experts), 3.8 * len(args.sizes)),
                             sharey=True)
    for i, n in enumerate(args.sizes):
        for j, kind in enumerate(args.experts):
            ax = axes[i, j]
            for prior in available_priors(kind):
                k = PRIORS.index(prior)
                xs, ms, ses = [], [], []
                for N in args.n_traj_for(n):
                    recs = [r for r in groups.get((n, kind, N, prior), []) if "error" not in r]
                    m, se, cnt = mean_se([_value(r, "acc_unvisited") for r in recs])
                    if cnt:
                        xs.append(N * (1 + 0.03 * (k - 2)))  # small dodge
                        ms.append(m)
                        ses.append(0.0 if math.isnan(se) else se)
                if xs:
                    ax.errorbar(xs, ms, yerr=ses, marker="o", ms=4, capsize=3, label=prior,
                                color=colors[prior])
            ax.set_xscale("log")
            ax.set_xticks(args.n_traj_for(n))
            ax.set_xticklabels([str(x) for x in args.n_traj_for(n)])
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_title(f"{n}x{n}, {kind} expert")
            ax.set_xlabel("N trajectories")
            if j == 0:
                ax.set_ylabel("accuracy on unvisited states")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle(f"Generalisation off the data (mean ± s.e. over {args.seeds} seeds)")
    fig.tight_layout()
    path = RESULTS / f"{args.name}.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------ command line
def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=20, help="seeds 0..SEEDS-1 (default 20)")
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 20], help="grid sides")
    p.add_argument("--n-traj", type=int, nargs="+", default=[1, 2, 5, 10, 20],
                   help="numbers of training trajectories")
    p.add_argument("--n-traj-large", type=int, nargs="+", default=None,
                   help="numbers of trajectories for grids of side >= 20 (default: --n-traj)")
    p.add_argument("--experts", nargs="+", default=list(EXPERTS), choices=EXPERTS)
    p.add_argument("--priors", nargs="+", default=list(PRIORS), choices=PRIORS)
    p.add_argument("--workers", type=int, default=2, help="processes (at most 2)")
    p.add_argument("--quick", action="store_true",
                   help="tiny smoke configuration: 6x6 and 8x8, N = 1, 3, 2 seeds")
    p.add_argument("--resume", action="store_true",
                   help="keep the cached results of the same configuration and add the rest")
    p.add_argument("--name", default=None,
                   help="basename of the .jsonl/.md/.png under experiments/results "
                        "(default generalisation, generalisation-quick with --quick)")
    p.add_argument("--reduction", default="",
                   help="a sentence for the report describing how this run was reduced")
    p.add_argument("--backfill", action="store_true",
                   help="add the shortest-path accuracies to cached goal-expert results made "
                        "before they existed (refits without repeating the selection)")
    p.add_argument("--report-only", action="store_true",
                   help="no fitting: rebuild the report and plot from the cache")
    args = p.parse_args(argv)
    if args.quick:
        args.sizes, args.n_traj, args.n_traj_large, args.seeds = [6, 8], [1, 3], None, 2
    args.workers = max(1, min(args.workers, 2))
    args.name = args.name or ("generalisation-quick" if args.quick else "generalisation")
    large = args.n_traj_large or args.n_traj
    args.n_traj_for = lambda n: sorted(large if n >= 20 else args.n_traj)
    args.all_n_traj = sorted(set(args.n_traj) | set(large if max(args.sizes) >= 20 else []))
    args.command = "python " + shlex.join(
        [os.path.relpath(sys.argv[0], ROOT) if argv is None else "experiments/generalisation.py"]
        + (sys.argv[1:] if argv is None else list(argv)))
    return args


def _terminate(signum, frame):
    raise SystemExit(128 + signum)  # unwinds through the pool, which stops its workers


def _log_path(args) -> Path:
    return RESULTS / f"{args.name}.runs.json"


def read_log(args) -> list[dict]:
    """The invocations that fitted the cached results (command, start, commit, time)."""
    try:
        return json.loads(_log_path(args).read_text())
    except (OSError, json.JSONDecodeError):
        return []


def log_invocation(args, started: str, commit: str, seconds: float, n_new: int) -> None:
    log = read_log(args) if args.resume or args.backfill else []
    log.append({"command": args.command, "started": started, "commit": commit,
                "machine": machine(), "workers": args.workers, "minutes": round(seconds / 60, 1),
                "new_results": n_new, "kind": "backfill" if args.backfill else "fit",
                "reduction": args.reduction})
    RESULTS.mkdir(parents=True, exist_ok=True)
    _log_path(args).write_text(json.dumps(log, indent=1) + "\n")


def main(argv=None) -> int:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    start = time.perf_counter()
    started = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    commit = git_commit()
    n_before = len(load_cache(RESULTS / f"{args.name}.jsonl", fingerprint(args))) \
        if args.resume else 0
    if args.report_only:
        records = load_cache(RESULTS / f"{args.name}.jsonl", fingerprint(args))
    elif args.backfill:
        records = backfill(args)
    else:
        records = run(args)
    wanted = {(n, k, N) for n in args.sizes for k in args.experts for N in args.n_traj_for(n)}
    records = [r for r in records if (r["size"], r["expert"], r["n_traj"]) in wanted
               and r["seed"] < args.seeds]
    seconds = time.perf_counter() - start
    if not args.report_only:
        log_invocation(args, started, commit, seconds,
                       args.n_updated if args.backfill else len(records) - n_before)
    md = write_report(args, records, seconds)
    png = plot(args, records)
    print(f"{len(records)} results; wrote {os.path.relpath(md, ROOT)} and "
          f"{os.path.relpath(png, ROOT)} in {seconds:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

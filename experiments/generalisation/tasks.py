"""One task of the study: a data set (grid size, expert kind, N trajectories, seed) fitted with
each prior in the task's list. :func:`run_task` is pure (a dict in, one JSON-able record per
prior out, seeded from the task alone), so any runner (a local pool, a cluster) can run it.
"""

from __future__ import annotations

import hashlib
import math
import time

import torch

import inference

from . import problems
from .config import SETTINGS
from .metrics import score, state_classes


def seed_of(*parts) -> int:
    """A 32-bit seed from any repr-able parts (the same in every process)."""
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:4], "little")


def task_key(task: dict) -> tuple:
    """(size, expert, n_traj, seed) of a task or record: its data set."""
    return task["size"], task["expert"], task["n_traj"], task["seed"]


def record_key(rec: dict) -> tuple:
    """(size, expert, n_traj, seed, prior): what a cached record answers."""
    return (*task_key(rec), rec["prior"])


def _fit(name: str, env, model, demos, info: dict, seed: int) -> tuple:
    """(fit, prior or None, extra fields) of prior ``name`` on ``demos``."""
    em_kwargs = dict(SETTINGS["em"])
    N = len(demos)
    extra: dict = {}
    if name == "uniform":
        prior = None
    elif name == "potts-cv" and N >= 2:
        fit, sel = inference.fit_with_selection(
            model, demos, lambda b: problems.potts(env, b), SETTINGS["potts_values"],
            n_folds=SETTINGS["cv_folds"], seed=seed, **em_kwargs)
        return fit, problems.potts(env, sel.best), {"beta": sel.best, "cv_seconds": sel.seconds}
    elif name == "potts-cv":  # one trajectory: no cross-validation possible
        extra["beta"] = SETTINGS["potts_default"]
        prior = problems.potts(env, extra["beta"])
    elif name in ("goal-true", "goal-marginal"):
        goal = info.get("goal")
        goals = [env.state_of(*goal)] if name == "goal-true" else \
            problems.candidate_goals(env, goal)
        prior = problems.goal_prior(env, goals)
        extra["n_goals"] = len(goals)
    elif name == "regions":
        prior = problems.regions(env)
    else:
        raise ValueError(f"unknown prior {name!r}")
    fit = inference.em(model, demos, prior, seed=seed, **em_kwargs)
    if extra.get("n_goals", 1) > 1:
        top = goals[int(prior.hypothesis_posterior(fit.policy).argmax())]
        extra["map_goal"] = list(env.cell_of(top))
        extra["goal_found"] = goal is not None and extra["map_goal"] == list(goal)
    return fit, prior, extra


def _data(task: dict):
    """(env, model, expert, info, train, test) of a task's data set."""
    n, kind, N, seed = task_key(task)
    env, model = problems.environment(n)
    expert, info = problems.make_expert(env, kind, seed)
    length = SETTINGS["length_per_side"] * n
    train = model.simulate(expert, N, length, seed=seed_of("train", n, kind, N, seed))
    test = model.simulate(expert, SETTINGS["n_test"], length, seed=seed_of("test", n, kind, seed))
    return env, model, expert, info, train, test


def run_task(task: dict) -> list[dict]:
    """Fit every prior in ``task["priors"]`` on the task's data set; one record per prior
    (a failed fit is a record with ``"error"``: one failure must not stop a long study)."""
    env, model, expert, info, train, test = _data(task)
    classes = state_classes(model, train, expert)
    shortest = problems.shortest_path_actions(env, info["goal"], expert) \
        if task["expert"] == "goal" else None
    records = []
    for name in task["priors"]:
        rec = {"size": task["size"], "expert": task["expert"], "n_traj": task["n_traj"],
               "seed": task["seed"], "prior": name, "fingerprint": task["fingerprint"],
               "expert_info": info, "n_states": env.n_states}
        try:
            start = time.perf_counter()
            fit, prior, extra = _fit(name, env, model, train, info, task["seed"])
            rec.update(extra, total_seconds=time.perf_counter() - start, seconds=fit.seconds)
            rec.update(score(fit, prior, expert, classes, env.n_actions, shortest))
            ll = inference.score_trajectories(model, test, fit.policy)
            rec["heldout_ll_per_step"] = float(ll.sum()) / int(test.lengths.sum())
            rec["train_ll_per_step"] = fit.log_likelihood / int(train.lengths.sum())
        except Exception as exc:  # noqa: BLE001 - one failed fit must not stop a long study
            rec["error"] = f"{type(exc).__name__}: {exc}"
        records.append(jsonable(rec))
    return records


def jsonable(rec: dict) -> dict:
    """``rec`` with non-finite floats as JSON can hold them (NaN: None; +-inf: strings)."""
    out = {}
    for k, v in rec.items():
        if isinstance(v, float) and not math.isfinite(v):
            v = None if math.isnan(v) else ("-inf" if v < 0 else "inf")
        out[k] = v
    return out


def init_worker() -> None:
    """One torch thread per worker process."""
    torch.set_num_threads(1)

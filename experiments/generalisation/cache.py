"""The study's plan and its resumable cache: one JSON line per (data set, prior) record.

Kept apart from the runner: :func:`plan` turns a :class:`~.config.Study` and the records done
into task dicts for :func:`~.tasks.run_task`; :func:`run_local` runs them on a local pool and
appends each task's records to the cache as it finishes, so an interrupted run loses at most
the tasks in flight.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

from tqdm import tqdm

from .config import Study
from .problems import available_priors
from .tasks import init_worker, record_key, run_task


def load_cache(path: Path, fp: str) -> list[dict]:
    """The records of fingerprint ``fp`` in the JSONL file ``path`` (the last line of a key
    wins; a line cut off by an interruption is skipped)."""
    if not path.exists():
        return []
    records = {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if rec.get("fingerprint") == fp:
            records[record_key(rec)] = rec
    return list(records.values())


def cost(task: dict) -> float:
    """A rough relative cost (grid side^4 x N x priors), for biggest-first ordering."""
    return task["size"] ** 4 * task["n_traj"] * len(task["priors"])


def plan(study: Study, fp: str, done: Iterable[tuple] = ()) -> list[dict]:
    """The tasks still to run: one per data set with any of its priors not in ``done`` (keys
    of :func:`~.tasks.record_key`), biggest first so that the workers finish together."""
    done = set(done)
    tasks = []
    for n in study.sizes:
        for kind in study.experts:
            for N in study.n_traj_for(n):
                for seed in range(study.seeds):
                    todo = [p for p in available_priors(kind)
                            if p in study.priors and (n, kind, N, seed, p) not in done]
                    if todo:
                        tasks.append({"size": n, "expert": kind, "n_traj": N, "seed": seed,
                                      "priors": todo, "fingerprint": fp})
    return sorted(tasks, key=lambda t: -cost(t))


def append(f, recs: list[dict]) -> None:
    """Write records to the open cache file and make them durable."""
    for rec in recs:
        f.write(json.dumps(rec) + "\n")
    f.flush()
    os.fsync(f.fileno())


def run_local(tasks: list[dict], workers: int, on_done: Callable[[list[dict]], None],
              task_fn: Callable[[dict], list[dict]] = run_task,
              address: str | None = None) -> None:
    """Run ``task_fn`` on each task through :func:`experiments.runner.stream`: ``workers``
    processes (spawned, one torch thread each; one: in this process) or Ray at ``address``;
    ``on_done`` receives each task's records as it finishes."""
    from ..runner import Task, stream

    if workers == 1 and address is None:
        init_worker()
    jobs = [Task(task_fn, {"task": t}) for t in tasks]
    with tqdm(total=len(tasks), desc="fits", unit="task", smoothing=0.05) as bar:
        for _, recs, _ in stream(jobs, min(workers, max(len(jobs), 1)), address):
            on_done(recs)
            bar.update()


def run(study: Study, fp: str, cache: Path, resume: bool, workers: int,
        task_fn: Callable[[dict], list[dict]] = run_task,
        address: str | None = None) -> list[dict]:
    """Fit what the cache lacks (all of it unless ``resume``) with ``task_fn`` and return every
    record of ``fp`` in the cache."""
    cache.parent.mkdir(parents=True, exist_ok=True)
    if not resume and cache.exists():
        cache.unlink()
    records = load_cache(cache, fp)
    tasks = plan(study, fp, {record_key(r) for r in records})
    if records:
        print(f"resuming: {len(records)} cached results, {len(tasks)} tasks to go")
    with open(cache, "a") as f:
        def done(recs):
            append(f, recs)
            records.extend(recs)
        run_local(tasks, workers, done, task_fn, address)
    return records

"""Sweeps of independent tasks: a local process pool by default, Ray when given an address, and a
resumable on-disk cache.

A *task* is a module-level callable and its keyword arguments (JSON-able), returning a JSON-able
result. :func:`run_sweep` runs the tasks not yet in the cache and returns every result in the
order given:

* ``address=None``: a ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes
  (spawned, one torch thread each); ``workers=1`` runs in this process;
* ``address="local"`` starts a local Ray instance (its workers get this process's
  ``sys.path``), ``"auto"`` joins the running cluster, ``"ray://host:port"`` a remote one,
  whose workers must have this project installed (Ray is the optional ``ray`` extra:
  ``pip install 'policy-recognition[ray]'``).

The cache holds one JSON file per finished task, ``<cache>/<key>.json``, where ``key`` is the
SHA-256 of the callable's ``module:qualname`` and its arguments (canonical JSON, sorted keys):
the same task under the same name is never computed twice, and an interrupted sweep loses only
the tasks in flight. Files are written atomically (:func:`pgm.files.atomic_write`); an unreadable
one (not written by this module) is recomputed.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from pgm.errors import ModelError
from pgm.files import atomic_write

__all__ = ["Task", "cache_key", "run_sweep", "stream"]

#: What a cache file says it is.
FORMAT = "policy-recognition sweep task"


@dataclass(frozen=True)
class Task:
    """One unit of a sweep: ``fn(**params)``, with ``fn`` importable by name (module level)."""

    fn: Callable
    params: Mapping

    @property
    def name(self) -> str:
        return f"{self.fn.__module__}:{self.fn.__qualname__}"


def _canonical(params: Mapping, where: str) -> str:
    try:
        return json.dumps(params, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{where}: the arguments must be JSON-able (numbers, strings, lists, "
                         f"dicts) to key the cache: {exc}") from exc


def cache_key(task: Task) -> str:
    """SHA-256 (hex) of the task's callable name and canonical JSON arguments."""
    text = task.name + "\n" + _canonical(task.params, task.name)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _read(path: Path):
    """The cached result of ``path`` as ``(True, result)``, or ``(False, None)``."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return False, None
    if not isinstance(record, dict) or record.get("format") != FORMAT or "result" not in record:
        return False, None
    return True, record["result"]


def _write(path: Path, task: Task, result, seconds: float) -> None:
    record = {"format": FORMAT, "task": task.name, "params": task.params, "result": result,
              "seconds": round(seconds, 4)}
    try:
        text = json.dumps(record, allow_nan=True) + "\n"
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{task.name}({_canonical(task.params, task.name)[:80]}) returned a "
                         f"result that is not JSON-able ({exc}); return numbers, strings, "
                         f"lists and dicts") from exc
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def _timed(fn: Callable, params: dict):
    start = time.perf_counter()
    return fn(**params), time.perf_counter() - start


def _init_worker() -> None:
    """One torch thread per worker (the models are small; threads would fight)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def _pool(todo: list[Task], workers: int):
    """(index, result, seconds) of each task as it finishes, on a spawned process pool."""
    if workers == 1:
        _init_worker()
        for i, task in enumerate(todo):
            yield (i, *_timed(task.fn, dict(task.params)))
        return
    with cf.ProcessPoolExecutor(min(workers, len(todo)), mp_context=mp.get_context("spawn"),
                                initializer=_init_worker) as pool:
        futures = {pool.submit(_timed, t.fn, dict(t.params)): i for i, t in enumerate(todo)}
        for future in cf.as_completed(futures):
            yield (futures[future], *future.result())


def _ray(todo: list[Task], address: str, workers: int | None):
    """(index, result, seconds) of each task as it finishes, on Ray at ``address``."""
    try:
        import ray
    except ImportError:
        raise ModelError(f"address={address!r} runs the sweep on Ray, which is not installed; "
                         f"pip install 'policy-recognition[ray]' (or run without an address "
                         f"for the local process pool)") from None
    if not ray.is_initialized():
        kwargs = {}
        if address == "local":  # workers on this machine import what this process imports
            kwargs = {"num_cpus": workers, "runtime_env": {"env_vars": {
                "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}}}
        ray.init(address=None if address == "local" else address, include_dashboard=False,
                 log_to_driver=False, **kwargs)
    remote = ray.remote(num_cpus=1)(_timed)
    refs = {remote.remote(t.fn, dict(t.params)): i for i, t in enumerate(todo)}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield (refs[done[0]], *ray.get(done[0]))


def _check_address(address) -> None:
    if address is None or address in ("local", "auto"):
        return
    if not isinstance(address, str) or not (address.startswith("ray://") or ":" in address):
        raise ModelError(f"address must be None (local process pool), 'local', 'auto', "
                         f"'ray://HOST:PORT' or 'HOST:PORT', got {address!r:.80}")


def stream(tasks: list[Task], workers: int = 1, address: str | None = None):
    """Yield ``(index, result, seconds)`` of each task as it finishes (no cache): on a process
    pool of ``workers`` (one: in this process) or on Ray at ``address``."""
    _check_address(address)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ModelError(f"workers must be a positive integer, got {workers!r}")
    if not tasks:
        return iter(())
    return _pool(tasks, workers) if address is None else _ray(tasks, address, workers)


def run_sweep(tasks: Iterable[Task], cache: str | os.PathLike | None = None, *,
              workers: int | None = None, address: str | None = None,
              progress: bool = True, desc: str = "tasks") -> list:
    """Run every task not yet in ``cache`` and return all results, in the order of ``tasks``.

    Args:
        tasks: :class:`Task` s (module-level callables, JSON-able keyword arguments).
        cache: a directory of one JSON file per finished task (created if missing), or None
            for no cache.
        workers: processes (default: the CPUs available); with Ray, the CPUs of a local
            instance.
        address: None (process pool), ``"local"``, ``"auto"`` or ``"ray://HOST:PORT"``.
        progress: a tqdm bar over the tasks to run; desc: its label.

    Returns:
        The list of results (cached ones read back from their JSON files).
    """
    tasks = list(tasks)
    for t in tasks:
        if not isinstance(t, Task) or not callable(t.fn) or not isinstance(t.params, Mapping):
            raise ModelError(f"each task must be a Task(fn, params) with params a mapping, got "
                             f"{t!r:.80}")
    _check_address(address)
    workers = len(os.sched_getaffinity(0)) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ModelError(f"workers must be a positive integer, got {workers!r}")
    folder = None if cache is None else Path(cache)
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    keys = [cache_key(t) for t in tasks]
    results, todo, where = [None] * len(tasks), [], []
    for i, (task, key) in enumerate(zip(tasks, keys, strict=True)):
        found, value = _read(folder / f"{key}.json") if folder is not None else (False, None)
        if found:
            results[i] = value
        else:
            todo.append(task)
            where.append(i)
    if progress and len(todo) < len(tasks):
        print(f"{desc}: {len(tasks) - len(todo)} of {len(tasks)} cached, {len(todo)} to run",
              flush=True)
    if not todo:
        return results
    with tqdm(total=len(todo), desc=desc, unit="task", disable=not progress) as bar:
        for j, value, seconds in stream(todo, workers, address):
            if folder is not None:
                _write(folder / f"{keys[where[j]]}.json", todo[j], value, seconds)
            results[where[j]] = value
            bar.update()
    return results

"""experiments.runner: a sweep on the process pool, resumption from the cache, local Ray."""

import json
import math

import pytest

from experiments.runner import Task, cache_key, run_sweep
from pgm.errors import ModelError


def power(base, exponent):
    """A module-level task (picklable by name): base ** exponent, and the process that ran it."""
    import os

    return {"value": base ** exponent, "pid": os.getpid()}


def _tasks(n=6):
    return [Task(power, {"base": b, "exponent": 2}) for b in range(n)]


def test_pool_sweep_returns_results_in_order_and_caches_each(tmp_path):
    out = run_sweep(_tasks(), tmp_path, workers=2, progress=False)
    assert [r["value"] for r in out] == [b * b for b in range(6)]
    files = sorted(tmp_path.glob("*.json"))
    assert len(files) == 6
    record = json.loads((tmp_path / f"{cache_key(_tasks()[3])}.json").read_text())
    assert record["params"] == {"base": 3, "exponent": 2} and record["result"]["value"] == 9


def test_second_run_recomputes_nothing(tmp_path, capsys):
    first = run_sweep(_tasks(4), tmp_path, workers=1, progress=False)
    # a cached result is read back as written: the pid of the first run survives
    again = run_sweep(_tasks(4) + [Task(power, {"base": 9, "exponent": 2})], tmp_path,
                      workers=1, progress=True)
    assert again[:4] == first
    assert again[4]["value"] == 81
    assert "4 of 5 cached, 1 to run" in capsys.readouterr().out


def test_key_depends_on_every_argument_not_their_order():
    a = Task(power, {"base": 2, "exponent": 3})
    assert cache_key(a) == cache_key(Task(power, {"exponent": 3, "base": 2}))
    assert cache_key(a) != cache_key(Task(power, {"base": 2, "exponent": 4}))


def test_corrupt_cache_file_is_recomputed(tmp_path):
    task = _tasks(1)[0]
    (tmp_path / f"{cache_key(task)}.json").write_text('{"format": "policy-recognition swe')
    assert run_sweep([task], tmp_path, workers=1, progress=False)[0]["value"] == 0


def test_clear_errors():
    with pytest.raises(ModelError, match="JSON-able"):
        cache_key(Task(power, {"base": object(), "exponent": 1}))
    with pytest.raises(ModelError, match="address must be"):
        run_sweep(_tasks(1), None, address="nowhere", progress=False)
    with pytest.raises(ModelError, match="workers must be"):
        run_sweep(_tasks(1), None, workers=0, progress=False)
    with pytest.raises(ModelError, match="Task"):
        run_sweep([(power, {})], None, progress=False)


def test_float_results_round_trip_exactly(tmp_path):
    task = Task(power, {"base": 2.0, "exponent": 0.5})
    first = run_sweep([task], tmp_path, workers=1, progress=False)
    assert first[0]["value"] == math.sqrt(2.0)
    assert run_sweep([task], tmp_path, workers=1, progress=False) == first


def test_local_ray_sweep(tmp_path):
    ray = pytest.importorskip("ray")
    try:
        out = run_sweep(_tasks(3), tmp_path, workers=1, address="local", progress=False)
    finally:
        ray.shutdown()
    assert [r["value"] for r in out] == [0, 1, 4]
    assert len(list(tmp_path.glob("*.json"))) == 3

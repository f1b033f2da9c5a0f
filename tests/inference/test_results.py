"""Result files (:mod:`inference.results`) and reproducibility.

* ``inference.save`` / ``inference.load`` (and the aliases ``save_fit`` / ``load_fit``) round
  trip every field exactly (float64 bit for bit, int64 policies, stochastic tables, the prior
  and its latent state), write atomically, never unpickle, and turn truncated, corrupt,
  mistyped or inconsistent files into ModelErrors that name the file and the field;
* files of format version 1 still load;
* the same seed gives bit-identical EM fits, simulations and posterior samples, in this process
  and in a fresh one.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import struct
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import inference
import models.priors
import pgm
from cli import experts
from inference.em import EMResult
from inference.results import FORMAT, FORMAT_VERSION, FitRecord, fit_to_dict, load_fit, save_fit
from models import GaussianObservation, GridWorld, NeighborNoise, PolicyRecognition
from models.priors import Dirichlet, Potts, Regions, RegionState
from pgm.errors import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")


def bits(x: float) -> bytes:
    """The float64 bit pattern (distinguishes -0.0 from 0.0; NaN-safe equality)."""
    return struct.pack("<d", x)


def same_floats(a, b) -> bool:
    return len(a) == len(b) and all(bits(x) == bits(y) for x, y in zip(a, b, strict=True))


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def problem():
    env = GridWorld(3, 4, walls=[(1, 1)], slip=0.1)
    model = PolicyRecognition(env, NeighborNoise(env, 0.75))
    true = experts.goal_policy(env, (0, 3))
    demos = model.simulate(true, 5, 12, seed=3)
    return model, demos, true


@pytest.fixture(scope="module")
def fitted(problem):
    """A MAP fit (Potts prior) with a learned initial, so every field is non-trivial."""
    model, demos, _ = problem
    prior = Potts(model.env.neighbors, beta=0.5)
    result = inference.em(model, demos, prior=prior, n_restarts=3, seed=11, learn_initial=True,
                          max_iter=30)
    return model, demos, prior, result


def saved(tmp_path, fitted, name="fit.json", **extra) -> Path:
    model, _, prior, result = fitted
    path = tmp_path / name
    save_fit(path, result, model, prior=prior, extra=extra or None)
    return path


def assert_same_result(record: FitRecord, result: EMResult) -> None:
    assert record.policy.dtype == torch.int64 and torch.equal(record.policy, result.policy)
    assert record.initial.dtype == torch.float64
    assert torch.equal(record.initial, result.initial)
    assert bits(record.log_likelihood) == bits(result.log_likelihood)
    assert bits(record.log_posterior) == bits(result.log_posterior)
    for name in ("history", "soft_history", "restarts"):
        assert same_floats(getattr(record, name), getattr(result, name)), name
    assert record.converged is bool(result.converged) and record.n_iter == result.n_iter
    assert record.seed == result.seed and bits(record.seconds) == bits(result.seconds)


# ----------------------------------------------------------------------------- round trip
def test_round_trip_is_exact(tmp_path, fitted):
    model, demos, prior, result = fitted
    assert result.soft_history and len(result.restarts) == 3  # the fields are exercised
    assert not torch.equal(result.initial, model.initial)  # learned: not the uniform start
    path = saved(tmp_path, fitted, accuracy={"all": 0.75, "unvisited": math.nan},
                 true_policy=torch.arange(model.n_states) % 4)
    record = load_fit(path)
    assert_same_result(record, result)
    assert record.model_description == result.model.describe()
    assert record.action_names == model.env.action_names
    assert record.prior["kind"] == "potts" and record.prior["beta"] == 0.5
    rebuilt = record.rebuild_prior()
    assert isinstance(rebuilt, Potts) and rebuilt.describe() == prior.describe()
    assert record.extra == {"accuracy": {"all": 0.75, "unvisited": None},
                            "true_policy": (torch.arange(model.n_states) % 4).tolist()}
    assert record.path == path
    again = record.result
    assert_same_result(load_fit(save_fit(tmp_path / "again.json", again, prior=prior)), result)


def test_file_is_plain_json_with_provenance(tmp_path, fitted):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())  # any JSON reader, no package needed
    assert data["format"] == FORMAT and data["format_version"] == FORMAT_VERSION
    assert data["kind"] == "em" and data["timestamp"].endswith("+00:00")
    assert data["result"]["seed"] == 11 and data["result"]["policy"]["dtype"] == "int64"
    record = load_fit(path)
    for name in ("torch", "pyro-ppl", "numpy", "policy-recognition"):
        assert record.versions[name] == version(name)
    assert record.versions["python"].count(".") == 2
    assert record.seed == 11 and record.timestamp == data["timestamp"]
    assert fit_to_dict(fitted[3], fitted[0])["result"]["policy"] == data["result"]["policy"]


def test_record_rebuilds_the_model_with_the_same_log_likelihoods(tmp_path, fitted):
    model, demos, _, result = fitted
    record = load_fit(saved(tmp_path, fitted))
    rebuilt = record.model()  # the fitted model: its learned initial distribution included
    assert torch.equal(rebuilt.initial, result.initial)
    assert not torch.equal(rebuilt.initial, model.initial)
    assert torch.equal(rebuilt.log_likelihood(demos, record.policy),
                       result.model.log_likelihood(demos, result.policy))
    assert float(rebuilt.log_likelihood(demos, record.policy).sum()) == result.log_likelihood


finite64 = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None)
@given(history=st.lists(finite64, min_size=1, max_size=8),
       restarts=st.lists(st.one_of(finite64, st.just(-math.inf)), max_size=5),
       ll=finite64, seconds=st.floats(min_value=0, max_value=1e300),
       seed=st.one_of(st.none(), st.integers(0, 2**63 - 1)))
def test_any_float64_round_trips_bit_for_bit(tmp_path_factory, problem, history, restarts, ll,
                                             seconds, seed):
    """repr-exact JSON: subnormals, 1e308, -0.0 and -inf (as null) all come back exactly."""
    model = problem[0]
    S = model.n_states
    initial = torch.rand(S, dtype=torch.float64) + 1e-300
    initial = initial / initial.sum()
    result = EMResult(policy=torch.randint(0, 4, (S,)), log_likelihood=ll, log_posterior=-math.inf,
                      history=history, converged=False, n_iter=len(history), initial=initial,
                      soft_history=[5e-324, -0.0, 1e308], restarts=restarts, seed=seed,
                      seconds=seconds)
    path = tmp_path_factory.mktemp("fit") / "fit.json"
    assert_same_result(load_fit(save_fit(path, result, model)), result)


def test_region_state_round_trips_through_its_prior(tmp_path, problem):
    model = problem[0]
    S = model.n_states
    prior = Regions(model.env.neighbors, 3, beta=1.0)
    state = RegionState(torch.arange(S) % 3, torch.tensor([0, 3, 1]))
    policy = torch.zeros(S, dtype=torch.long)
    log_lik = -1.0
    result = EMResult(policy=policy, log_likelihood=log_lik,
                      log_posterior=log_lik + prior.log_joint(policy, state, 4), history=[-2.0],
                      converged=True, n_iter=1, initial=model.initial, prior_state=state)
    record = load_fit(save_fit(tmp_path / "r.json", result, model, prior=prior))
    assert isinstance(record.prior_state, RegionState)
    assert torch.equal(record.prior_state.labels, state.labels)
    assert torch.equal(record.prior_state.actions, state.actions)
    with pytest.raises(ModelError, match="latent state"):  # a state needs its prior to be saved
        save_fit(tmp_path / "r2.json", result, model)


def test_stochastic_fit_round_trips(tmp_path, problem):
    model, demos, _ = problem
    result = inference.em(model, demos, prior=Dirichlet(2.0), max_iter=5)
    assert result.policy.shape == (model.n_states, model.n_actions)
    record = inference.load(inference.save(tmp_path / "d.json", result, prior=Dirichlet(2.0)))
    assert torch.equal(record.policy, result.policy) and record.policy.dtype == torch.float64
    assert torch.equal(record.departures, result.departures)
    assert torch.equal(record.determined, result.determined)


def test_the_prior_is_recorded_and_rebuilt_for_every_kind(tmp_path, problem):
    """Issue 9 item 8: the file records the prior and its hyperparameters (not null)."""
    model, demos, _ = problem
    env = model.env
    for prior in (models.priors.Uniform(), models.priors.Categorical([0.1, 0.2, 0.3, 0.4]),
                  Potts(env.neighbors, 2.0, solver="icm"), Regions(env.neighbors, 2, beta=0.5),
                  models.priors.RegionsCRP(env.neighbors, alpha=0.5),
                  models.priors.GoalDirected(env, [0, 3], beta=2.0)):
        result = inference.em(model, demos, prior, max_iter=3, polish=False, search="local")
        record = load_fit(save_fit(tmp_path / "p.json", result, prior=prior))
        assert record.prior == prior.describe()
        assert record.rebuild_prior().describe() == prior.describe()
        assert record.log_posterior == result.log_posterior


def test_unknown_fields_are_kept(tmp_path, fitted):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())
    data["from_the_future"] = {"anything": [1, 2, 3]}
    path.write_text(json.dumps(data))
    assert load_fit(path).extra == {"from_the_future": {"anything": [1, 2, 3]}}


def test_format_version_1_files_load(tmp_path, problem):
    """The fit.json of the first stage: the fields at the top level, no kind, no result."""
    model = problem[0]
    S = model.n_states
    data = {"format": "policy-recognition fit", "format_version": 1,
            "policy": [1] * S, "log_likelihood": -3.5, "log_posterior": -3.5,
            "history": [-4.0, -3.5], "soft_history": [-5.0], "restarts": [None, -3.5],
            "converged": True, "n_iter": 2, "seed": 3, "seconds": 0.25,
            "initial": model.initial.tolist(), "prior_state": None,
            "model": {k: v for k, v in model.describe().items() if k != "kind"},
            "action_names": model.env.action_names,
            "prior": {"class": "Potts", "module": "models.priors.potts", "params": {}},
            "versions": {}, "timestamp": None, "accuracy": {"all": 1.0}}
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(data))
    record = load_fit(path)
    assert torch.equal(record.policy, torch.ones(S, dtype=torch.long))
    assert record.restarts == [-math.inf, -3.5] and record.seed == 3
    assert record.prior is None and record.extra["prior_v1"]["class"] == "Potts"
    assert record.extra["accuracy"] == {"all": 1.0}
    assert isinstance(record.model(), PolicyRecognition)


# ----------------------------------------------------------------------------- atomic writes
def test_interrupted_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, fitted,
                                                                      monkeypatch):
    path = saved(tmp_path, fitted)
    before = path.read_bytes()
    for error in (KeyboardInterrupt, OSError(28, "No space left on device")):
        def fail(*args, error=error, **kwargs):
            raise error

        with monkeypatch.context() as patch:
            patch.setattr(os, "replace", fail)
            with pytest.raises(type(error) if isinstance(error, OSError) else error):
                saved(tmp_path, fitted, note="new")
        assert path.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]
    assert "note" not in load_fit(path).extra


def test_bad_arguments_fail_before_touching_the_disk(tmp_path, fitted):
    model, _, _, result = fitted
    path = saved(tmp_path, fitted)
    before = path.read_bytes()
    cases = [
        ((path, result, model), {"extra": {"result": [1]}}, "overwrite"),
        ((path, result, model), {"extra": {"f": object()}}, "extra['f']"),
        ((path, result, model), {"extra": {"a": np.array([None], dtype=object)}}, "object"),
        ((path, "not a result", model), {}, "not a registered result kind"),
        ((path, EMResult(result.policy, -1.0, -1.0, [-1.0], True, 1, model.initial),
          "not a model"), {}, "models.PolicyModel"),
        ((path, EMResult(result.policy, math.nan, -1.0, [-1.0], True, 1, model.initial), model),
         {}, "log_likelihood is nan"),
        ((path, EMResult(result.policy, -1.0, -1.0, [math.inf], True, 1, model.initial), model),
         {}, "history[0] is inf"),
        ((tmp_path / "missing" / "fit.json", result, model), {}, "does not exist"),
    ]
    for args, kwargs, message in cases:
        with pytest.raises(ModelError, match=re.escape(message)):
            save_fit(*args, **kwargs)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]


# ----------------------------------------------------------------------------- corrupt files
def test_every_truncation_is_a_model_error_naming_the_file(tmp_path, fitted):
    text = saved(tmp_path, fitted).read_text()
    path = tmp_path / "cut.json"
    cuts = sorted(set(range(0, len(text) - 2, max(1, len(text) // 150))) | {0, 1, len(text) - 3})
    for cut in cuts:
        path.write_text(text[:cut])
        with pytest.raises(ModelError) as info:
            load_fit(path)
        assert str(path) in str(info.value)
    path.write_text(text[: len(text) // 2])
    path.write_text(text[: len(text.rstrip()) - 1])
    with pytest.raises(ModelError, match="truncated"):
        load_fit(path)


REQUIRED = ("result.policy", "result.log_likelihood", "result.log_posterior",
            "result.history", "result.converged", "result.n_iter", "model", "result")
CORRUPT = {
    "result.policy": ["a", [], {"dtype": "float32", "shape": [11], "data": [0] * 11},
                      {"dtype": "int64", "shape": [3], "data": [0, 1, 2]},
                      {"dtype": "int64", "shape": [11], "data": [9] * 11},
                      {"dtype": "int64", "shape": [11], "data": [10**30] * 11},
                      {"dtype": "int64", "shape": [11], "data": [True] * 11}, None],
    "result.initial": ["x", {"dtype": "float64", "shape": [2], "data": [1.0]}],
    "result.log_likelihood": ["-3", [1.0], True, 1e999, 10**400],
    "result.log_posterior": [{}, "nan", 0.0],
    "result.history": [3.0, ["x"], [1e999], [10**30]],
    "result.soft_history": [{"a": 1}, [True]],
    "result.restarts": ["-inf", [[1.0]]],
    "result.converged": [1, "yes", None],
    "result.n_iter": [1.5, -1, "3", True, 10**30],
    "result.seed": [1.5, "0", [0], 10**30],
    "result.seconds": [-1.0, "1", None, 10**400],
    "result.prior_state": [{"labels": "x", "actions": []}, [1, 2]],
    "model": [None, [], "gridworld", {"environment": {}},
              {"environment": {"kind": "gridworld"}}, {"kind": "this:module"}],
    "action_names": ["up", [1, 2]],
    "versions": [[], {"torch": 2}],
    "timestamp": [0],
    "format": ["something else"],
    "format_version": [0, "1", 99],
    "kind": ["pickle", None, 3],
    "prior": [[1], "Potts", {"kind": "os.system"}, {"kind": "potts", "beta": -1, "edges": []}],
}


def _edit(data: dict, key: str, value=...):
    """Set (or, with no value, delete) a top-level or ``result.``-prefixed entry."""
    where, name = (data["result"], key[7:]) if key.startswith("result.") else (data, key)
    if value is ...:
        del where[name]
    else:
        where[name] = value


@pytest.mark.parametrize("key", REQUIRED)
def test_a_missing_field_is_named(tmp_path, fitted, key):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())
    _edit(data, key)
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match=re.escape(str(path))) as info:
        load_fit(path)
    assert repr(key) in str(info.value) or "'result'" in str(info.value)


@pytest.mark.parametrize("key", sorted(CORRUPT))
def test_a_corrupt_field_is_named(tmp_path, fitted, key):
    path = saved(tmp_path, fitted)
    for bad in CORRUPT[key]:
        data = json.loads(saved(tmp_path, fitted).read_text())
        _edit(data, key, bad)
        path.write_text(json.dumps(data))
        with pytest.raises(ModelError) as info:
            load_fit(path)
        message = str(info.value)
        assert str(path) in message, (key, bad, message)
        name = key.split(".")[-1]
        assert name in message or key in ("format_version", "kind"), (key, bad, message)


@pytest.mark.parametrize("content", [
    b"", b"\x00\x01\x02garbage", b"\xff\xfe not utf-8", b"[1, 2, 3]", b"null", b'"text"',
    b"{" * 100_000, b'{"policy": ' + b"1" * 5000 + b"}", b"NaN", b"{}",
])
def test_not_a_fit_file(tmp_path, content):
    path = tmp_path / "bad.json"
    path.write_bytes(content)
    with pytest.raises(ModelError) as info:
        load_fit(path)
    assert str(path) in str(info.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ModelError, match="no such result file"):
        load_fit(tmp_path / "nope.json")
    with pytest.raises(ModelError, match="is a directory, not a result file"):
        load_fit(tmp_path)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(ModelError, match="FIFO"):  # refused without waiting for a writer
        load_fit(fifo)


def test_loading_never_unpickles(tmp_path, fitted, monkeypatch):
    """JSON parsing only: a pickle or an npz with a pickled object array is refused, and
    pickle is never called (nor np.load, which could unpickle)."""
    good = saved(tmp_path, fitted)
    evil = tmp_path / "evil.json"
    evil.write_bytes(pickle.dumps({"policy": [0]}))
    npz = tmp_path / "objects.json"
    with npz.open("wb") as f:
        np.savez(f, policy=np.array([{"a": 1}], dtype=object))

    def forbidden(*args, **kwargs):
        raise AssertionError("load_fit must not unpickle or np.load")

    for module, name in ((pickle, "load"), (pickle, "loads"), (pickle, "Unpickler"),
                         (np, "load")):
        monkeypatch.setattr(module, name, forbidden)
    assert load_fit(good).policy.dtype == torch.int64
    for path in (evil, npz):
        with pytest.raises(ModelError, match=re.escape(str(path))):
            load_fit(path)


def test_bad_model_description_is_reported_by_model(tmp_path, fitted):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())
    data["model"]["environment"] = {"kind": "gridworld", "height": -2, "width": 3}
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match="height"):  # the model is rebuilt to check the fit
        load_fit(path)


# ----------------------------------------------------------------------------- reproducibility
def test_em_with_the_same_seed_is_bit_identical(problem):
    model, demos, _ = problem
    noisy = PolicyRecognition(model.env, NeighborNoise(model.env, 0.5))
    runs = [inference.em(noisy, demos, n_restarts=4, seed=7, max_iter=20) for _ in range(2)]
    a, b = runs
    assert torch.equal(a.policy, b.policy) and torch.equal(a.initial, b.initial)
    assert bits(a.log_posterior) == bits(b.log_posterior)
    for name in ("history", "soft_history", "restarts"):
        assert same_floats(getattr(a, name), getattr(b, name)), name
    assert a.n_iter == b.n_iter and a.converged == b.converged and a.seed == b.seed == 7


CHILD = """
import json, sys, torch
import inference
from cli import experts
from models import GridWorld, NeighborNoise, PolicyRecognition
env = GridWorld(3, 4, walls=[(1, 1)], slip=0.1)
model = PolicyRecognition(env, NeighborNoise(env, 0.75))
demos = model.simulate(experts.goal_policy(env, (0, 3)), 5, 12, seed=3)
noisy = PolicyRecognition(env, NeighborNoise(env, 0.5))
fit = inference.em(noisy, demos, n_restarts=4, seed=7, max_iter=20)
print(json.dumps({"policy": fit.policy.tolist(), "restarts": [repr(x) for x in fit.restarts],
                  "obs": [y.tolist() for y in demos.observations]}))
"""


def test_seeds_reproduce_across_processes(problem):
    """A fresh interpreter (other hash seed, other torch state) gets the same data and fit."""
    model, demos, _ = problem
    noisy = PolicyRecognition(model.env, NeighborNoise(model.env, 0.5))
    fit = inference.em(noisy, demos, n_restarts=4, seed=7, max_iter=20)
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                         check=True, env=env, cwd=Path(__file__).parents[2]).stdout
    child = json.loads(out)
    assert child["obs"] == [y.tolist() for y in demos.observations]
    assert child["policy"] == fit.policy.tolist()
    assert child["restarts"] == [repr(x) for x in fit.restarts]


def test_simulate_with_the_same_seed_is_bit_identical(problem):
    model, _, true = problem
    a, b = (model.simulate(true, 4, 9, seed=123) for _ in range(2))
    for name in ("observations", "states", "actions"):
        assert all(torch.equal(x, y) for x, y in zip(getattr(a, name), getattr(b, name),
                                                     strict=True)), name
    c = model.simulate(true, 4, 9, seed=124)
    assert not all(torch.equal(x, y) for x, y in zip(a.states, c.states, strict=True))
    gauss = PolicyRecognition(model.env, GaussianObservation(model.env, 0.4))
    g1, g2 = (gauss.simulate(true, 2, 5, seed=9) for _ in range(2))
    assert all(torch.equal(x, y) for x, y in zip(g1.observations, g2.observations, strict=True))


def test_sample_paths_with_generators_seeded_alike_are_identical(problem):
    model, demos, true = problem
    pot = model.potentials(demos, true)
    draws = [pgm.sample_paths(*pot, num_samples=50, generator=torch.Generator().manual_seed(5))
             for _ in range(2)]
    assert draws[0].dtype == torch.int64 and torch.equal(draws[0], draws[1])
    other = pgm.sample_paths(*pot, num_samples=50, generator=torch.Generator().manual_seed(6))
    assert not torch.equal(draws[0], other)

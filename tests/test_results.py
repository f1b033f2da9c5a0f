"""Fit files (:mod:`inference.results`) and reproducibility.

* ``save_fit`` / ``load_fit`` round trip every field exactly (float64 bit for bit, int64
  policies), write atomically, never unpickle, and turn truncated, corrupt or mistyped files
  into ModelErrors that name the file and the field;
* the same seed gives bit-identical EM fits, simulations and posterior samples.
"""

from __future__ import annotations

import json
import math
import pickle
import re
import struct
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
from models.priors import Potts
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
    assert record.model_description == model.describe()
    assert record.action_names == model.env.action_names
    assert record.prior["class"] == "Potts" and record.prior["params"]["beta"] == 0.5
    assert record.extra == {"accuracy": {"all": 0.75, "unvisited": None},
                            "true_policy": (torch.arange(model.n_states) % 4).tolist()}
    assert record.path == path
    again = record.result()
    assert_same_result(load_fit(save_fit(tmp_path / "again.json", again, model)), result)


def test_file_is_plain_json_with_provenance(tmp_path, fitted):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())  # any JSON reader, no package needed
    assert data["format"] == FORMAT and data["format_version"] == FORMAT_VERSION
    assert data["seed"] == 11 and data["timestamp"].endswith("+00:00")
    record = load_fit(path)
    for name in ("torch", "pyro-ppl", "numpy", "policy-recognition"):
        assert record.versions[name] == version(name)
    assert record.versions["python"].count(".") == 2
    assert record.seed == 11 and record.timestamp == data["timestamp"]
    assert fit_to_dict(fitted[3], fitted[0])["policy"] == data["policy"]


def test_record_rebuilds_the_model_with_the_same_log_likelihoods(tmp_path, fitted):
    model, demos, _, result = fitted
    record = load_fit(saved(tmp_path, fitted))
    rebuilt = record.model()
    assert torch.equal(rebuilt.log_likelihood(demos, record.policy),
                       model.log_likelihood(demos, result.policy))
    learned = record.fitted_model()
    assert torch.equal(learned.initial, result.initial)
    assert float(learned.log_likelihood(demos, record.policy).sum()) == result.log_likelihood


finite64 = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=60, deadline=None)
@given(history=st.lists(finite64, min_size=1, max_size=8),
       restarts=st.lists(st.one_of(finite64, st.just(-math.inf)), max_size=5),
       ll=finite64, seconds=st.floats(min_value=0, max_value=1e300),
       seed=st.one_of(st.none(), st.integers(0, 2**80)))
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


def test_region_state_round_trips(tmp_path, problem):
    RegionState = getattr(models.priors, "RegionState", None)
    if RegionState is None:
        pytest.skip("no regions priors in this checkout")
    model = problem[0]
    S = model.n_states
    state = RegionState(torch.arange(S) % 3, torch.tensor([0, 3, 1]))
    result = EMResult(policy=torch.zeros(S, dtype=torch.long), log_likelihood=-1.0,
                      log_posterior=-2.0, history=[-2.0], converged=True, n_iter=1,
                      initial=model.initial, prior_state=state)
    record = load_fit(save_fit(tmp_path / "r.json", result, model))
    assert isinstance(record.prior_state, RegionState)
    assert torch.equal(record.prior_state.labels, state.labels)
    assert torch.equal(record.prior_state.actions, state.actions)


def test_unknown_fields_are_kept_and_legacy_files_load(tmp_path, fitted):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())
    data["from_the_future"] = {"anything": [1, 2, 3]}
    path.write_text(json.dumps(data))
    assert load_fit(path).extra == {"from_the_future": {"anything": [1, 2, 3]}}
    # the fit.json of earlier releases: no format, versions, soft_history or timestamp
    for key in ("format", "format_version", "versions", "timestamp", "soft_history", "prior",
                "prior_state", "action_names"):
        del data[key]
    data["restarts"] = [None, data["log_posterior"]]
    path.write_text(json.dumps(data))
    record = load_fit(path)
    assert record.restarts[0] == -math.inf and record.versions == {} and record.soft_history == []


# ----------------------------------------------------------------------------- atomic writes
def test_interrupted_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, fitted,
                                                                      monkeypatch):
    path = saved(tmp_path, fitted)
    before = path.read_bytes()

    def half_then_interrupt(f, text):
        f.write(text[: len(text) // 2].encode())
        raise KeyboardInterrupt

    monkeypatch.setattr(inference.results, "_write", half_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        saved(tmp_path, fitted, note="new")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]

    def disk_full(f, text):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(inference.results, "_write", disk_full)
    with pytest.raises(OSError):
        saved(tmp_path, fitted, note="new")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]
    assert "note" not in load_fit(path).extra


def test_bad_arguments_fail_before_touching_the_disk(tmp_path, fitted):
    model, _, _, result = fitted
    path = saved(tmp_path, fitted)
    before = path.read_bytes()
    cases = [
        ((path, result, model), {"extra": {"policy": [1]}}, "overwrite"),
        ((path, result, model), {"extra": {"f": object()}}, "extra['f']"),
        ((path, result, model), {"extra": {"a": np.array([None], dtype=object)}}, "object"),
        ((path, "not a result", model), {}, "EMResult"),
        ((path, result, "not a model"), {}, "PolicyRecognition"),
        ((path, EMResult(torch.zeros(3, dtype=torch.long), -1.0, -1.0, [-1.0], True, 1,
                         model.initial), model), {}, "result.policy"),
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
    with pytest.raises(ModelError, match="truncated"):
        load_fit(path)


REQUIRED = ("policy", "log_likelihood", "log_posterior", "history", "converged", "n_iter",
            "initial", "model")
CORRUPT = {
    "policy": ["a", [], [0.5, 1], [-1, 0], [True], {"0": 1}, None],
    "initial": [[0.5], "x", [2.0] * 11, [None] * 11],
    "log_likelihood": ["-3", [1.0], True, 1e999],
    "log_posterior": [{}, "nan"],
    "history": [3.0, ["x"], [1e999]],
    "soft_history": [{"a": 1}, [True]],
    "restarts": ["-inf", [[1.0]]],
    "converged": [1, "yes", None],
    "n_iter": [1.5, -1, "3", True],
    "seed": [1.5, "0", [0]],
    "seconds": [-1.0, "1", None],
    "model": [None, [], "gridworld", {"environment": {}},
              {"environment": {"kind": "gridworld"}}],
    "action_names": ["up", [1, 2]],
    "versions": [[], {"torch": 2}],
    "timestamp": [0],
    "format": ["something else"],
    "format_version": [0, "1", 99],
    "prior": [[1], "Potts"],
    "prior_state": [{"labels": "x", "actions": []}, {"labels": [-1], "actions": [0]}],
}


@pytest.mark.parametrize("key", REQUIRED)
def test_a_missing_field_is_named(tmp_path, fitted, key):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())
    del data[key]
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match=re.escape(f"{path}: field '{key}' is missing")):
        load_fit(path)


@pytest.mark.parametrize("key", sorted(CORRUPT))
def test_a_corrupt_field_is_named(tmp_path, fitted, key):
    path = saved(tmp_path, fitted)
    data = json.loads(path.read_text())
    if key == "initial":
        CORRUPT[key][2] = [2.0] * len(data["policy"])
        CORRUPT[key][3] = [None] * len(data["policy"])
    for bad in CORRUPT[key]:
        data[key] = bad
        path.write_text(json.dumps(data))
        with pytest.raises(ModelError) as info:
            load_fit(path)
        message = str(info.value)
        assert str(path) in message, (key, bad, message)
        assert repr(key) in message or key == "format_version", (key, bad, message)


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
    with pytest.raises(ModelError, match="no such fit file"):
        load_fit(tmp_path / "nope.json")
    with pytest.raises(ModelError, match="directory"):
        load_fit(tmp_path)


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
    record = load_fit(path)  # the structure is fine; rebuilding fails clearly
    with pytest.raises(ModelError, match="height"):
        record.model()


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

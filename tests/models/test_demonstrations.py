"""Tests of models.Demonstrations: construction, views and the .npz / .csv files."""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pytest
import torch

from models import (
    Demonstrations,
    GaussianObservation,
    GridWorld,
    NeighborNoise,
    PolicyRecognition,
    model_from_description,
)
from models.demonstrations import atomic_write
from pgm import ModelError

pytestmark = pytest.mark.usefixtures("torch_single_thread")

F64 = torch.float64
META = {"model": {"nested": [1, 2.5, None]}, "note": "line one\nline two, \"quoted\" é",
        "seed": 7}


def discrete(with_truth: bool = True, meta=None) -> Demonstrations:
    obs = [np.array([0, -1, 3, 2, -1]), np.array([1]), np.array([-1, -1, -1]), np.array([4, 0])]
    states = [np.array([0, 1, 3, 2, 2]), np.array([1]), np.array([0, 0, 1]), np.array([4, 0])]
    actions = [np.array([1, 3, 0, 0, 2]), np.array([2]), np.array([1, 1, 0]), np.array([3, 3])]
    if not with_truth:
        return Demonstrations(obs, meta=meta)
    return Demonstrations(obs, states, actions, meta=meta)


def continuous(with_truth: bool = True, meta=None) -> Demonstrations:
    nan = math.nan
    obs = [np.array([[0.5, 1.25], [nan, nan], [1e-300, -1 / 3], [1e300, -0.0]]),
           np.array([[nan, nan]]),
           np.array([[2.0, 7.0], [math.pi, math.e], [nan, nan]])]
    states = [np.array([0, 1, 2, 3]), np.array([5]), np.array([1, 1, 0])]
    actions = [np.array([0, 0, 1, 2]), np.array([1]), np.array([3, 0, 1])]
    if not with_truth:
        return Demonstrations(obs, meta=meta)
    return Demonstrations(obs, states, actions, meta=meta)


def assert_same(a: Demonstrations, b: Demonstrations) -> None:
    assert len(a) == len(b)
    assert a.discrete == b.discrete
    for x, y in zip(a.observations, b.observations, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        if x.is_floating_point():
            assert torch.equal(torch.isnan(x), torch.isnan(y))
            assert torch.equal(x.nan_to_num(123.0), y.nan_to_num(123.0))
            # bit-exact, sign of zero included
            assert torch.equal(torch.signbit(x), torch.signbit(y))
        else:
            assert torch.equal(x, y)
    for name in ("states", "actions"):
        xs, ys = getattr(a, name), getattr(b, name)
        assert (xs is None) == (ys is None)
        if xs is not None:
            for x, y in zip(xs, ys, strict=True):
                assert x.dtype == y.dtype == torch.long and torch.equal(x, y)
    assert a.meta == b.meta


# ------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("suffix", ["npz", "csv"])
@pytest.mark.parametrize("make", [discrete, continuous], ids=["discrete", "continuous"])
@pytest.mark.parametrize("with_truth", [True, False], ids=["truth", "no-truth"])
@pytest.mark.parametrize("meta", [None, META], ids=["no-meta", "meta"])
def test_round_trip_is_exact(tmp_path, suffix, make, with_truth, meta):
    demos = make(with_truth, meta)
    path = tmp_path / f"demos.{suffix}"
    demos.save(path)
    again = Demonstrations.load(path)
    assert_same(demos, again)
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary file left behind
    # saving the loaded copy writes the same content again
    again.save(tmp_path / f"again.{suffix}")
    assert_same(demos, Demonstrations.load(tmp_path / f"again.{suffix}"))


@pytest.mark.parametrize("suffix", ["npz", "csv"])
def test_round_trip_states_without_actions(tmp_path, suffix):
    demos = Demonstrations([[0, 1, -1], [2]], states=[[0, 1, 1], [2]])
    demos.save(tmp_path / f"d.{suffix}")
    again = Demonstrations.load(tmp_path / f"d.{suffix}")
    assert_same(demos, again)
    assert again.actions is None


@pytest.mark.parametrize("suffix", ["npz", "csv"])
def test_round_trip_one_dimensional_vectors(tmp_path, suffix):
    demos = Demonstrations([np.array([[1.0]]), np.array([[2.0], [math.nan], [3.5]])])
    demos.save(tmp_path / f"d.{suffix}")
    assert_same(demos, Demonstrations.load(tmp_path / f"d.{suffix}"))


@pytest.mark.parametrize("suffix", ["npz", "csv"])
@pytest.mark.parametrize("gaussian", [False, True])
def test_simulated_data_round_trip_keeps_the_model(tmp_path, suffix, gaussian):
    env = GridWorld(2, 3, slip=0.1)
    obs = GaussianObservation(env, 0.5) if gaussian else NeighborNoise(env, 0.8)
    model = PolicyRecognition(env, obs)
    policy = torch.tensor([1, 3, 1, 0, 2, 0])
    demos = model.simulate(policy, 3, 4, seed=2)
    demos.save(tmp_path / f"sim.{suffix}")
    again = Demonstrations.load(tmp_path / f"sim.{suffix}")
    assert_same(demos, again)
    rebuilt = model_from_description(again.meta["model"])
    assert torch.equal(rebuilt.log_likelihood(again, policy), model.log_likelihood(demos, policy))


def test_csv_layout(tmp_path):
    path = tmp_path / "d.csv"
    Demonstrations([[0, -1], [2]], states=[[0, 1], [2]], meta={"a": 1}).save(path)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# pgm ") and json.loads(lines[0][len("# pgm "):]) == {"a": 1}
    assert lines[1] == "trajectory,time,observation,state"
    assert lines[2:] == ["0,0,0,0", "0,1,-1,1", "1,0,2,2"]


def test_hand_made_csv_without_metadata(tmp_path):
    path = tmp_path / "hand.csv"
    path.write_text("trajectory,time,y0,y1\n0,0,1.5,2\n0,1,,\n1,0,3,4\n")
    demos = Demonstrations.load(path)
    assert demos.meta == {}
    assert not demos.discrete
    assert demos.lengths.tolist() == [2, 1]
    assert torch.isnan(demos.observations[0][1]).all()
    assert demos.observations[1].tolist() == [[3.0, 4.0]]


# ------------------------------------------------------------------------------- atomic writes


def test_failed_npz_write_leaves_existing_file_untouched(tmp_path, monkeypatch):
    path = tmp_path / "d.npz"
    discrete().save(path)
    before = path.read_bytes()

    def broken(f, **arrays):
        f.write(b"half a file")
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        continuous().save(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["d.npz"]
    monkeypatch.undo()
    assert_same(Demonstrations.load(path), discrete())


def test_failed_npz_write_creates_no_file(tmp_path, monkeypatch):
    def broken(f, **arrays):
        raise OSError("no space")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError):
        discrete().save(tmp_path / "new.npz")
    assert os.listdir(tmp_path) == []


def test_failed_csv_write_leaves_existing_file_untouched(tmp_path, monkeypatch):
    path = tmp_path / "d.csv"
    discrete().save(path)
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise KeyboardInterrupt  # a BaseException, not an Exception

    monkeypatch.setattr(csv, "writer", broken)
    with pytest.raises(KeyboardInterrupt):
        continuous().save(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["d.csv"]


def test_atomic_write_directly(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"old")

    def write(f):
        f.write(b"new partial")
        raise ValueError("boom")

    with pytest.raises(ValueError):
        atomic_write(path, write)
    assert path.read_bytes() == b"old"
    atomic_write(path, lambda f: f.write(b"new"))
    assert path.read_bytes() == b"new"
    assert os.listdir(tmp_path) == ["x.bin"]


def test_save_relative_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    discrete().save("plain.npz")
    assert_same(Demonstrations.load("plain.npz"), discrete())
    assert os.listdir(".") == ["plain.npz"]


def test_unknown_suffix(tmp_path):
    with pytest.raises(ModelError, match=r"\.txt"):
        discrete().save(tmp_path / "d.txt")
    (tmp_path / "d.txt").write_text("x")
    with pytest.raises(ModelError, match=r"\.txt"):
        Demonstrations.load(tmp_path / "d.txt")
    assert os.listdir(tmp_path) == ["d.txt"]


# ------------------------------------------------------------------------------- bad files


def test_missing_file(tmp_path):
    path = tmp_path / "nope.npz"
    with pytest.raises(ModelError, match="nope.npz"):
        Demonstrations.load(path)


@pytest.mark.parametrize("suffix", ["npz", "csv"])
def test_truncated_files_name_the_path(tmp_path, suffix):
    """Every cut of a .npz (in steps of 7 bytes), and of a .csv up to its column header."""
    good = tmp_path / f"good.{suffix}"
    discrete(meta=META).save(good)
    raw = good.read_bytes()
    if suffix == "npz":
        cuts = sorted(set(range(0, len(raw), 7)) | {len(raw) - 1, len(raw) - 22})
    else:
        cuts = range(0, raw.index(b"\n", raw.index(b"\n") + 1), 3)  # to the column header
    for cut in cuts:
        path = tmp_path / f"cut{cut}.{suffix}"
        path.write_bytes(raw[:cut])
        with pytest.raises(ModelError) as info:
            Demonstrations.load(path)
        assert str(path) in str(info.value), cut


def test_garbage_npz_names_the_path(tmp_path):
    path = tmp_path / "garbage.npz"
    path.write_bytes(b"this is not a zip archive at all" * 10)
    with pytest.raises(ModelError, match="garbage.npz"):
        Demonstrations.load(path)


def test_corrupted_npz_bytes_name_the_path(tmp_path):
    """Regression: a corrupted deflate stream raised zlib.error (some flipped flag bits
    NotImplementedError) instead of a ModelError naming the file. Flips every byte in turn."""
    good = tmp_path / "good.npz"
    discrete(meta=META).save(good)
    raw = good.read_bytes()
    path = tmp_path / "flipped.npz"
    for i in range(len(raw)):
        flipped = bytearray(raw)
        flipped[i] ^= 0xFF
        path.write_bytes(bytes(flipped))
        try:
            Demonstrations.load(path)
        except ModelError as exc:
            assert str(path) in str(exc), i
        # a flip that leaves a loadable file (e.g. in a zip timestamp) is fine


def _npz(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize("arrays", [
    {"lengths": np.array([2])},  # no observations
    {"observations": np.array([0, 1])},  # no lengths
    {"observations": np.array([0, 1, 2]), "lengths": np.array([2])},  # lengths disagree
    {"observations": np.array([0, 1]), "lengths": np.array([2, 0])},  # an empty trajectory
    {"observations": np.array([0, 1]), "lengths": np.array([2]), "meta": np.array("{bad json")},
], ids=["no-observations", "no-lengths", "length-sum", "zero-length", "bad-meta"])
def test_malformed_npz_names_the_path(tmp_path, arrays):
    path = tmp_path / "bad.npz"
    _npz(path, **arrays)
    with pytest.raises(ModelError, match="bad.npz"):
        Demonstrations.load(path)


def test_pickled_npz_is_refused(tmp_path):
    path = tmp_path / "pickled.npz"
    _npz(path, observations=np.array([object()], dtype=object), lengths=np.array([1]))
    with pytest.raises(ModelError, match="pickled.npz"):
        Demonstrations.load(path)


@pytest.mark.parametrize("body, where", [
    ("# pgm {not json\ntrajectory,time,observation\n0,0,1\n", "line 1"),
    ("trajectory,time,observation\n", "no data"),
    ("time,trajectory,observation\n0,0,1\n", "header"),
    ("trajectory,time,state\n0,0,1\n", "column"),
    ("trajectory,time,observation,state\n0,0,1,0\n0,1,2\n", "line 3"),
    ("trajectory,time,observation\n0,0,1.5\n", "line 2"),
    ("trajectory,time,observation\n0,0,one\n", "line 2"),
    ("trajectory,time,observation\n0,0,1\n0,2,1\n", "line 3"),
    ("trajectory,time,observation\n0,0,1\n2,0,1\n", "trajectory ids"),
], ids=["meta", "empty", "header", "no-value-column", "fields", "non-integer", "text",
        "time-gap", "id-gap"])
def test_malformed_csv_names_the_path(tmp_path, body, where):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(ModelError) as info:
        Demonstrations.load(path)
    assert str(path) in str(info.value)
    assert where in str(info.value)


# ------------------------------------------------------------------------------- constructor


@pytest.mark.parametrize("kwargs", [
    dict(observations=[]),
    dict(observations=[[]]),
    dict(observations=[[0, 1], []]),
    dict(observations=[np.zeros((0, 2))]),
    dict(observations=[[0, 1], np.zeros((2, 2))]),  # mixed kinds
    dict(observations=[np.zeros((2, 2)), np.zeros((2, 3))]),  # vectors of two sizes
    dict(observations=[[0.5, 1.5]]),  # 1-D floats
    dict(observations=[[[0, 1], [1, 0]]]),  # 2-D ints
    dict(observations=[[True, False]]),
    dict(observations=[["a", "b"]]),
    dict(observations=[[0, 1]], states=[[0]]),  # states length mismatch
    dict(observations=[[0, 1]], states=[[0, 1], [1, 1]]),  # too many state sequences
    dict(observations=[[0, 1]], actions=[[0, 1, 1]]),
    dict(observations=[[0, 1]], states=[[0.5, 1.0]]),  # float states
], ids=lambda kw: repr(kw)[:40])
def test_bad_constructor_inputs(kwargs):
    with pytest.raises(ModelError):
        Demonstrations(**kwargs)


def test_states_length_mismatch_names_the_trajectory():
    with pytest.raises(ModelError, match=r"trajectory 1\b"):
        Demonstrations([[0, 1], [0, 1, 2]], states=[[0, 1], [0, 1]])


def test_single_trajectory_and_array_inputs():
    one = Demonstrations(torch.tensor([0, 1, -1]))
    assert len(one) == 1 and one.lengths.tolist() == [3]
    rows = Demonstrations(np.array([[0, 1], [2, 3]]))
    assert len(rows) == 2 and rows.observations[1].tolist() == [2, 3]
    assert rows.observations[0].dtype == torch.long
    floats = Demonstrations([np.zeros((2, 2), dtype=np.float32)])
    assert floats.observations[0].dtype == F64


# ------------------------------------------------------------------------------- views


def test_lengths_and_kind():
    d = discrete()
    assert d.lengths.tolist() == [5, 1, 3, 2] and d.lengths.dtype == torch.long
    assert d.discrete and len(d) == 4
    c = continuous()
    assert c.lengths.tolist() == [4, 1, 3] and not c.discrete


def test_padded_discrete():
    y = discrete().padded()
    assert y.shape == (4, 5) and y.dtype == torch.long
    assert y.tolist() == [[0, -1, 3, 2, -1], [1, -1, -1, -1, -1], [-1, -1, -1, -1, -1],
                          [4, 0, -1, -1, -1]]


def test_padded_continuous():
    c = continuous()
    y = c.padded()
    assert y.shape == (3, 4, 2) and y.dtype == F64
    for b, obs in enumerate(c.observations):
        n = len(obs)
        assert torch.equal(y[b, :n].nan_to_num(9.0), obs.nan_to_num(9.0))
        assert torch.isnan(y[b, n:]).all()


def test_visited():
    d = discrete()
    # informative actions: t < T - 1 of each trajectory: states 0,1,3,2 | - | 0,0 | 4
    expected = torch.zeros(6, dtype=torch.bool)
    expected[[0, 1, 2, 3, 4]] = True
    assert torch.equal(d.visited(6), expected)
    assert not Demonstrations([[0]], states=[[3]]).visited(4).any()
    with pytest.raises(ModelError, match="states"):
        discrete(with_truth=False).visited(6)


@pytest.mark.parametrize("index, picked", [(0, [0]), (-1, [3]), (slice(1, 3), [1, 2]),
                                           ([3, 0], [3, 0]), ([2, 2], [2, 2]),
                                           (slice(None, None, -2), [3, 1])])
def test_getitem(index, picked):
    d = discrete(meta=META)
    sub = d[index]
    assert isinstance(sub, Demonstrations)
    assert len(sub) == len(picked)
    for k, b in enumerate(picked):
        assert torch.equal(sub.observations[k], d.observations[b])
        assert torch.equal(sub.states[k], d.states[b])
        assert torch.equal(sub.actions[k], d.actions[b])
    assert sub.meta == META
    sub.meta["extra"] = 1
    assert "extra" not in d.meta


def test_getitem_without_truth_and_errors():
    d = discrete(with_truth=False)
    assert d[[1, 2]].states is None and d[[1, 2]].actions is None
    for bad in (10, -5, [0, 4]):
        with pytest.raises(ModelError, match="out of range"):
            d[bad]
    with pytest.raises(ModelError):
        d[[]]


@pytest.mark.parametrize("index", [np.int64(1), torch.tensor(1)], ids=["numpy", "torch"])
def test_getitem_integer_scalars(index):
    """Regression: numpy / torch integer scalars fell through to list(index): TypeError."""
    d = discrete()
    assert torch.equal(d[index].observations[0], d.observations[1])


def test_repr_mentions_counts():
    text = repr(discrete())
    assert "4 trajectories" in text and "1..5" in text

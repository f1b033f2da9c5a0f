"""Hypothesis strategies of malformed and extreme inputs for the public entry points.

Every strategy draws a :class:`Case`: a value plus the *kind* of input it is, e.g.
``"policy/out_of_range"`` or ``"magnitude/extreme"``, so that a run can report how many inputs
of each kind it tried (:func:`hypothesis.event`, shown by ``--hypothesis-show-statistics``).
Kinds cover valid inputs too: the property under test (:mod:`tests.test_fuzz`) is that every
call either succeeds with a sane result or raises :class:`pgm.ModelError`.

Kinds listed in :data:`KNOWN_BUGS` (empty today) crash with another exception (or are
silently accepted); they are left out of the generated inputs so that the property tests
pass, and each has a strict-xfail reproduction in ``tests/test_fuzz.py``. When the library is
fixed the xfail turns into an error; then delete the kind from :data:`KNOWN_BUGS` so that
fuzzing covers it again.

Sizes stay tiny (S <= 5 states, T <= 5 steps, B <= 3 trajectories) so one example costs
milliseconds; the magnitudes do not: log potentials range over [-1e8, 1e8], -1e300 and -inf,
so one step may span probabilities from 1 to 10^(-4e7) (and 10^(-4e299)); the kinds
``magnitude/huge`` (up to 1e300) and ``magnitude/overflow`` (1e308) go beyond float64's
resolution and range.
"""

from __future__ import annotations

import io
import math
import os
import warnings
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

__all__ = ["EXAMPLES", "FUZZ", "KNOWN_BUGS", "Case", "categorical_case", "chain_case",
           "csv_text_case", "demonstrations_case", "em_kwargs_case", "environment_case",
           "goal_directed_case", "gridworld_case", "kind", "magnitude", "npz_archive_case",
           "observation_case",
           "policy_case", "potts_case", "recognition_case", "successor_case"]

#: Examples per property test: ``PGM_FUZZ_EXAMPLES`` (default 40).
EXAMPLES = int(os.environ.get("PGM_FUZZ_EXAMPLES", "40"))

#: Settings of every fuzz test: bounded, no deadline (the first example pays for imports).
FUZZ = settings(max_examples=EXAMPLES, deadline=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much,
                                       HealthCheck.function_scoped_fixture])

#: Input kinds that currently crash (or pass silently), left out of the drawn inputs while
#: their strict-xfail reproduction in test_fuzz.py (OPEN) waits for a fix. Empty: all fixed.
KNOWN_BUGS: frozenset[str] = frozenset()


INF = math.inf


@dataclass(frozen=True)
class Case:
    """A drawn input and its kind (``"group/kind"``)."""

    kind: str
    value: Any


#: Kind names drawn about half the time when a strategy names no preference: the valid ones,
#: so that enough inputs get past argument checking to exercise the computations.
PREFER = ("valid", "valid_list", "default", "one", "several", "chain", "enum", "matching",
          "ints", "ints_lists", "floats", "deterministic", "stochastic", "policy", "table",
          "raise", "neginf")
#: For arguments whose None is valid (optional arguments).
OPTIONAL = ("none", "valid", "default", "dict", "str", "seeded", "policy", "table")


def kind(group: str, options: dict[str, st.SearchStrategy], *,
         exclude: frozenset[str] = KNOWN_BUGS, prefer: tuple[str, ...] = PREFER
         ) -> st.SearchStrategy[Case]:
    """One of ``options`` (name -> strategy of values), as a :class:`Case` named
    ``group/name``; kinds in ``exclude`` are never drawn, kinds in ``prefer`` are drawn about
    half the time (so that enough inputs get past argument checking)."""
    names = [n for n in options if f"{group}/{n}" not in exclude]
    preferred = [n for n in prefer if n in names]
    choice = st.sampled_from(names)
    if preferred:
        choice = st.one_of(st.sampled_from(preferred), choice)
    return choice.flatmap(lambda n: options[n].map(lambda v, n=n: Case(f"{group}/{n}", v)))


# ----------------------------------------------------------------------------- numbers
#: Log-potential magnitudes: moderate, wide (hundreds of nats in one step, -inf), extreme
#: (up to 1e300 in absolute value: probabilities spanning 10^(±1e300)).
MAGNITUDES = {
    "moderate": st.floats(-20, 5),
    "wide": st.one_of(st.floats(-1e3, 10), st.just(-INF), st.sampled_from([-745.2, -708.4])),
    "extreme": st.one_of(st.floats(-1e8, 1e8),
                         st.sampled_from([0.0, -0.0, 5e-324, -5e-324, -1e-300, -700.0, -745.2,
                                          -1e5, -1e8, 1e8, 1e5, -1e300, -INF])),
    # beyond float64's resolution of O(1) differences (|x| > ~1e10): results are still
    # distributions, accurate to about eps |x| T nats
    "huge": st.one_of(st.floats(-1e300, 1e300), st.sampled_from([1e300, -1e300, 1e15, 1e11])),
    "overflow": st.sampled_from([1.7e308, -1.7e308, 1e308]),  # sums overflow float64
}


def magnitude(exclude: frozenset[str] = KNOWN_BUGS) -> st.SearchStrategy[Case]:
    return kind("magnitude", {k: st.just(v) for k, v in MAGNITUDES.items()}, exclude=exclude)


@st.composite
def log_array(draw, shape: tuple[int, ...], elements: st.SearchStrategy) -> np.ndarray:
    n = int(np.prod(shape)) if shape else 1
    values = draw(st.lists(elements, min_size=n, max_size=n))
    return np.asarray(values, dtype=np.float64).reshape(shape)


@st.composite
def stochastic(draw, shape: tuple[int, ...], zeros: bool = True) -> np.ndarray:
    """Non-negative rows (last axis) summing to one exactly in float64, with some exact zeros."""
    n = int(np.prod(shape))
    raw = np.asarray(draw(st.lists(st.floats(0, 1) if zeros else st.floats(1e-3, 1),
                                   min_size=n, max_size=n))).reshape(shape)
    raw[..., 0] += 1e-3  # no all-zero row
    rows = raw / raw.sum(-1, keepdims=True)
    rows[..., -1] = 1.0 - rows[..., :-1].sum(-1)  # exact sums
    return np.clip(rows, 0.0, 1.0)


# ----------------------------------------------------------------------------- chains
CONTAINERS = ("tensor", "numpy", "list")


def _contain(x: np.ndarray, how: str, dtype: torch.dtype):
    if how == "numpy":
        return x
    if how == "list":
        return x.tolist()
    return torch.as_tensor(x).to(dtype)


@dataclass(frozen=True)
class ChainCase:
    """Arguments of the chain functions and the kinds that made them."""

    log_init: Any
    log_trans: Any
    log_obs: Any
    lengths: Any
    kinds: tuple[str, ...]
    shape: tuple[int, int, int]  # (B, T, S) before any mutation
    dtype: torch.dtype
    dense_trans: Any = None  # the dense log_trans when log_trans is a pgm.RowSparse copy of it

    @property
    def args(self) -> tuple:
        return self.log_init, self.log_trans, self.log_obs, self.lengths


def _lengths_options(B: int, T: int) -> dict[str, st.SearchStrategy]:
    valid = st.lists(st.integers(1, T), min_size=B, max_size=B)
    return {
        "default": st.just(None),
        "valid": valid.map(lambda v: torch.tensor(v)),
        "valid_list": valid,
        "valid_numpy_int32": valid.map(lambda v: np.asarray(v, dtype=np.int32)),
        "zero": st.just([0] * B),
        "too_long": st.just([T + 1] * B),
        "negative": st.just([-1] * B),
        "float": valid.map(lambda v: [float(x) for x in v]),
        "wrong_count": st.just([1] * (B + 1)),
        "2d": valid.map(lambda v: [v]),
        "bool": st.just([True] * B),
        "str": st.just(["1"] * B),
        "huge": st.just([2**70] * B),
        "none_entry": st.just([None] * B),
    }


MUTATIONS = ("obs_2d", "obs_4d", "init_wrong_S", "trans_wrong_S", "trans_wrong_B", "empty_axis",
             "dtype_int", "dtype_bool", "dtype_float16", "dtype_bfloat16", "dtype_complex",
             "dtype_string", "dtype_object", "dtype_ragged", "nan", "posinf", "neginf_step",
             "neginf_init", "neginf_trans_row", "neginf_all_trans", "batched_init",
             "batched_trans", "sparse_trans")
_MUTATION_KIND = {m: ("dtype/" + m[6:] if m.startswith("dtype_") else "mutation/" + m)
                  for m in MUTATIONS}


def _dtype_mutation(m: str, a: np.ndarray):
    if m == "dtype_int":
        return torch.zeros(np.shape(a), dtype=torch.long)
    if m == "dtype_bool":
        return torch.ones(np.shape(a), dtype=torch.bool)
    if m == "dtype_float16":
        return torch.as_tensor(a).half()
    if m == "dtype_bfloat16":
        return torch.as_tensor(a).bfloat16()
    if m == "dtype_complex":
        return torch.as_tensor(a) + 1j
    return {"dtype_string": "abc", "dtype_object": [[None, 1.0]],
            "dtype_ragged": [[0.0], [0.0, 1.0]]}[m]


@st.composite
def chain_case(draw, exclude: frozenset[str] = KNOWN_BUGS) -> ChainCase:
    """Potentials for :func:`pgm.forward_backward` and friends: valid shapes with values of a
    drawn magnitude, then zero to two mutations (shapes, dtypes, NaN / inf, -inf rows), in a
    drawn container (tensor, numpy array, nested list) and a drawn lengths kind."""
    B, T, S = draw(st.integers(1, 3)), draw(st.integers(1, 5)), draw(st.integers(1, 4))
    mag = draw(magnitude(exclude))
    elements = MAGNITUDES[mag.kind.split("/")[1]]
    dtype = draw(st.sampled_from([torch.float64, torch.float64, torch.float32]))
    log_init = draw(log_array((S,), elements))
    log_trans = draw(log_array((S, S), elements))
    log_obs = draw(log_array((B, T, S), elements))
    kinds = [mag.kind, f"dtype/{str(dtype)[6:]}", f"shape/B{B}_T{T}_S{S}"]
    allowed = [m for m in MUTATIONS if _MUTATION_KIND[m] not in exclude]
    mutations = draw(st.one_of(st.just([]), st.lists(st.sampled_from(allowed), max_size=2,
                                                     unique=True)))
    args: dict[str, Any] = {"log_init": log_init, "log_trans": log_trans, "log_obs": log_obs}
    raw: dict[str, Any] = {}  # arguments replaced wholesale (not numeric arrays)
    target = draw(st.sampled_from(sorted(args)))
    for m in mutations:
        kinds.append(_MUTATION_KIND[m])
        a = args[target]
        if m == "obs_2d":
            args["log_obs"] = log_obs[0]
        elif m == "obs_4d":
            args["log_obs"] = log_obs[None]
        elif m == "init_wrong_S":
            args["log_init"] = np.zeros(S + 1)
        elif m == "trans_wrong_S":
            args["log_trans"] = np.zeros((S, S + 1))
        elif m == "trans_wrong_B":
            args["log_trans"] = np.zeros((B + 1, S, S))
        elif m == "batched_init":
            args["log_init"] = np.broadcast_to(args["log_init"], (B, S)).copy() \
                if np.shape(args["log_init"]) == (S,) else args["log_init"]
        elif m == "batched_trans":
            args["log_trans"] = np.broadcast_to(args["log_trans"], (B, S, S)).copy() \
                if np.shape(args["log_trans"]) == (S, S) else args["log_trans"]
        elif m == "empty_axis":
            shape = list(np.shape(args["log_obs"]))
            shape[draw(st.integers(0, len(shape) - 1))] = 0
            args["log_obs"] = np.zeros(shape)
        elif m.startswith("dtype_"):
            value = _dtype_mutation(m, a)
            raw[target] = value
        elif m in ("nan", "posinf"):
            a = np.array(a, dtype=np.float64, copy=True)
            if a.size:
                a.reshape(-1)[draw(st.integers(0, a.size - 1))] = math.nan if m == "nan" else INF
            args[target] = a
        elif m == "neginf_step":
            o = np.array(args["log_obs"], dtype=np.float64, copy=True)
            if o.ndim == 3 and o.size:
                o[draw(st.integers(0, o.shape[0] - 1)), draw(st.integers(0, o.shape[1] - 1))] = -INF
            args["log_obs"] = o
        elif m == "neginf_init":
            args["log_init"] = np.full(np.shape(args["log_init"]), -INF)
        elif m == "neginf_trans_row":
            tr = np.array(args["log_trans"], dtype=np.float64, copy=True)
            if tr.ndim >= 2 and tr.size:
                tr[..., draw(st.integers(0, tr.shape[-2] - 1)), :] = -INF
            args["log_trans"] = tr
        elif m == "neginf_all_trans":
            args["log_trans"] = np.full(np.shape(args["log_trans"]), -INF)
    container = draw(st.sampled_from(CONTAINERS))
    kinds.append(f"container/{container}")
    out = {k: raw[k] if k in raw else _contain(np.asarray(v), container, dtype)
           for k, v in args.items()}
    dense_trans = None
    lt = out["log_trans"]
    if "sparse_trans" in mutations and isinstance(lt, torch.Tensor) and lt.dim() == 2 and \
            lt.shape[0] == lt.shape[1] and lt.is_floating_point():
        import pgm

        dense_trans, out["log_trans"] = lt, pgm.RowSparse.from_dense(lt, fill=-INF)
    lengths = draw(kind("lengths", _lengths_options(B, T), exclude=exclude))
    kinds.append(lengths.kind)
    return ChainCase(out["log_init"], out["log_trans"], out["log_obs"], lengths.value,
                     tuple(kinds), (B, T, S), dtype, dense_trans)


def num_samples_case(exclude: frozenset[str] = KNOWN_BUGS) -> st.SearchStrategy[Case]:
    return kind("num_samples", {
        "valid": st.integers(1, 4), "zero": st.just(0), "negative": st.just(-3),
        "float": st.just(2.0), "str": st.just("2"), "none": st.just(None), "bool": st.just(True),
    }, exclude=exclude)


def generator_case(exclude: frozenset[str] = KNOWN_BUGS) -> st.SearchStrategy[Case]:
    return kind("generator", {
        "none": st.just(None),
        "seeded": st.integers(0, 2**32).map(lambda s: torch.Generator().manual_seed(s)),
        "not_a_generator": st.sampled_from(["x", 5, np.random.default_rng(0)]),
    }, exclude=exclude, prefer=OPTIONAL)


def impossible_case() -> st.SearchStrategy[Case]:
    return kind("impossible", {"raise": st.just("raise"), "neginf": st.just("-inf"),
                               "bad": st.sampled_from(["x", None, 0])})


# ----------------------------------------------------------------------------- environments
def _table_options(shape_strategy, exclude_zeros: bool = False) -> dict:
    """Kinds of arrays meant to hold probability rows of a drawn shape."""
    def valid(shape):
        return stochastic(shape)

    def mutate(fn):
        return shape_strategy.flatmap(valid).map(fn)

    def put(value):
        def fn(a):
            a = a.copy()
            a.reshape(-1)[0] = value
            return a
        return fn

    return {
        "valid": shape_strategy.flatmap(valid),
        "valid_list": shape_strategy.flatmap(valid).map(lambda a: a.tolist()),
        "valid_float32": shape_strategy.flatmap(valid).map(lambda a: torch.as_tensor(a).float()),
        "nearly_normalised": mutate(lambda a: a * (1 + 1e-10)),
        "unnormalised": mutate(lambda a: a * 1.5),
        "negative": mutate(put(-0.25)),
        "nan": mutate(put(math.nan)),
        "inf": mutate(put(INF)),
        "huge": mutate(put(1e308)),
        "tiny": mutate(lambda a: np.where(a > 0, 5e-324, 0.0)),
        "all_zero": mutate(lambda a: np.zeros_like(a)),
        "bool": mutate(lambda a: a > 0.5),
        "int": mutate(lambda a: (a > 2).astype(np.int64)),
        "string": st.sampled_from(["abc", ["a", "b"], np.array(["x"])]),
        "ragged": st.just([[[1.0]], [[0.5, 0.5]]]),
        "none": st.just(None),
        "object": st.just(np.array([None, 1.0], dtype=object)),
        "scalar": st.just(1.0),
        "empty": st.sampled_from([[], np.zeros((0, 0, 0)), np.zeros((1, 0, 0)),
                                  np.zeros((0, 2, 2)), np.zeros((2, 0))]),
    }


def _transition_shapes():
    return st.tuples(st.integers(1, 3), st.integers(1, 4)).map(lambda a_s: (a_s[0], a_s[1],
                                                                            a_s[1]))


@st.composite
def _successor_table(draw, bad: str | None = None):
    A, S, K = draw(st.integers(1, 3)), draw(st.integers(1, 4)), draw(st.integers(1, 3))
    index = np.asarray(draw(st.lists(st.integers(0, S - 1), min_size=S * K, max_size=S * K)))
    index = index.reshape(S, K)
    probs = draw(stochastic((A, S, K)))
    if bad == "out_of_range":
        index[0, 0] = S
    elif bad == "float_index":
        index = index.astype(np.float64)
    elif bad == "probs_shape":
        probs = probs[:, :, :1] / probs[:, :, :1] if K > 1 else np.ones((A, S + 1, 1))
    elif bad == "unnormalised":
        probs = probs * 2
    elif bad == "one_part":
        return (index,)
    return index, probs


def successor_case(exclude: frozenset[str] = KNOWN_BUGS) -> st.SearchStrategy[Case]:
    """``successors=(index (S, K), probs (A, S, K))`` for :class:`models.Environment`."""
    return kind("successors", {
        "valid": _successor_table(),
        "out_of_range": _successor_table("out_of_range"),
        "float_index": _successor_table("float_index"),
        "probs_shape": _successor_table("probs_shape"),
        "unnormalised": _successor_table("unnormalised"),
        "one_part": _successor_table("one_part"),
        "not_a_pair": st.just(5),
        "str_index": st.just(("ab", [[[1.0]]])),
        "ragged_index": st.just(([[0], [0, 1]], [[[1.0]]])),
    }, exclude=exclude)


@st.composite
def environment_case(draw, exclude: frozenset[str] = KNOWN_BUGS) -> tuple[Case, ...]:
    """Arguments of :class:`models.Environment`: (transitions, coords, neighbors,
    action_names, name), each a Case."""
    options = _table_options(_transition_shapes())
    options.update({
        "non_square": st.tuples(st.integers(1, 3), st.integers(1, 3)).flatmap(
            lambda a_s: stochastic((a_s[0], a_s[1], a_s[1] + 1))),
        "two_d": stochastic((3, 3)),
        "four_d": stochastic((1, 2, 2, 2)),
    })
    options["successor_table"] = successor_case(exclude)
    transitions = draw(kind("transitions", options, exclude=exclude))
    value = transitions.value
    if isinstance(value, Case):  # Environment(successors=(index, probs))
        shape = np.shape(value.value[1]) if isinstance(value.value, tuple) and \
            len(value.value) == 2 and isinstance(value.value[1], np.ndarray) else (2, 3)
    else:
        shape = np.shape(value) if isinstance(value, np.ndarray) else (2, 3)
    S = shape[1] if len(shape) == 3 else 3
    coords = draw(kind("coords", {
        "none": st.just(None),
        "valid": log_array((S, 2), st.floats(-1e300, 1e300)),
        "wrong_shape": st.just(np.zeros((S + 1, 3))),
        "nan": st.just(np.full((S, 2), math.nan)),
        "inf": st.just(np.full((S, 2), INF)),
        "string": st.just("coords"),
    }, exclude=exclude, prefer=OPTIONAL))
    pairs = st.lists(st.tuples(st.integers(0, max(S - 1, 0)), st.integers(0, max(S - 1, 0))),
                     max_size=4)
    neighbors = draw(kind("neighbors", {
        "none": st.just(None),
        "valid": pairs.map(lambda p: [(i, j) for i, j in p if i != j]),
        "self_loop": st.just([(0, 0)]),
        "out_of_range": st.sampled_from([[(0, S)], [(-1, 0)], [(0, 2**70)]]),
        "float_integral": st.just([(0.0, 1.0)]),
        "float_fraction": st.just([(0.5, 1.0)]),
        "nan": st.just([(0, math.nan)]),
        "inf": st.just([(0, INF)]),
        "wrong_shape": st.sampled_from([[0, 1, 2], [[0, 1, 2]], np.zeros((2, 2, 2))]),
        "string": st.sampled_from(["ab", [["a", "b"]]]),
        "empty": st.sampled_from([[], np.zeros((0, 2))]),
        "bool": st.just(np.array([[False, True]])),
        "ragged": st.just([[0, 1], [1]]),
        "object": st.just([[0, None]]),
    }, exclude=exclude, prefer=OPTIONAL))
    A = shape[0] if len(shape) == 3 else 2
    names = draw(kind("action_names", {
        "none": st.just(None),
        "valid": st.just([f"act{i}" for i in range(A)]),
        "wrong_length": st.just(["a"] * (A + 1)),
        "duplicates": st.just(["a"] * A) if A > 1 else st.just(["a", "a"]),
        "not_str": st.just(list(range(A))),
        "one_string": st.just("up"),
    }, exclude=exclude, prefer=OPTIONAL))
    name = draw(kind("name", {"none": st.just(None), "str": st.just("env"),
                              "not_str": st.sampled_from([5, ["x"]])},
                     exclude=exclude, prefer=OPTIONAL))
    return transitions, coords, neighbors, names, name


@st.composite
def gridworld_case(draw, exclude: frozenset[str] = KNOWN_BUGS) -> tuple[Case, ...]:
    """Arguments of :class:`models.GridWorld`: (height, width, walls, slip, stay)."""
    size_options = {
        "valid": st.integers(1, 4), "zero": st.just(0), "negative": st.integers(-3, -1),
        "bool": st.just(True), "float": st.sampled_from([2.0, 2.5, math.nan]),
        "str": st.just("3"), "none": st.just(None), "numpy_int": st.just(np.int64(2)),
    }
    height = draw(kind("height", size_options, exclude=exclude))
    width = draw(kind("width", size_options, exclude=exclude))
    H = height.value if isinstance(height.value, int) and height.value > 0 else 3
    W = width.value if isinstance(width.value, int) and width.value > 0 else 3
    cells = st.tuples(st.integers(0, H - 1), st.integers(0, W - 1))
    walls = draw(kind("walls", {
        "none": st.just(()), "valid": st.lists(cells, max_size=3),
        "all_cells": st.just([(r, c) for r in range(H) for c in range(W)]),
        "outside": st.sampled_from([[(H, 0)], [(0, W)], [(-1, 0)]]),
        "not_pairs": st.sampled_from([[1], [(1, 2, 3)], [[1, [2]]], "ab"]),
        "floats": st.just([(0.0, 0)]), "numpy": st.just(np.array([[0, 0]])),
        "generator": st.just(iter([(0, 0)])), "not_iterable": st.just(5),
        "null": st.just(None),
    }, exclude=exclude, prefer=OPTIONAL))
    slip = draw(kind("slip", {
        "valid": st.floats(0, 0.99), "one": st.just(1.0), "negative": st.just(-0.1),
        "nan": st.just(math.nan), "inf": st.just(INF), "str": st.just("0.1"),
        "none": st.just(None), "bool": st.just(True),
        "numpy": st.sampled_from([np.float32(0.2), np.float64(0.3)]),
        "tensor": st.just(torch.tensor(0.1)),
    }, exclude=exclude))
    stay = draw(kind("stay", {"bool": st.booleans(), "int": st.just(1), "str": st.just("yes"),
                              "numpy": st.just(np.bool_(True)), "none": st.just(None)},
                     exclude=exclude, prefer=("bool",)))
    return height, width, walls, slip, stay


# ----------------------------------------------------------------------------- observations
def _number_options(low: float, high: float, group: str) -> dict:
    return {
        "valid": st.floats(low, high),
        "edge": st.sampled_from([low, high]),
        "below": st.just(low - 0.5), "above": st.just(high + 1.0),
        "nan": st.just(math.nan), "inf": st.sampled_from([INF, -INF]),
        "numpy": st.floats(low, high).map(np.float64),
        "int": st.just(int(high)),
        "not_a_number": st.sampled_from(["high", None, [0.5]]),
    }


@st.composite
def observation_case(draw, env_case, exclude: frozenset[str] = KNOWN_BUGS) -> tuple[str, Any]:
    """(kind of observation model, constructor args) for an environment drawn by ``env_case``:
    TabularObservation(probs), NeighborNoise(env, p_correct), GaussianObservation(env, sigma)
    and ExactObservation(env)."""
    env = draw(env_case)
    which = draw(st.sampled_from(["tabular", "neighbor", "gaussian", "exact"]))
    if which == "tabular":
        S = env.n_states
        options = _table_options(st.integers(1, 4).map(lambda Y: (S, Y)))
        options["wrong_states"] = stochastic((S + 1, 2))
        return "tabular", (env, draw(kind("probs", options, exclude=exclude)))
    if which == "neighbor":
        return "neighbor", (env, draw(kind("p_correct", _number_options(0, 1, "p_correct"),
                                           exclude=exclude)))
    if which == "gaussian":
        options = _number_options(0.05, 5.0, "sigma")
        options.update(zero=st.just(0.0), negative=st.just(-1.0), tiny=st.just(1e-200),
                       huge=st.just(1e300))
        return "gaussian", (env, draw(kind("sigma", options, exclude=exclude)))
    return "exact", (env, None)


def small_envs():
    """Small valid environments (with and without neighbours / coordinates)."""
    from models import Environment, GridWorld

    grid = st.builds(lambda h, w, slip, stay: GridWorld(h, w, slip=slip, stay=stay),
                     st.integers(1, 2), st.integers(1, 3), st.sampled_from([0.0, 0.1]),
                     st.booleans())
    table = st.tuples(st.integers(1, 2), st.integers(1, 4)).flatmap(
        lambda a_s: stochastic((a_s[0], a_s[1], a_s[1]))).map(Environment)
    return st.one_of(grid, table)


@st.composite
def recognition_case(draw, exclude: frozenset[str] = KNOWN_BUGS) -> tuple[Any, Any, Case]:
    """(env, observation model, initial Case) for :class:`models.PolicyRecognition`; the
    observation model may be built for another environment (size mismatch)."""
    from models import ExactObservation

    env = draw(small_envs())
    other = draw(small_envs())
    obs = draw(kind("recognition", {
        "matching": st.just(ExactObservation(env)),
        "other_env": st.just(ExactObservation(other)),
        "not_a_model": st.sampled_from(["obs", None]),
    }, exclude=exclude))
    S = env.n_states
    initial = draw(kind("initial", {
        "default": st.just(None), "valid": stochastic((S,)),
        "wrong_shape": st.sampled_from([np.full(S + 1, 1 / (S + 1)), np.eye(S) / S]),
        "not_normalised": st.just(np.full(S, 2.0 / S)),
        "negative": st.just(np.r_[-0.5, np.full(S - 1, 1.5 / max(S - 1, 1))]
                            if S > 1 else np.array([-1.0])),
        "nan": st.just(np.full(S, math.nan)), "string": st.just("uniform"),
        "one_hot_int": st.just(np.eye(S, dtype=np.int64)[0]),
        "tiny": st.just(np.r_[1.0, np.full(S - 1, 1e-310)] if S > 1 else np.ones(1)),
    }, exclude=exclude))
    return env, obs, initial


# ----------------------------------------------------------------------------- data
def _observation_options(S: int, Y: int, d: int | None) -> dict:
    T = st.integers(1, 5)
    ints = T.flatmap(lambda n: st.lists(st.integers(-1, Y - 1), min_size=n, max_size=n))
    floats = T.flatmap(lambda n: log_array((n, d or 1), st.floats(-10, 10)))
    trajectories = st.integers(1, 3)
    return {
        "ints": trajectories.flatmap(lambda b: st.lists(ints.map(np.asarray), min_size=b,
                                                        max_size=b)),
        "ints_lists": trajectories.flatmap(lambda b: st.lists(ints, min_size=b, max_size=b)),
        "all_missing": st.just([np.full(3, -1)]),
        "out_of_range": st.sampled_from([[np.array([0, Y])], [np.array([-2, 0])],
                                         [np.array([2**62])]]),
        "huge_int": st.just([[2**70]]),
        "floats": trajectories.flatmap(lambda b: st.lists(floats, min_size=b, max_size=b)),
        "floats_nan_rows": floats.map(lambda y: [np.vstack([y, np.full((1, y.shape[1]),
                                                                       math.nan)])]),
        "floats_partial_nan": st.just([np.array([[math.nan, 0.0], [0.0, 0.0]])]),
        "floats_inf": st.just([np.array([[INF] * (d or 1)])]),
        "floats_huge": st.just([np.array([[1e300] * (d or 1)] * 2)]),
        "floats_wrong_dim": st.just([np.zeros((2, (d or 1) + 1))]),
        "nan_in_discrete": st.just([np.array([0.0, math.nan, 1.0])]),
        "integral_floats_1d": st.just([np.array([0.0, 1.0])]),
        "bool": st.just([np.array([True, False])]),
        "strings": st.sampled_from([["abc"], [np.array(["a", "b"])], [["a", "b"]]]),
        "ragged_dims": st.just([np.array([0, 1]), np.zeros((2, 2))]),
        "mixed_kinds": st.just([np.array([0, 1]), np.array([0.5, 1.5])]),
        "empty_list": st.just([]),
        "empty_trajectory": st.just([np.array([], dtype=np.int64)]),
        "three_d": st.just([np.zeros((2, 2, 2))]),
        "nested_none": st.just([[None, 1]]),
        "dict": st.just([{"a": 1}]),
        "single_tensor": st.just(torch.tensor([0, min(1, Y - 1)])),
        "not_iterable": st.sampled_from([None, 5]),
        "scalar_entry": st.just([np.int64(3)]),
    }


@st.composite
def demonstrations_case(draw, S: int, A: int, Y: int, d: int | None,
                        exclude: frozenset[str] = KNOWN_BUGS) -> tuple[Case, Case, Case, Case]:
    """(observations, states, actions, meta) Cases for :class:`models.Demonstrations` of a
    model with S states, A actions, Y symbols (discrete) or dimension d (continuous)."""
    obs = draw(kind("observations", _observation_options(S, Y, d), exclude=exclude))
    value = obs.value
    lengths = [len(y) for y in value] if isinstance(value, list) and all(
        hasattr(y, "__len__") and not isinstance(y, (str, dict)) for y in value) else [2]

    def seqs(low, high):
        return st.tuples(*[st.lists(st.integers(low, high), min_size=n, max_size=n)
                           for n in lengths]).map(list)

    truth = {
        "none": st.just(None), "valid": seqs(0, S - 1),
        "wrong_length": st.just([[0] * (n + 1) for n in lengths]),
        "wrong_count": st.just([[0]] * (len(lengths) + 1)),
        "floats": st.just([[0.5] * n for n in lengths]),
        "strings": st.just([["a"] * n for n in lengths]),
    }
    states = draw(kind("states", truth, exclude=exclude, prefer=OPTIONAL))
    truth["valid"] = seqs(0, A - 1)
    actions = draw(kind("actions", truth, exclude=exclude, prefer=OPTIONAL))
    meta = draw(kind("meta", {"none": st.just(None), "dict": st.just({"note": [1, 2.5]}),
                              "not_a_dict": st.sampled_from([[1, 2], "meta"])},
                     exclude=exclude, prefer=OPTIONAL))
    return obs, states, actions, meta


# ----------------------------------------------------------------------------- policies
@st.composite
def policy_case(draw, S: int, A: int, exclude: frozenset[str] = KNOWN_BUGS) -> Case:
    """A deterministic (S,) or stochastic (S, A) policy, valid or not."""
    det = st.lists(st.integers(0, A - 1), min_size=S, max_size=S)
    return draw(kind("policy", {
        "deterministic": det.map(torch.tensor),
        "deterministic_list": det,
        "deterministic_numpy": det.map(np.asarray),
        "uint8": det.map(lambda p: torch.tensor(p, dtype=torch.uint8)),
        "bool": det.map(lambda p: torch.tensor(p).bool()),
        "out_of_range": st.sampled_from([[A] * S, [-1] * S]),
        "wrong_length": st.sampled_from([[0] * (S + 1), [0] * max(S - 1, 0)]),
        "integral_floats": det.map(lambda p: torch.tensor(p, dtype=torch.float64)),
        "fractional_floats": st.just(torch.full((S,), 0.5, dtype=torch.float64)),
        "nan_1d": st.just(torch.full((S,), math.nan)),
        "stochastic": stochastic((S, A)).map(torch.as_tensor),
        "stochastic_float32": stochastic((S, A)).map(lambda p: torch.as_tensor(p).float()),
        "rows_not_one": stochastic((S, A)).map(lambda p: torch.as_tensor(p * 1.1)),
        "negative_probs": st.just(torch.full((S, A), -1.0 / A)),
        "nan_2d": st.just(torch.full((S, A), math.nan)),
        "wrong_actions": stochastic((S, A + 1)).map(torch.as_tensor),
        "int_table": st.just(torch.ones((S, A), dtype=torch.long)),
        "three_d": st.just(torch.zeros((S, A, 1))),
        "scalar": st.just(torch.tensor(0)),
        "empty": st.just([]),
        "str": st.just("policy"),
        "ragged": st.just([[1.0], [0.5, 0.5]]),
        "huge_int": st.just([2**70] * S),
        "complex": st.just(torch.zeros(S, dtype=torch.complex64)),
        "none": st.just(None),
    }, exclude=exclude))


# ----------------------------------------------------------------------------- priors
def categorical_case(S: int, A: int, exclude: frozenset[str] = KNOWN_BUGS):
    options = _table_options(st.sampled_from([(A,), (S, A), (A + 1,), (S + 1, A)]))
    options["three_d"] = st.just(np.ones((1, 1, 1)))
    return kind("categorical", options, exclude=exclude)


def _beta_options() -> dict:
    return {"valid": st.floats(0, 50), "zero": st.just(0.0), "negative": st.just(-1.0),
            "nan": st.just(math.nan), "inf": st.just(INF), "huge": st.just(1e308),
            "numpy": st.just(np.float64(2.0)), "int": st.just(3),
            "not_a_number": st.sampled_from(["x", None])}


@st.composite
def potts_case(draw, S: int, exclude: frozenset[str] = KNOWN_BUGS) -> tuple[Case, ...]:
    """(neighbors, beta, weights, solver) Cases for :class:`models.priors.Potts`."""
    pairs = st.lists(st.tuples(st.integers(0, S - 1), st.integers(0, S - 1)).filter(
        lambda p: p[0] != p[1]), max_size=4) if S > 1 else st.just([])
    neighbors = draw(kind("potts_neighbors", {
        "valid": pairs, "empty": st.just([]), "out_of_range": st.just([(0, S)]),
        "negative": st.just([(-1, 0)]), "float": st.just([(0.0, 1.0)]),
        "wrong_shape": st.sampled_from([[0, 1], [[0, 1, 2]]]), "str": st.just("edges"),
    }, exclude=exclude))
    n_edges = len(neighbors.value) if isinstance(neighbors.value, list) else 1
    beta = draw(kind("beta", _beta_options(), exclude=exclude))
    weights = draw(kind("weights", {
        "none": st.just(None), "valid": st.just([1.0] * n_edges),
        "wrong_length": st.just([1.0] * (n_edges + 1)), "negative": st.just([-1.0] * n_edges),
        "nan": st.just([math.nan] * n_edges), "str": st.just("w"),
    }, exclude=exclude, prefer=OPTIONAL))
    solver = draw(kind("solver", {"valid": st.sampled_from(["expansion", "bp", "icm"]),
                                  "unknown": st.sampled_from(["x", None, ["icm"]])},
                       exclude=exclude))
    return neighbors, beta, weights, solver


@st.composite
def goal_directed_case(draw, S: int, exclude: frozenset[str] = KNOWN_BUGS) -> tuple[Case, ...]:
    """(goals, beta, goal_probs, gamma) Cases for :class:`models.priors.GoalDirected`."""
    goals = draw(kind("goals", {
        "one": st.integers(0, S - 1), "several": st.lists(st.integers(0, S - 1), min_size=1,
                                                           max_size=3),
        "out_of_range": st.sampled_from([S, -1, [0, S]]), "empty": st.just([]),
        "bool": st.just(True), "str": st.just("ab"), "none": st.just(None),
        "numpy_int": st.just(np.int64(0)), "fraction": st.just([0.5]),
    }, exclude=exclude))
    n_goals = len(goals.value) if isinstance(goals.value, list) else 1
    beta = draw(kind("beta", _beta_options(), exclude=exclude))
    probs = draw(kind("goal_probs", {
        "none": st.just(None), "valid": st.just([1.0 / max(n_goals, 1)] * max(n_goals, 1)),
        "wrong_length": st.just([0.5, 0.25, 0.25, 0.0][: n_goals + 1] if n_goals < 3 else [1.0]),
        "not_normalised": st.just([2.0] * max(n_goals, 1)),
    }, exclude=exclude, prefer=OPTIONAL))
    gamma = draw(kind("gamma", {
        "valid": st.floats(0.5, 0.99), "one": st.just(1.0), "zero": st.just(0.0),
        "above": st.just(1.5), "nan": st.just(math.nan), "not_a_number": st.just("x"),
    }, exclude=exclude))
    return goals, beta, probs, gamma


# ----------------------------------------------------------------------------- em
@st.composite
def em_kwargs_case(draw, S: int, A: int, exclude: frozenset[str] = KNOWN_BUGS) -> list[Case]:
    """Keyword arguments of :func:`inference.em`, each a Case (bad values included)."""
    cases = []

    def arg(name, options):
        case = draw(kind(name, options, exclude=exclude, prefer=OPTIONAL + PREFER))
        cases.append(case)

    small = st.integers(1, 3)
    bad_int = st.sampled_from([0, -1, 1.5, True, "3", None])
    arg("max_iter", {"valid": small, "bad": bad_int})
    arg("soft_iter", {"valid": small, "bad": bad_int})
    arg("n_restarts", {"valid": st.integers(1, 2), "bad": bad_int})
    arg("tol", {"valid": st.sampled_from([0.0, 1e-8, 1.0, INF]),
                "bad": st.sampled_from([-1.0, math.nan, "x", None])})
    arg("engine", {"chain": st.just("chain"), "enum": st.just("enum"),
                   "bad": st.sampled_from(["x", None])})
    arg("seed", {"none": st.just(None), "valid": st.integers(0, 2**31),
                 "negative": st.just(-1), "not_an_int": st.sampled_from(["a", 1.5, 2**70])})
    arg("learn_initial", {"valid": st.booleans()})
    arg("polish", {"valid": st.sampled_from([None, True, False])})
    det = st.lists(st.integers(0, A - 1), min_size=S, max_size=S)
    arg("init", {"none": st.just(None), "policy": det.map(torch.tensor),
                 "table": stochastic((S, A)).map(torch.as_tensor),
                 "bad": st.sampled_from([[A] * S, [0.5] * S, torch.zeros(S, A)])})
    return cases


# ----------------------------------------------------------------------------- files
#: Names in a drawn ``.npz``: the members Demonstrations reads, and others it must ignore.
NPZ_MEMBERS = ("observations", "lengths", "meta", "states", "actions")
_NPZ_EXTRAS = ("extra.npy", "notes.txt", "observations", "dir/observations.npy", "Lengths.npy")


def _npy(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.lib.format.write_array(out, array, allow_pickle=True)
    return out.getvalue()


def _npy_header(shape: tuple[int, ...], descr: str, version: tuple[int, int] = (1, 0)) -> bytes:
    out = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(out, header)
    else:
        np.lib.format.write_array_header_2_0(out, header)
    return out.getvalue()


_JSON_META = '{"note": [1, 2.5]}'


def _member_options(name: str) -> dict[str, st.SearchStrategy]:
    """Contents of one ``.npz`` member (bytes), valid for its name or broken in one way."""
    ints = st.lists(st.integers(-1, 4), min_size=1, max_size=6)
    valid = (st.just(_npy(np.array(_JSON_META))) if name == "meta" else
             ints.map(lambda v: _npy(np.array(v, dtype=np.int64))))
    lying = st.tuples(st.sampled_from([10, 2**20, 2**31, 2**40, 2**62]),
                      st.sampled_from(["<i8", "<f8", "|u1"])).map(
        lambda t: _npy_header((t[0],), t[1]) + b"\0" * 16)
    return {
        "valid": valid,
        "floats": st.lists(st.one_of(st.floats(-5, 5), st.just(math.nan)), min_size=1,
                           max_size=6).map(
            lambda v: _npy(np.array(v))),
        "lying_shape": lying,
        "object": st.just(_npy(np.array([None, 1], dtype=object))),
        "wrong_dtype": st.sampled_from([np.array([True, False]), np.array([1 + 2j]),
                                        np.array(["ab"]), np.array([b"x"]),
                                        np.zeros(2, dtype=[("a", "<i4")])]).map(_npy),
        "not_npy": st.binary(max_size=40),
        "truncated": st.tuples(valid, st.integers(0, 200)).map(lambda t: t[0][:t[1]]),
        "ndim": st.sampled_from([np.array(3), np.zeros((2, 2), dtype=np.int64),
                                 np.zeros((1, 0), dtype=np.int64)]).map(_npy),
        "unsigned_big": st.just(_npy(np.array([0, 2**64 - 1], dtype=np.uint64))),
        "version_2": ints.map(lambda v: _npy_header((len(v),), "<i8", (2, 0)) +
                              np.array(v, dtype="<i8").tobytes()),
        "version_3": st.just(b"\x93NUMPY\x03\x00" + b"\x10\x00\x00\x00" + b" " * 16),
    }


@st.composite
def npz_archive_case(draw) -> Case:
    """The bytes of a ``.npz`` file and its kind: an archive of drawn members (valid,
    inconsistent, pickled, lying about their shape, not ``.npy``, truncated, ...) and extra
    entries, or a bare ``.npy``, garbage or nothing. Value: (bytes, member kinds)."""
    whole = draw(st.sampled_from(["members"] * 6 + ["clean"] * 2 +
                                 ["bare_npy", "garbage", "empty"]))
    if whole == "clean":  # a valid archive, with extra entries that must be ignored
        n = draw(st.integers(1, 6))
        arrays = {"observations": np.array(draw(st.lists(st.integers(-1, 4), min_size=n,
                                                         max_size=n))),
                  "lengths": np.array([n]), "meta": np.array(_JSON_META),
                  "states": np.zeros(n, dtype=np.int64)}
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, array in arrays.items():
                zf.writestr(f"{name}.npy", _npy(array))
            for extra in draw(st.lists(st.sampled_from(_NPZ_EXTRAS), max_size=2, unique=True)):
                zf.writestr(extra, draw(st.binary(max_size=30)))
        return Case("npz/clean", (out.getvalue(), ["npz/clean"]))
    if whole == "bare_npy":
        return Case("npz/bare_npy", (_npy(np.arange(3)), []))
    if whole == "garbage":
        return Case("npz/garbage", (draw(st.binary(max_size=300)), []))
    if whole == "empty":
        return Case("npz/empty", (b"", []))
    compression = draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
    members, kinds = {}, []
    for name in NPZ_MEMBERS:
        if draw(st.floats(0, 1)) < (0.9 if name in ("observations", "lengths") else 0.4):
            case = draw(kind(f"npz_{name}", _member_options(name)))
            members[f"{name}.npy"] = case.value
            kinds.append(case.kind)
    if "observations.npy" in members and draw(st.booleans()):  # make lengths agree
        try:
            n = len(np.lib.format.read_array(io.BytesIO(members["observations.npy"])))
            members["lengths.npy"] = _npy(np.array([n], dtype=np.int64))
            kinds = [k for k in kinds if not k.startswith("npz_lengths/")]
            kinds.append("npz_lengths/consistent")
        except Exception:  # a broken member has no length
            pass
    for extra in draw(st.lists(st.sampled_from(_NPZ_EXTRAS), max_size=2, unique=True)):
        members[extra] = draw(st.binary(max_size=30))
        kinds.append("npz/extra_member")
    out = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about duplicate names
        with zipfile.ZipFile(out, "w", compression) as zf:
            for member, blob in members.items():
                zf.writestr(member, blob)
            if members and draw(st.integers(0, 9)) == 0:
                first = next(iter(members))
                zf.writestr(first, members[first])
                kinds.append("npz/duplicate_member")
    return Case("npz/members", (out.getvalue(), kinds))


#: CSV cells by kind; the ``bad`` ones must never load silently in an integer column.
CSV_CELLS = {
    "int": st.integers(-2, 6).map(str), "sign": st.sampled_from(["+1", "-0", " 2 "]),
    "empty": st.just(""), "nan": st.sampled_from(["nan", "NaN"]),
    "float_int": st.sampled_from(["3.0", "1e1", "-1.0"]),
    "float": st.sampled_from(["0.5", "1e-3", "-2.5e3", "inf"]),
    "big": st.sampled_from(["9" * 25, str(2**63), str(-(2**63)), "9" * 5000]),
    "underscore": st.sampled_from(["1_0", "0_1", "1_000"]),
    "unicode_digit": st.sampled_from(["\u0661", "\uff11", "\u0967\u0968", "\u00b2"]),
    "text": st.sampled_from(["x", "one", "--", "+", "0x1"]),
    "quoted": st.sampled_from(['"1"', '"1,2"', '"a\nb"', '"3']),
}
CSV_BAD = ("underscore", "unicode_digit", "text")


@st.composite
def csv_text_case(draw) -> Case:
    """The text of a ``.csv`` demonstrations file: an optional ``# pgm`` line (valid or
    corrupt), a header (valid, duplicated, mixed, reordered, unknown columns), rows of cells of
    every kind in CSV_CELLS (or, for kind ``csv/clean``, only valid cells in time order), blank
    lines, CRLF line ends, a byte order mark. Value: (text, whether a bad cell sits in a
    column that is read, whether the file is valid and must load, the drawn cells' kinds)."""
    clean = draw(st.booleans())
    meta = draw(st.sampled_from(["none", "valid"] + ([] if clean else ["bad_json", "list"])))
    lines = {"none": [], "valid": ['# pgm {"a": 1}'], "bad_json": ["# pgm {not"],
             "list": ["# pgm [1]"]}[meta]
    good = [["observation"], ["y0"], ["y0", "y1"]]
    values = draw(st.sampled_from(good if clean else good + [
        ["observation", "observation"], ["y1"], ["observation", "y0"], []]))
    truth = draw(st.lists(st.sampled_from(["state", "action", "other"]), max_size=2,
                          unique=True))
    header = ["trajectory", "time", *values, *truth]
    if not clean and draw(st.integers(0, 4)) == 0:
        header = draw(st.permutations(header))
    lines.append(",".join(header))
    lines += _csv_rows(draw, header, draw(st.integers(1 if clean else 0, 5)), clean)
    poisoned = any(p is True for p in lines)
    cells = sorted({p for p in lines if isinstance(p, Case)}, key=lambda c: c.kind)
    lines = [p for p in lines if isinstance(p, str)]
    end = draw(st.sampled_from(["\n", "\r\n"]))
    bom = "\ufeff" if draw(st.integers(0, 9)) == 0 else ""
    return Case(f"csv/{'clean' if clean else 'mixed'}_meta_{meta}",
                (bom + end.join(lines) + end, poisoned, clean, [c.kind for c in cells]))


def _csv_rows(draw, header: list[str], n: int, clean: bool) -> list:
    """``n`` CSV rows under ``header`` (and blank lines); after each row the Cases of its drawn
    cells, and True if a bad one sits in a column that is read."""
    out: list = []
    for t in range(n):
        cells, drawn, bad = [], [], False
        for column in header:
            if column in ("trajectory", "time") and (clean or draw(st.booleans())):
                cells.append(str(0 if column == "trajectory" else t))
                continue
            if clean:
                cells.append(str(draw(st.integers(0 if column in ("state", "action") else -1,
                                                  4))))
                continue
            case = draw(kind("csv_cell", CSV_CELLS, prefer=("int",)))
            bad |= column != "other" and case.kind[len("csv_cell/"):] in CSV_BAD
            cells.append(case.value)
            drawn.append(case)
        out += [",".join(cells), *drawn] + ([True] if bad else [])
        if draw(st.integers(0, 5)) == 0:
            out.append("")
    return out

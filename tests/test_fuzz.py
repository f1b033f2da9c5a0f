"""Fuzzing the public entry points with malformed and extreme inputs (:mod:`tests.strategies`).

Property: every call either succeeds with a sane result (finite numbers, or -inf where that is
documented; no NaN; probabilities in [0, 1] that sum to one; indices in range) or raises
:class:`pgm.ModelError`, never IndexError, KeyError, TypeError, RuntimeError, ... and never
hangs (each example runs under an alarm). The chain functions are also checked against each
other: they accept and reject the same inputs, and agree on the log-likelihood.

Bounded by default (``PGM_FUZZ_EXAMPLES``, default 40 examples per property); e.g.
``PGM_FUZZ_EXAMPLES=1000 pytest tests/test_fuzz.py --hypothesis-show-statistics`` for a long
run that also prints how many inputs of each kind were tried. Known bugs (inputs that
currently crash) are excluded from the generated inputs and reproduced, one each, by the
strict-xfail tests at the end.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import signal
import threading
import warnings
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np
import pytest
import strategies as fz  # tests/ is on sys.path (pytest's rootdir-relative import mode)
import torch
from hypothesis import event, given
from hypothesis import strategies as st

import inference
import models
import pgm
from inference.results import load_fit, save_fit
from models import Demonstrations, GaussianObservation, GridWorld, NeighborNoise, PolicyRecognition
from models.priors import Categorical, GoalDirected, Potts, Uniform
from pgm.errors import ImpossibleData, ModelError

FUZZ, Case = fz.FUZZ, fz.Case

pytestmark = pytest.mark.usefixtures("torch_single_thread")

#: Seconds one example may take before it counts as a hang.
HANG_SECONDS = 60


class Hang(BaseException):
    """An example ran past HANG_SECONDS (BaseException: nothing in the library swallows it)."""


@contextlib.contextmanager
def time_limit(seconds: float = HANG_SECONDS):
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def alarm(signum, frame):
        raise Hang(f"no result after {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def note(*cases) -> None:
    """Count the kinds of the drawn inputs (reported with --hypothesis-show-statistics)."""
    for case in cases:
        if isinstance(case, Case):
            event(case.kind)
        elif isinstance(case, str):
            event(case)


def attempt(fn, *args, **kwargs):
    """(True, result) or (False, the ModelError); any other exception fails the test."""
    with time_limit():
        try:
            out = fn(*args, **kwargs)
        except ModelError as exc:
            assert len(str(exc).strip()) > 10, f"unhelpful ModelError message {exc!r}"
            event(f"outcome/{type(exc).__name__}")
            return False, exc
    event("outcome/ok")
    return True, out


def assert_clean(x, where: str = "result", allow_neginf: bool = False) -> None:
    """No NaN (and no +inf; -inf only if allowed) anywhere in a result."""
    if isinstance(x, torch.Tensor):
        if x.is_floating_point():
            assert not torch.isnan(x).any(), f"NaN in {where}: {x}"
            assert not (x == math.inf).any(), f"+inf in {where}: {x}"
            if not allow_neginf:
                assert not (x == -math.inf).any(), f"-inf in {where}: {x}"
    elif isinstance(x, float):
        assert not math.isnan(x) and x != math.inf, f"{where} = {x}"
        assert allow_neginf or x != -math.inf, f"{where} = {x}"
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            assert_clean(v, f"{where}[{i}]", allow_neginf)
    elif is_dataclass(x):
        for f in fields(x):
            assert_clean(getattr(x, f.name), f"{where}.{f.name}", allow_neginf)


def _tol(dtype: torch.dtype) -> float:
    return {torch.float64: 1e-6, torch.float32: 1e-3}.get(dtype, 5e-2)


def _lengths(case, B: int, T: int) -> torch.Tensor:
    if case.lengths is None:
        return torch.full((B,), T, dtype=torch.long)
    return torch.as_tensor(case.lengths).long().reshape(B)


# ----------------------------------------------------------------------------- pgm chain
def _magnitude(*xs) -> float:
    """The largest finite |log potential| among the inputs (1 if none can be read)."""
    top = 1.0
    for x in xs:
        if isinstance(x, pgm.RowSparse):
            x = x.values
        try:
            a = np.abs(np.asarray(torch.as_tensor(x).double() if isinstance(x, torch.Tensor)
                                  else x, dtype=np.float64))
        except (TypeError, ValueError, RuntimeError):
            continue
        a = a[np.isfinite(a) & (a < 1e200)]  # -1e300 is as good as -inf: no resolution issue
        if a.size:
            top = max(top, float(a.max()))
    return top


def check_posterior(post, lengths, magnitude: float = 1.0):
    """Marginals and counts of a Posterior. Log-space arithmetic on potentials of size M has
    absolute errors ~ eps * M per step, hence the slack (1e11-nat potentials lose 5 digits)."""
    B, T, S = post.state_marginals.shape
    dtype = post.state_marginals.dtype
    tol = _tol(dtype) + 64 * torch.finfo(dtype).eps * magnitude * (T + 1)
    assert post.log_likelihood.shape == (B,) and post.log_likelihood.dtype == torch.float64
    assert_clean(post)
    g = post.state_marginals.double()
    assert (g >= -tol).all() and (g <= 1 + tol).all(), g
    valid = torch.arange(T) < lengths[:, None]
    sums = g.sum(-1)
    assert torch.allclose(sums[valid], torch.ones(()).double(), atol=tol * 10), sums
    assert (sums[~valid] == 0).all()
    counts = post.transition_counts
    if isinstance(counts, pgm.RowSparse):  # the row-sparse engine's counts
        counts = counts.to_dense()
    counts = counts.double()
    assert counts.shape == (S, S) and (counts >= -tol).all()
    expected = float((lengths - 1).sum())
    assert abs(float(counts.sum()) - expected) <= tol * 10 * (1 + expected), counts
    assert abs(float(post.initial_counts.double().sum()) - B) <= tol * 10 * B


@FUZZ
@given(case=fz.chain_case(), num=fz.num_samples_case(), gen=fz.generator_case(),
       impossible=fz.impossible_case())
def test_chain_functions(case, num, gen, impossible):
    note(*case.kinds, num, gen, impossible)
    ok_fb, post = attempt(pgm.forward_backward, *case.args)
    ok_ll, ll = attempt(pgm.log_likelihood, *case.args)
    ok_vit, vit = attempt(pgm.viterbi, *case.args)
    ok_inf, ll_inf = attempt(pgm.log_likelihood, *case.args, impossible=impossible.value)
    ok_smp, paths = attempt(pgm.sample_paths, *case.args, num_samples=num.value,
                            generator=gen.value)
    # one validation, one notion of impossibility: the functions accept the same inputs
    assert ok_fb == ok_ll == ok_vit, (post, ll, vit)
    if not ok_fb:
        assert not ok_smp
        if isinstance(post, ImpossibleData) and impossible.kind == "impossible/neginf":
            assert ok_inf and (ll_inf == -math.inf).any()
            assert_clean(ll_inf, "log_likelihood(impossible='-inf')", allow_neginf=True)
        return
    B, T, S = post.state_marginals.shape
    lengths = _lengths(case, B, T)
    magnitude = _magnitude(*case.args[:3])
    if torch.finfo(post.state_marginals.dtype).eps * magnitude > 1e-3:
        # potentials beyond the dtype's resolution (float32 and 1e8, float16 and 10): values
        # are only as accurate as the potentials' sums, but still distributions
        note("magnitude/beyond resolution")
        g = post.state_marginals.double()
        valid = torch.arange(T) < lengths[:, None]
        assert torch.isfinite(g).all() and (g >= 0).all()
        assert torch.allclose(g.sum(-1)[valid], torch.ones(()).double(), atol=1e-3), g
        return
    check_posterior(post, lengths, magnitude)
    if case.dense_trans is not None:  # the row-sparse engine agrees with the dense one
        dense = pgm.forward_backward(case.log_init, case.dense_trans, case.log_obs, case.lengths)
        tol = _tol(case.dtype)
        assert torch.allclose(post.log_likelihood, dense.log_likelihood, rtol=tol, atol=tol)
        assert torch.allclose(post.state_marginals.double(), dense.state_marginals.double(),
                              atol=tol * 10)
    assert_clean(ll, "log_likelihood")
    assert torch.allclose(ll, post.log_likelihood, rtol=1e-9, atol=1e-9), (ll, post)
    if impossible.kind != "impossible/bad":
        assert ok_inf and torch.equal(ll_inf, ll)
    paths_v, log_joint = vit
    assert_clean(log_joint, "viterbi log_joint")
    valid = torch.arange(T) < lengths[:, None]
    assert paths_v.dtype == torch.int64 and ((paths_v >= 0) & (paths_v < S))[valid].all()
    assert (paths_v[~valid] == -1).all()
    if post.state_marginals.dtype == torch.float64:
        assert (log_joint <= ll + 1e-9 * (1 + ll.abs())).all(), (log_joint, ll)
    expect_samples = num.kind == "num_samples/valid" and gen.kind != "generator/not_a_generator"
    assert ok_smp == expect_samples, paths
    if ok_smp:
        assert paths.shape == (num.value, B, T) and paths.dtype == torch.int64
        assert ((paths >= 0) & (paths < S))[:, valid].all() and (paths[:, ~valid] == -1).all()
        if case.dtype == torch.float64 and not any(k.startswith("dtype/") and k != "dtype/float64"
                                                   for k in case.kinds):
            # a sample never passes through a zero-probability state or transition
            lo = torch.as_tensor(np.asarray(case.log_obs, dtype=np.float64))
            li = torch.as_tensor(np.asarray(case.log_init, dtype=np.float64)).expand(B, S)
            dense = case.log_trans if case.dense_trans is None else case.dense_trans
            lt = torch.as_tensor(np.asarray(dense, dtype=np.float64))  # (RowSparse: its dense twin)
            for n in range(paths.shape[0]):
                for b in range(B):
                    p = paths[n, b, : int(lengths[b])]
                    trans = lt if lt.dim() == 2 else lt[b]
                    assert li[b, p[0]] > -math.inf
                    assert (lo[b, torch.arange(len(p)), p] > -math.inf).all()
                    assert (trans[p[:-1], p[1:]] > -math.inf).all()


# ----------------------------------------------------------------------------- environments
def check_environment(env, S=None):
    T = env.transitions
    assert T.dtype == torch.float64 and T.dim() == 3 and T.shape[1] == T.shape[2]
    assert torch.isfinite(T).all() and (T >= 0).all()
    assert ((T.sum(-1) - 1).abs() <= 1e-8).all()
    if S is not None:
        assert env.n_states == S
    again = models.environment_from_description(json.loads(json.dumps(env.describe())))
    assert torch.equal(again.transitions, T)
    assert len(env.successors()) == env.n_states
    assert len(env.action_names) == env.n_actions


@FUZZ
@given(args=fz.environment_case())
def test_environment(args):
    note(*args)
    transitions, coords, neighbors, names, name = args
    table = {"transitions": transitions.value}
    if isinstance(transitions.value, Case):  # the successor form
        note(transitions.value)
        table = {"successors": transitions.value.value}
    ok, env = attempt(models.Environment, **table, coords=coords.value, neighbors=neighbors.value,
                      action_names=names.value, name=name.value)
    if ok:
        check_environment(env)
        if env.neighbors is not None:
            e = env.neighbors
            assert e.dtype == torch.int64 and ((e >= 0) & (e < env.n_states)).all()
            assert (e[:, 0] < e[:, 1]).all()


@FUZZ
@given(args=fz.gridworld_case())
def test_gridworld(args):
    note(*args)
    height, width, walls, slip, stay = args
    ok, env = attempt(GridWorld, height.value, width.value, walls=walls.value, slip=slip.value,
                      stay=stay.value)
    if ok:
        check_environment(env, env.height * env.width - len(env.walls))
        assert env.n_actions == (5 if env.stay else 4)


# ----------------------------------------------------------------------------- observations
def simulate_and_score(model, seed=0):
    policy = torch.zeros(model.n_states, dtype=torch.long)
    demos = model.simulate(policy, 2, 3, seed=seed)
    ok, ll = attempt(model.log_likelihood, demos, policy)
    assert ok, ll  # data simulated from the model are possible under it
    assert ll.shape == (2,)
    assert_clean(ll, "log_likelihood of simulated data")
    return demos


@FUZZ
@given(drawn=fz.observation_case(fz.small_envs()))
def test_observation_models(drawn):
    which, (env, case) = drawn
    note(f"observation/{which}", case)
    build = {"tabular": lambda: models.TabularObservation(case.value),
             "neighbor": lambda: NeighborNoise(env, case.value),
             "gaussian": lambda: GaussianObservation(env, case.value),
             "exact": lambda: models.ExactObservation(env)}[which]
    ok, obs = attempt(build)
    if not ok:
        return
    ok, model = attempt(PolicyRecognition, env, obs)
    if ok:
        simulate_and_score(model)


@FUZZ
@given(drawn=fz.recognition_case())
def test_policy_recognition(drawn):
    env, obs, initial = drawn
    note(obs, initial)
    ok, model = attempt(PolicyRecognition, env, obs.value, initial.value)
    if ok:
        assert model.initial.dtype == torch.float64 and model.initial.shape == (env.n_states,)
        assert abs(float(model.initial.sum()) - 1) <= 1e-8
        simulate_and_score(model)


# ----------------------------------------------------------------------------- data
MODELS = {
    "discrete": lambda: PolicyRecognition(GridWorld(2, 2), NeighborNoise(GridWorld(2, 2), 0.7)),
    "tabular": lambda: PolicyRecognition(GridWorld(1, 3),
                                         models.TabularObservation([[0.5, 0.5, 0.0]] * 3)),
    "gaussian": lambda: PolicyRecognition(GridWorld(2, 2),
                                          GaussianObservation(GridWorld(2, 2), 0.5)),
}


def same_observations(a, b) -> bool:
    return all(torch.equal(torch.nan_to_num(x, nan=-7.0), torch.nan_to_num(y, nan=-7.0))
               for x, y in zip(a.observations, b.observations, strict=True))


@FUZZ
@given(which=st.sampled_from(sorted(MODELS)), data=st.data())
def test_demonstrations(tmp_path_factory, which, data):
    model = MODELS[which]()
    S, A = model.n_states, model.n_actions
    Y = getattr(model.observation, "n_symbols", 1)
    d = getattr(model.observation, "dim", None)
    obs, states, actions, meta = data.draw(fz.demonstrations_case(S, A, Y, d))
    policy = data.draw(fz.policy_case(S, A))
    note(f"model/{which}", obs, states, actions, meta, policy)
    ok, demos = attempt(Demonstrations, obs.value, states.value, actions.value, meta.value)
    if not ok:
        return
    assert (demos.lengths >= 1).all() and len(demos) == len(demos.lengths)
    ok, ll = attempt(model.log_likelihood, demos, policy.value)
    if ok:
        assert ll.shape == (len(demos),)
        assert_clean(ll, "log_likelihood")
        ok, post = attempt(model.posterior, demos, policy.value)
        assert ok, post
        check_posterior(post, demos.lengths)
    folder = tmp_path_factory.mktemp("demos")
    for suffix in (".npz", ".csv"):
        path = folder / f"d{suffix}"
        ok, _ = attempt(demos.save, path)
        assert ok, f"valid demonstrations could not be saved as {suffix}"
        ok, back = _loaded(path)
        assert ok, back
        assert len(back) == len(demos) and same_observations(back, demos)


@FUZZ
@given(which=st.sampled_from(sorted(MODELS)), data=st.data())
def test_policies(which, data):
    model = MODELS[which]()
    S, A = model.n_states, model.n_actions
    policy = data.draw(fz.policy_case(S, A))
    note(policy)
    demos = model.simulate(torch.zeros(S, dtype=torch.long), 2, 3, seed=1)
    ok, P = attempt(model.transition_matrix, policy.value)
    if ok:
        assert P.shape == (S, S) and ((P.sum(-1) - 1).abs() < 1e-6).all()
        assert_clean(P)
    ok_ll, ll = attempt(model.log_likelihood, demos, policy.value)
    assert ok_ll or not ok or isinstance(ll, ImpossibleData)
    if ok_ll:
        assert_clean(ll, "log_likelihood")


# ----------------------------------------------------------------------------- priors
def q_tables(S, A):
    return st.lists(st.one_of(st.floats(-50, 50), st.just(-math.inf)), min_size=S * A,
                    max_size=S * A).map(lambda v: torch.tensor(v, dtype=torch.float64)
                                        .reshape(S, A))


def check_prior(prior, S, A, data):
    policy = torch.tensor(data.draw(st.lists(st.integers(0, A - 1), min_size=S, max_size=S)))
    ok, lp = attempt(prior.log_prob, policy, A)
    if ok:
        assert isinstance(lp, float)
        assert_clean(lp, "log_prob", allow_neginf=True)
    Q = data.draw(q_tables(S, A))
    ok, new = attempt(prior.m_step, Q, data.draw(st.sampled_from([None, policy])))
    if ok:
        assert new.shape == (S,) and new.dtype == torch.int64
        assert ((new >= 0) & (new < A)).all()


ENV = GridWorld(2, 2, walls=[(1, 1)])


@FUZZ
@given(data=st.data())
def test_categorical_prior(data):
    S, A = ENV.n_states, ENV.n_actions
    case = data.draw(fz.categorical_case(S, A))
    note(case)
    ok, prior = attempt(Categorical, case.value)
    if ok:
        check_prior(prior, S, A, data)


@FUZZ
@given(data=st.data())
def test_potts_prior(data):
    S, A = ENV.n_states, ENV.n_actions
    cases = data.draw(fz.potts_case(S))
    note(*cases)
    neighbors, beta, weights, solver = (c.value for c in cases)
    ok, prior = attempt(Potts, neighbors, beta, weights, solver)
    if ok:
        check_prior(prior, S, A, data)


@FUZZ
@given(data=st.data())
def test_goal_directed_prior(data):
    S, A = ENV.n_states, ENV.n_actions
    cases = data.draw(fz.goal_directed_case(S))
    note(*cases)
    goals, beta, probs, gamma = (c.value for c in cases)
    ok, prior = attempt(GoalDirected, ENV, goals, beta=beta, goal_probs=probs, gamma=gamma)
    if ok:
        check_prior(prior, S, A, data)


# ----------------------------------------------------------------------------- em
EM_MODELS = {
    "neighbor": lambda: PolicyRecognition(ENV, NeighborNoise(ENV, 0.7)),
    "exact": lambda: PolicyRecognition(ENV, models.ExactObservation(ENV)),
    "gaussian": lambda: PolicyRecognition(ENV, GaussianObservation(ENV, 0.6)),
}
PRIORS = {
    "none": lambda: None, "uniform": Uniform,
    "categorical": lambda: Categorical([0.4, 0.3, 0.2, 0.1]),
    "potts": lambda: Potts(ENV.neighbors, 1.0),
    "goal": lambda: GoalDirected(ENV, [0, 2], beta=2.0),
    "not_a_prior": lambda: "uniform",
}


@FUZZ
@given(which=st.sampled_from(sorted(EM_MODELS)), prior=st.sampled_from(sorted(PRIORS)),
       seed=st.integers(0, 100), data=st.data())
def test_em(which, prior, seed, data):
    model = EM_MODELS[which]()
    S, A = model.n_states, model.n_actions
    cases = data.draw(fz.em_kwargs_case(S, A))
    note(f"model/{which}", f"prior/{prior}", *cases)
    demos = model.simulate(torch.tensor([3, 1, 0]), 2, data.draw(st.integers(1, 4)), seed=seed)
    kwargs = {c.kind.split("/")[0]: c.value for c in cases}
    ok, result = attempt(inference.em, model, demos, PRIORS[prior](), **kwargs)
    if not ok:
        return
    assert result.policy.shape == (S,) and result.policy.dtype == torch.int64
    assert ((result.policy >= 0) & (result.policy < A)).all()
    assert_clean(result.log_likelihood, "log_likelihood")
    assert_clean(result.log_posterior, "log_posterior", allow_neginf=True)
    assert_clean(result.history, "history", allow_neginf=True)
    assert_clean(result.soft_history, "soft_history")
    assert_clean(result.restarts, "restarts", allow_neginf=True)
    assert len(result.restarts) == kwargs["n_restarts"] and result.n_iter == len(result.history)
    assert abs(float(result.initial.sum()) - 1) < 1e-9
    ll = float(model.with_initial(result.initial).log_likelihood(demos, result.policy).sum())
    assert math.isclose(ll, result.log_likelihood, rel_tol=1e-9, abs_tol=1e-9)


# ----------------------------------------------------------------------------- files
def _mutations():
    return st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
                    min_size=1, max_size=6)


def mutate(blob: bytes, data) -> bytes:
    b = bytearray(blob)
    if data.draw(st.booleans()):
        note("file/truncated")
        return bytes(b[: data.draw(st.integers(0, len(b) - 1))])
    note("file/bytes_changed")
    for where, value in data.draw(_mutations()):
        b[int(where * len(b))] = value
    return bytes(b)


@FUZZ
@given(which=st.sampled_from([".npz", ".csv"]), discrete=st.booleans(), data=st.data())
def test_corrupt_demonstrations_files(tmp_path_factory, which, discrete, data):
    model = MODELS["discrete" if discrete else "gaussian"]()
    folder = tmp_path_factory.mktemp("files")
    path = folder / f"d{which}"
    model.simulate(torch.zeros(model.n_states, dtype=torch.long), 2, 3, seed=0).save(path)
    path.write_bytes(mutate(path.read_bytes(), data))
    ok, demos = _loaded(path)
    if ok:
        attempt(model.log_likelihood, demos, torch.zeros(model.n_states, dtype=torch.long))
    else:
        assert str(path) in str(demos) or "trajectory" in str(demos) or "observ" in str(demos)


def _loaded(path):
    """Demonstrations.load(path) under attempt(), warnings (all missing) silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return attempt(Demonstrations.load, path)


@FUZZ
@given(archive=fz.npz_archive_case())
def test_npz_archives(tmp_path_factory, archive):
    """Archives of drawn members: known ones valid, inconsistent, pickled, lying about their
    shape (up to 2**62 entries), not .npy, truncated; extra and duplicate entries; bare .npy,
    garbage, empty. Nothing but a ModelError naming the file; nothing allocated for a
    declared shape that the archive cannot hold (a lying shape never loads)."""
    blob, kinds = archive.value
    note(archive, *kinds)
    path = tmp_path_factory.mktemp("npz") / "d.npz"
    path.write_bytes(blob)
    ok, demos = _loaded(path)
    if not ok:
        assert str(path) in str(demos), demos
        assert archive.kind != "npz/clean", demos
        return
    assert not any(k.endswith(("/lying_shape", "/object", "/unsigned_big", "/not_npy"))
                   for k in kinds if not k.startswith("npz_meta")), kinds
    total = sum(len(y) for y in demos.observations)
    assert int(demos.lengths.sum()) == total and all(n >= 1 for n in demos.lengths.tolist())
    assert all(y.dtype in (torch.int64, torch.float64) for y in demos.observations)


@FUZZ
@given(text=fz.csv_text_case())
def test_csv_texts(tmp_path_factory, text):
    """CSV texts of every cell kind (underscores, other scripts' digits, huge integers, quoted
    newlines), headers duplicated, mixed or reordered, blank lines, CRLF, byte order marks,
    corrupt metadata: a ModelError naming the file and a real line, or data in which no
    underscore, non-ASCII digit or text cell was read as a number."""
    body, poisoned, valid, cells = text.value
    note(text, "csv/poisoned" if poisoned else "csv/no_bad_cell", *cells)
    path = tmp_path_factory.mktemp("csv") / "d.csv"
    path.write_bytes(body.encode("utf-8"))
    ok, demos = _loaded(path)
    if not ok:
        message = str(demos)
        assert str(path) in message, message
        lines = body.lstrip("\ufeff").replace("\r\n", "\n").count("\n")
        for number in re.findall(r"line (\d+)", message):
            assert 1 <= int(number) <= lines, (message, lines)
        assert not valid, message
        return
    assert not poisoned, body
    assert all(y.dtype in (torch.int64, torch.float64) for y in demos.observations)


@pytest.fixture(scope="module")
def fit_text(tmp_path_factory):
    model = EM_MODELS["neighbor"]()
    demos = model.simulate(torch.tensor([3, 1, 0]), 2, 4, seed=0)
    path = tmp_path_factory.mktemp("fit") / "fit.json"
    save_fit(path, inference.em(model, demos, max_iter=3), model, extra={"x": [1, 2]})
    return path.read_bytes()


@FUZZ
@given(data=st.data())
def test_corrupt_fit_files(tmp_path_factory, fit_text, data):
    path = tmp_path_factory.mktemp("fit") / "fit.json"
    path.write_bytes(mutate(fit_text, data))
    ok, record = attempt(load_fit, path)
    if not ok:
        assert str(path) in str(record)


@FUZZ
@given(data=st.data())
def test_corrupt_fit_fields(tmp_path_factory, fit_text, data):
    """Any top-level entry (or one level down) replaced by any JSON value, or deleted."""
    record = json.loads(fit_text)
    for _ in range(data.draw(st.integers(1, 3))):
        key = data.draw(st.sampled_from(sorted(record)))
        note(f"fit_field/{key}")
        target, name = record, key
        if isinstance(record[key], dict) and record[key] and data.draw(st.booleans()):
            target, name = record[key], data.draw(st.sampled_from(sorted(record[key])))
        if data.draw(st.booleans()):
            del target[name]
        else:
            target[name] = json.loads(json.dumps(data.draw(st.sampled_from(DESCRIPTION_VALUES))))
    path = tmp_path_factory.mktemp("fit") / "fit.json"
    path.write_text(json.dumps(record))
    ok, loaded = attempt(load_fit, path)
    if ok:
        assert loaded.policy.dtype == torch.int64 and loaded.initial.dtype == torch.float64
        assert_clean(loaded.log_likelihood, "log_likelihood", allow_neginf=True)
        attempt(loaded.model)
    else:
        assert str(path) in str(loaded)


DESCRIPTION_VALUES = [None, -1, 0, 1, 2.5, math.nan, math.inf, "x", "", [], [1], [[1, 2]], {},
                      {"kind": "x"}, True, 10**30, [[0.5, 0.5]] * 3]


def _leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(d, list) and 0 < len(d) < 5:
        for i, v in enumerate(d):
            yield from _leaves(v, path + (i,))
    if path:
        yield path


@FUZZ
@given(which=st.sampled_from(sorted(EM_MODELS) + ["tabular"]), data=st.data())
def test_corrupt_model_descriptions(which, data):
    model = (MODELS["tabular"] if which == "tabular" else EM_MODELS[which])()
    description = json.loads(json.dumps(model.describe()))
    for _ in range(data.draw(st.integers(1, 2))):
        path = data.draw(st.sampled_from(list(_leaves(description))))
        parent = description
        for key in path[:-1]:
            parent = parent[key]
        if isinstance(parent, dict) and data.draw(st.booleans()):
            del parent[path[-1]]
            note("description/deleted")
            continue
        value = data.draw(st.sampled_from(DESCRIPTION_VALUES))
        parent[path[-1]] = json.loads(json.dumps(value))
        note(f"description/{path[-1]}")
    attempt(models.model_from_description, description)


# ----------------------------------------------------------------------------- known bugs
_Z2, _Z22, _OBS = torch.zeros(2), torch.zeros(2, 2), torch.zeros(1, 3, 2)
_GRID = GridWorld(2, 3)
_MODEL = PolicyRecognition(_GRID, NeighborNoise(_GRID, 0.8))
_DEMOS = Demonstrations([np.array([0, 1, 2]), np.array([3, 4])])


#: Inputs the fuzzer once found to escape (name -> (call, what went wrong)). Each is a
#: regression test: the call must raise ModelError (or give a finite, normalised result).
REGRESSIONS = {
    # --- pgm.chain
    "lengths_str": (lambda: pgm.forward_backward(_Z2, _Z22, _OBS, ["3"]),
                    "pgm/chain.py _prepare: torch.as_tensor(lengths) unguarded: ValueError "
                    "'too many dimensions str'"),
    "lengths_huge": (lambda: pgm.forward_backward(_Z2, _Z22, _OBS, [2**70]),
                     "pgm/chain.py _prepare: ValueError 'Overflow when unpacking long long'"),
    "lengths_none": (lambda: pgm.log_likelihood(_Z2, _Z22, _OBS, [None]),
                     "pgm/chain.py _prepare: RuntimeError 'Could not infer dtype of NoneType'"),
    "num_samples_bool": (lambda: pgm.sample_paths(_Z2, _Z22, _OBS, num_samples=True),
                         "pgm/chain.py sample_paths: bool passes the int check; TypeError in "
                         "expand()"),
    "generator_str": (lambda: pgm.sample_paths(_Z2, _Z22, _OBS, generator="x"),
                      "pgm/chain.py sample_paths: generator unchecked; TypeError from "
                      "torch.rand"),
    "overflow_pos": (lambda: pgm.forward_backward(_Z2, _Z22,
                                                  torch.full((1, 3, 2), 1e308,
                                                             dtype=torch.float64)),
                     "pgm/chain.py: finite log potentials of 1e308 sum to a +inf "
                     "log-likelihood (returned, not an error)"),
    "overflow_neg": (lambda: pgm.forward_backward(_Z2, _Z22,
                                                  torch.full((1, 3, 2), -1e308,
                                                             dtype=torch.float64)),
                     "pgm/chain.py: finite log potentials of -1e308 give log-likelihood -inf "
                     "instead of ImpossibleData / a finite value"),
    "padding_overflow": (lambda: _finite(pgm.forward_backward(
        torch.tensor([0.0, -700.0], dtype=torch.float64),
        torch.tensor([[720.0, 0.0], [0.0, 0.0]], dtype=torch.float64),
        torch.tensor([[[-700.0, 0.0], [0.0, 0.0]]], dtype=torch.float64),
        torch.tensor([1])).transition_counts),
        "pgm/chain.py _log_posterior: padded steps are masked by multiplication "
        "(pair.exp() * valid), so an unnormalised log_trans entry > ~709 gives inf * 0 = NaN "
        "transition counts for a trajectory shorter than T (use torch.where)"),
    "huge_potentials": (lambda: _normalised(pgm.forward_backward(
        torch.zeros(2, dtype=torch.float64),
        torch.tensor([[0.0, 0.0], [1e300, 0.0]], dtype=torch.float64),
        torch.tensor([[[0.0, 0.0], [0.0, 1e300]]], dtype=torch.float64))),
        "pgm/chain.py _log_posterior: the log-space fallback's marginals exp(la + lb - ll) are "
        "not renormalised; once |log potentials| exceed float64's resolution of O(1) "
        "differences they do not sum to one (0.99998 at 1.4e11; [[1, 1], [1, 1]], counts "
        "summing to 3 instead of 1, and +inf entries at 1e300; in float32 log_trans = 1e8 "
        "gives a marginal of 7.9e13) instead of a ModelError or normalised marginals"),
    "complex_log_obs": (lambda: pgm.forward_backward(_Z2, _Z22, _OBS.to(torch.complex128) + 1j),
                        "pgm/chain.py _as_float: a complex tensor is cast to float64, "
                        "silently dropping the imaginary part"),
    # --- observation models and descriptions
    "p_correct_str": (lambda: NeighborNoise(_GRID, "high"),
                      "models/observations.py NeighborNoise: float(p_correct) unguarded: "
                      "ValueError"),
    "p_correct_none": (lambda: NeighborNoise(_GRID, None),
                       "models/observations.py NeighborNoise: TypeError from float(None)"),
    "sigma_str": (lambda: GaussianObservation(_GRID, "x"),
                  "models/observations.py GaussianObservation: ValueError from float('x')"),
    "sigma_huge": (lambda: PolicyRecognition(_GRID, GaussianObservation(_GRID, 1e300))
                   .log_likelihood(Demonstrations([_GRID.coords.clone()]),
                                   torch.zeros(6, dtype=torch.long)),
                   "models/observations.py GaussianObservation.log_likelihood: "
                   "self.sigma**2 raises OverflowError for sigma = 1e300"),
    "sigma_tiny": (lambda: _finite(PolicyRecognition(_GRID, GaussianObservation(_GRID, 1e-200))
                                   .log_likelihood(Demonstrations([_GRID.coords.clone()]),
                                                   torch.zeros(6, dtype=torch.long))),
                   "models/observations.py GaussianObservation: sigma**2 underflows to 0, "
                   "0/0 = NaN log-likelihoods, reported by pgm as 'log_obs contains NaN' "
                   "(misleading); reject sigma < ~1e-150 or compute (d/sigma)**2"),
    "obs_description_str": (lambda: models.model_from_description(
        {"environment": {"kind": "gridworld", "height": 2, "width": 2},
         "observation": "exact"}),
        "models/observations.py observation_from_description: AttributeError "
        "('str' object has no attribute 'get') for a non-dict description"),
    "tabular_without_probs": (lambda: __import__("models").observation_from_description(
        {"kind": "tabular"}, _GRID), "models/observations.py observation_from_description: "
        "KeyError 'probs' (model_from_description catches it, the function itself does not)"),
    "walls_not_pairs": (lambda: models.environment_from_description(
        {"kind": "gridworld", "height": 3, "width": 3, "walls": [5]}),
        "models/environments.py environment_from_description: tuple(5) TypeError; "
        "model_from_description turns it into the misleading 'incomplete model "
        "description: missing 'int' object is not iterable'"),
    "successors_str_index": (lambda: models.Environment(successors=("ab", [[[1.0]]])),
                             "models/environments.py _check_successors: torch.as_tensor(index) "
                             "unguarded: TypeError (ValueError for a ragged index)"),
    "successors_not_a_pair": (lambda: models.Environment(successors=5),
                              "models/environments.py: _check_successors(*successors) TypeError "
                              "when successors is not an (index, probs) pair"),
    "rowsparse_lists": (lambda: pgm.RowSparse([[0]], [[0.0]]),
                        "pgm/sparse.py RowSparse.__post_init__: AttributeError "
                        "'list' object has no attribute 'dim' for non-tensor arguments"),
    "gridworld_huge": (lambda: _in_small_process("GridWorld(10**12, 10**12)"),
                       "models/environments.py GridWorld: no size limit; the cell list of a "
                       "10**12 x 10**12 grid is built cell by cell (hangs, then runs out of "
                       "memory), e.g. from a corrupt description in a demonstrations file"),
    # --- recognition, policies, data
    "recognition_obs_str": (lambda: PolicyRecognition(_GRID, "obs"),
                            "models/recognition.py PolicyRecognition: AttributeError "
                            "'str' object has no attribute 'n_states'"),
    "policy_str": (lambda: _MODEL.log_likelihood(_DEMOS, "abc"),
                   "models/policies.py action_probabilities: torch.as_tensor(policy) "
                   "unguarded: TypeError"),
    "policy_ragged": (lambda: _MODEL.log_likelihood(_DEMOS, [[1.0], [0.5, 0.5]]),
                      "models/policies.py: ValueError 'expected sequence of length 1'"),
    "policy_huge": (lambda: _MODEL.log_likelihood(_DEMOS, [2**70] * 6),
                    "models/policies.py: ValueError 'Overflow when unpacking long long'"),
    "policy_complex": (lambda: _MODEL.log_likelihood(_DEMOS, torch.zeros(6, dtype=torch.cfloat)),
                       "models/policies.py: NotImplementedError 'lt_cpu' for ComplexFloat"),
    "policy_none": (lambda: _MODEL.log_likelihood(_DEMOS, None),
                    "models/policies.py: RuntimeError 'Could not infer dtype of NoneType'"),
    "demos_none": (lambda: Demonstrations(None),
                   "models/demonstrations.py: TypeError 'NoneType' object is not iterable"),
    "demos_scalar_entry": (lambda: Demonstrations([np.int64(3)]),
                           "models/demonstrations.py: TypeError 'len() of a 0-d tensor'"),
    "demos_meta_list": (lambda: Demonstrations([[0, 1]], meta=[1, 2]),
                        "models/demonstrations.py: dict(meta) TypeError for a non-dict meta "
                        "(also when loading a file whose metadata is a JSON list)"),
    "demos_meta_deep": (lambda: _load_csv("[" * 100_000),
                        "models/demonstrations.py _load_csv: RecursionError from json.loads "
                        "of deeply nested metadata"),
    "demos_meta_digits": (lambda: _load_csv("1" * 5000),
                          "models/demonstrations.py: ValueError (int of > 4300 digits) is not a "
                          "JSONDecodeError, so it escapes"),
    "npz_encrypted": (lambda: Demonstrations.load(_encrypted_npz()),
                      "models/demonstrations.py _load_npz: a corrupt .npz whose zip entry has "
                      "the 'encrypted' flag set raises zipfile's RuntimeError ('password "
                      "required'), which is not caught"),
    "demos_getitem_str": (lambda: _DEMOS["a"],
                          "models/demonstrations.py __getitem__: TypeError for a str index"),
    "demos_visited_small": (lambda: Demonstrations([[0, 1]], states=[[5, 0]]).visited(2),
                            "models/demonstrations.py visited: IndexError for states >= "
                            "n_states (states are never range-checked)"),
    # --- priors
    "potts_beta_str": (lambda: Potts(_GRID.neighbors, "x"),
                       "models/priors/potts.py: math.isfinite('x') TypeError"),
    "potts_beta_none": (lambda: Potts(_GRID.neighbors, None),
                        "models/priors/potts.py: math.isfinite(None) TypeError"),
    "potts_neighbors_str": (lambda: Potts("edges", 1.0),
                            "models/priors/potts.py: torch.as_tensor('edges') TypeError"),
    "potts_negative_edge": (lambda: Potts([[-1, 0]], 1.0),
                            "models/priors/potts.py: a negative state index is accepted and "
                            "log_prob silently wraps it to the last state"),
    "potts_beta_huge": (lambda: _finite(Potts(_GRID.neighbors, 1e308).log_prob(
        torch.zeros(6, dtype=torch.long), 4)),
        "models/priors/potts.py: beta * sum(w) overflows: log_prob = +inf (and mrf.solve "
        "returns an arbitrary labelling with 'invalid value in cast' warnings)"),
    "goal_beta_huge": (lambda: _finite(GoalDirected(_GRID, 0, beta=1e308).log_prob(
        torch.zeros(6, dtype=torch.long), 4)),
        "models/priors/goal.py Boltzmann: beta * q overflows to -inf, log_softmax gives NaN: "
        "log_prob is NaN"),
    "goal_goals_str": (lambda: GoalDirected(_GRID, "ab"),
                       "models/priors/goal.py: int('a') ValueError"),
    "goal_goals_none": (lambda: GoalDirected(_GRID, None),
                        "models/priors/goal.py: TypeError 'NoneType' object is not iterable"),
    "goal_goals_numpy": (lambda: GoalDirected(_GRID, np.int64(2)),
                         "models/priors/goal.py: isinstance(goals, int) is False for "
                         "np.int64: TypeError 'numpy.int64' object is not iterable"),
    "goal_goals_fraction": (lambda: GoalDirected(_GRID, [1.5]),
                            "models/priors/goal.py: int(1.5) silently truncates the goal "
                            "state to 1"),
    "goal_beta_str": (lambda: GoalDirected(_GRID, 1, beta="x"),
                      "models/priors/goal.py: math.isfinite('x') TypeError"),
    "goal_gamma_str": (lambda: GoalDirected(_GRID, 1, gamma="x"),
                       "models/planning.py value_iteration: '<' between int and str TypeError"),
    "boltzmann_q_huge": (lambda: __import__("models.priors").priors.Boltzmann(
        torch.full((6, 4), 1e308, dtype=torch.float64), beta=10.0).log_prob(
            torch.zeros(6, dtype=torch.long), 4),
        "models/priors/goal.py Boltzmann: RuntimeError 'value cannot be converted to type "
        "float without overflow'"),
    # --- inference
    "em_seed_str": (lambda: inference.em(_MODEL, _DEMOS, seed="a"),
                    "inference/em.py: seed unchecked: RuntimeError from manual_seed"),
    "em_seed_float": (lambda: inference.em(_MODEL, _DEMOS, seed=1.5),
                      "inference/em.py: RuntimeError 'manual_seed expected a long'"),
    "em_seed_huge": (lambda: inference.em(_MODEL, _DEMOS, seed=2**70),
                     "inference/em.py: ValueError 'Overflow when unpacking long long'"),
    "em_init_str": (lambda: inference.em(_MODEL, _DEMOS, init="abc"),
                    "inference/em.py _check_args -> action_probabilities: TypeError"),
    "em_enum_impossible": (lambda: inference.em(
        PolicyRecognition(GridWorld(1, 3), models.ExactObservation(GridWorld(1, 3))),
        Demonstrations([[0, 2]]), max_iter=3, engine="enum"),
        "inference/em.py: with engine='enum' impossible data give an EMResult with "
        "log_likelihood = -inf (history, soft_history, restarts all -inf) instead of "
        "ImpossibleData as engine='chain' raises"),
}


#: Regressions not fixed yet, run as strict xfails: add a newly found bug to REGRESSIONS and
#: here (and its kind to strategies.KNOWN_BUGS), delete it here once fixed. Empty: all 54
#: inputs the fuzzer found in the first 15,000 examples are fixed.
OPEN: set[str] = set()


#: Bugs whose current ModelError message is misleading: the fixed one must name this.
MESSAGE_MUST_NAME = {"sigma_tiny": "sigma"}


def _in_small_process(call: str) -> None:
    """Run ``models.<call>`` in a child limited to 1.2 GiB of address space and 20 s of CPU
    (an alarm in this process is not safe: gc finalizers can swallow it); raise ModelError if
    the child got one, else AssertionError with what happened."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (int(1.2 * 2**30),) * 2)
        resource.setrlimit(resource.RLIMIT_CPU, (20, 20))

    code = ("from models import *\nfrom pgm.errors import ModelError\ntry:\n"
            f"    {call}\nexcept ModelError as exc:\n    print('ModelError', exc)\n")
    root = str(Path(__file__).resolve().parents[1])
    done = subprocess.run([sys.executable, "-c", code], preexec_fn=limit, capture_output=True,
                          text=True, timeout=120, cwd=root)
    if done.stdout.startswith("ModelError"):
        raise ModelError(done.stdout)
    raise AssertionError(f"{call}: status {done.returncode}, {done.stderr[-300:]}")


def _normalised(post):
    """The Posterior if its marginals are distributions (finite, summing to one per step)."""
    g = post.state_marginals
    if not (torch.isfinite(g).all() and torch.allclose(g.sum(-1), torch.ones(()).double())):
        raise AssertionError(f"marginals are not distributions: {g}")
    return post


def _finite(x):
    x = torch.as_tensor(x)
    if not torch.isfinite(x).all():
        raise AssertionError(f"non-finite result {x}")
    return x


def _load_csv(header: str):
    path = _tmp_csv()
    path.write_text(f"# pgm {header}\ntrajectory,time,observation\n0,0,1\n")
    return Demonstrations.load(path)


def _encrypted_npz():
    """A valid demonstrations .npz whose first central-directory entry claims encryption."""
    path = _tmp_csv().with_suffix(".npz")
    Demonstrations([np.array([0, 1])]).save(path)
    blob = bytearray(path.read_bytes())
    entry = blob.index(b"PK\x01\x02")
    blob[entry + 8] |= 1  # general purpose bit 0: encrypted
    path.write_bytes(bytes(blob))
    return path


def _tmp_csv():
    import tempfile

    return Path(tempfile.mkdtemp()) / "demos.csv"


@pytest.mark.parametrize("name", [
    pytest.param(name, marks=[pytest.mark.xfail(strict=True, reason=reason)] if name in OPEN
                 else []) for name, (_, reason) in REGRESSIONS.items()])
def test_regression(name):
    """Each input the fuzzer once broke: the call raises ModelError (naming the cause where
    MESSAGE_MUST_NAME says so) or gives a finite result; it never raises another exception,
    returns a non-finite value or accepts invalid input silently."""
    fn = REGRESSIONS[name][0]
    with contextlib.redirect_stderr(io.StringIO()), time_limit():
        try:
            fn()
        except ModelError as exc:
            needle = MESSAGE_MUST_NAME.get(name)
            assert needle is None or needle in str(exc), f"misleading message: {exc}"
            return
    if name in ("potts_negative_edge", "goal_goals_fraction", "complex_log_obs",
                "em_enum_impossible", "overflow_pos", "overflow_neg"):
        raise AssertionError(f"{name}: invalid input accepted without a ModelError")


def test_known_bug_kinds_exist():
    """Every KNOWN_BUGS kind names a kind that the strategies can draw."""
    import inspect

    source = inspect.getsource(fz)
    for k in fz.KNOWN_BUGS:
        group, name = k.split("/")
        assert f'"{name}"' in source or f"{name}=" in source or name in source, k

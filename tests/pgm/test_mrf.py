"""Tests of the Potts MAP solvers :mod:`pgm.mrf`.

Oracle: exhaustive enumeration of every labeling of tiny problems (S <= 7, A <= 3, so at most
2187 labelings), on random graphs, trees and chains with random weights and some ``-inf``
unaries; for single expansion moves, enumeration of every binary move.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pgm import ModelError, mrf

F64 = torch.float64
METHODS = ("icm", "expansion", "bp")


# --------------------------------------------------------------------------------------------
# Random instances and the brute-force oracle
# --------------------------------------------------------------------------------------------


def random_problem(rng: np.random.Generator, S: int, A: int, kind: str = "graph",
                   p_edge: float = 0.5, p_forbid: float = 0.2, beta: float | None = None):
    """(unary (S, A), edges (E, 2), weights (E,), beta) with every state keeping a finite label."""
    U = rng.normal(size=(S, A))
    U[rng.random((S, A)) < p_forbid] = -np.inf
    keep = rng.integers(0, A, S)
    U[np.arange(S), keep] = rng.normal(size=S)
    if kind == "chain":
        pairs = [(s, s + 1) for s in range(S - 1)]
    elif kind == "tree":
        pairs = [(int(rng.integers(0, s)), s) for s in range(1, S)]
    else:
        pairs = [(i, j) for i in range(S) for j in range(i + 1, S) if rng.random() < p_edge]
    pairs = [(j, i) if rng.random() < 0.5 else (i, j) for i, j in pairs]  # orientation is moot
    edges = torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)
    weights = torch.tensor(rng.random(len(pairs)) * 2, dtype=F64)
    if beta is None:
        beta = float(rng.choice([0.3, 1.0, 2.0, 5.0]))
    return torch.tensor(U, dtype=F64), edges, weights, beta


def all_scores(unary, edges, weights, beta):
    """(labelings (A**S, S), F of each) by enumeration."""
    U, ed, w = unary.numpy(), edges.numpy(), weights.numpy()
    S, A = U.shape
    labs = np.array(list(itertools.product(range(A), repeat=S)), dtype=np.int64)
    with np.errstate(invalid="ignore"):
        F = U[np.arange(S), labs].sum(1)
        if len(ed):
            F = F + beta * ((labs[:, ed[:, 0]] == labs[:, ed[:, 1]]) * w).sum(1)
    return labs, F


def naive_score(unary, edges, weights, beta, labels) -> float:
    total = sum(float(unary[s, int(labels[s])]) for s in range(unary.shape[0]))
    for (i, j), w in zip(edges.tolist(), weights.tolist(), strict=True):
        total += beta * w * (int(labels[i]) == int(labels[j]))
    return total


def score(problem, labels) -> float:
    return mrf.potts_score(*problem, labels)


def close(a: float, b: float, tol: float = 1e-9) -> bool:
    return a == b or abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def random_init(rng, problem):
    S, A = problem[0].shape
    return torch.tensor(rng.integers(0, A, S), dtype=torch.int64)


def assert_possible(problem, labels):
    U = problem[0]
    chosen = U[torch.arange(U.shape[0]), labels]
    assert torch.isfinite(chosen).all(), f"impossible label chosen at {labels.tolist()}"


# --------------------------------------------------------------------------------------------
# Score and output conventions
# --------------------------------------------------------------------------------------------


def test_potts_score_matches_naive_sum():
    rng = np.random.default_rng(1)
    for _ in range(20):
        problem = random_problem(rng, int(rng.integers(1, 7)), int(rng.integers(1, 4)))
        labels = random_init(rng, problem)
        got = score(problem, labels)
        want = naive_score(*problem, labels)
        assert close(got, want) or (got == want == -math.inf)


def test_outputs_are_int64_labelings_and_deterministic():
    rng = np.random.default_rng(2)
    problem = random_problem(rng, 6, 3)
    for method in METHODS:
        out = mrf.solve(*problem, method=method)
        assert out.dtype == torch.int64 and out.shape == (6,)
        assert ((out >= 0) & (out < 3)).all()
        assert torch.equal(out, mrf.solve(*problem, method=method))


def test_numpy_and_list_inputs_are_accepted():
    rng = np.random.default_rng(3)
    U, ed, w, beta = random_problem(rng, 5, 3, p_forbid=0.0)
    want = mrf.alpha_expansion(U, ed, w, beta)
    got = mrf.alpha_expansion(U.numpy(), ed.tolist(), w.tolist(), np.float64(beta))
    assert torch.equal(got, want)


def test_no_edges_gives_the_per_state_argmax():
    rng = np.random.default_rng(4)
    U = torch.tensor(rng.normal(size=(5, 3)), dtype=F64)
    for edges, weights in (([], []), (torch.zeros(0, 2, dtype=torch.int64), torch.zeros(0))):
        for method in METHODS:
            assert torch.equal(mrf.solve(U, edges, weights, 2.0, method=method), U.argmax(1))


def test_parallel_edges_add_up():
    rng = np.random.default_rng(5)
    U, ed, w, beta = random_problem(rng, 6, 3)
    doubled = (U, torch.cat([ed, ed.flip(1)]), torch.cat([0.25 * w, 0.75 * w]), beta)
    for method in METHODS:
        a = mrf.solve(U, ed, w, beta, method=method)
        b = mrf.solve(*doubled, method=method)
        assert close(score((U, ed, w, beta), a), score(doubled, b))


# --------------------------------------------------------------------------------------------
# Optimality against enumeration
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["chain", "tree"])
def test_bp_is_exact_on_chains_and_trees(kind):
    rng = np.random.default_rng(10)
    for _ in range(40):
        problem = random_problem(rng, int(rng.integers(2, 8)), int(rng.integers(2, 4)), kind=kind)
        _, F = all_scores(*problem)
        got = score(problem, mrf.max_product_bp(*problem))
        assert close(got, float(F.max())), (got, float(F.max()))


def test_expansion_and_bp_find_the_optimum_and_beat_icm():
    rng = np.random.default_rng(11)
    n, hits = 120, {"expansion": 0, "bp": 0}
    for _ in range(n):
        S, A = int(rng.integers(2, 8)), int(rng.integers(2, 4))
        problem = random_problem(rng, S, A, p_edge=float(rng.uniform(0.2, 0.8)))
        U, _, w, beta = problem
        _, F = all_scores(*problem)
        f_opt = float(F.max())
        init = random_init(rng, problem)
        f_icm = score(problem, mrf.icm(*problem, init=init))
        f_exp = score(problem, mrf.alpha_expansion(*problem, init=init))
        f_bp = score(problem, mrf.max_product_bp(*problem, init=init))
        for name, f in (("expansion", f_exp), ("bp", f_bp)):
            assert f >= f_icm - 1e-12 * max(1.0, abs(f_icm)), (name, f, f_icm)
            assert f <= f_opt + 1e-9
            hits[name] += close(f, f_opt)
        # Potts factor-2 bound of expansion's local optimum (Boykov, Veksler & Zabih 2001)
        f_up = float(U.max(1).values.sum()) + beta * float(w.sum())
        assert f_up - f_exp <= 2 * (f_up - f_opt) + 1e-9
    assert hits["expansion"] >= 0.9 * n, hits
    assert hits["bp"] >= 0.8 * n, hits


def test_each_expansion_move_is_the_best_binary_move():
    """The min cut equals enumeration over all 2**S keep/switch choices (private helper)."""
    rng = np.random.default_rng(12)
    for _ in range(60):
        S, A = int(rng.integers(2, 8)), int(rng.integers(2, 4))
        problem = random_problem(rng, S, A)
        p = mrf._Problem(*problem)
        labels = rng.integers(0, A, S)
        alpha = int(rng.integers(0, A))
        moves = np.array(list(itertools.product([False, True], repeat=S)))
        best = max(p.score(np.where(m, alpha, labels)) for m in moves)
        got = p.score(mrf._expansion_move(p, labels, alpha))
        assert close(got, best) or got == best == -math.inf, (got, best)


# --------------------------------------------------------------------------------------------
# ICM properties
# --------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), S=st.integers(1, 9), A=st.integers(1, 4),
       p_edge=st.floats(0.0, 1.0), beta=st.sampled_from([0.0, 0.5, 1.0, 3.0, 20.0]))
def test_icm_never_decreases_the_score_and_stops_at_a_single_site_optimum(seed, S, A, p_edge,
                                                                          beta):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, S, A, p_edge=p_edge, beta=beta)
    init = random_init(rng, problem)
    out = mrf.icm(*problem, init=init)
    f_init, f_out = score(problem, init), score(problem, out)
    assert f_out >= f_init - 1e-12 * max(1.0, abs(f_out))
    assert_possible(problem, out)
    assert torch.equal(mrf.icm(*problem, init=out), out)  # a fixed point
    for s in range(S):  # no single-state change improves F
        for a in range(A):
            other = out.clone()
            other[s] = a
            assert score(problem, other) <= f_out + 1e-9 * max(1.0, abs(f_out))


def test_icm_from_default_start_improves_on_the_argmax():
    rng = np.random.default_rng(13)
    problem = random_problem(rng, 7, 3)
    argmax = problem[0].argmax(1)
    assert score(problem, mrf.icm(*problem)) >= score(problem, argmax)


# --------------------------------------------------------------------------------------------
# Limits: beta = 0, large beta, impossible labels
# --------------------------------------------------------------------------------------------


def test_zero_beta_gives_the_per_state_argmax_for_every_method():
    rng = np.random.default_rng(20)
    for _ in range(10):
        U, ed, w, _ = random_problem(rng, 7, 3)
        for method in METHODS:
            assert torch.equal(mrf.solve(U, ed, w, 0.0, method=method), U.argmax(1))
            assert torch.equal(mrf.solve(U, ed, torch.zeros_like(w), 3.0, method=method),
                               U.argmax(1))


def test_large_beta_chain_gives_a_constant_labeling():
    rng = np.random.default_rng(21)
    for _ in range(10):
        U, ed, w, _ = random_problem(rng, 7, 3, kind="chain", p_forbid=0.0)
        w = w + 0.5
        best_constant = int(U.sum(0).argmax())
        for method in ("expansion", "bp"):
            out = mrf.solve(U, ed, w, 1e4, method=method)
            assert torch.equal(out, torch.full((7,), best_constant)), (method, out.tolist())
        # ICM is only a local ascent: it may stop at a boundary, never above the optimum
        icm_out = mrf.icm(U, ed, w, 1e4)
        assert score((U, ed, w, 1e4), icm_out) <= score((U, ed, w, 1e4), out) + 1e-9


def test_impossible_labels_are_never_chosen():
    rng = np.random.default_rng(22)
    for _ in range(30):
        problem = random_problem(rng, int(rng.integers(2, 8)), 3, p_forbid=0.5)
        init = random_init(rng, problem)  # may well start on impossible labels
        for method in METHODS:
            assert_possible(problem, mrf.solve(*problem, init=init, method=method))
            assert_possible(problem, mrf.solve(*problem, method=method))


def test_impossible_label_resists_a_strong_pull():
    # every state prefers label 0 and beta is huge, but state 2 cannot take label 0
    U = torch.zeros(5, 2, dtype=F64)
    U[:, 0] = 1.0
    U[2, 0] = -math.inf
    ed = torch.tensor([[0, 1], [1, 2], [2, 3], [3, 4]])
    w = torch.ones(4, dtype=F64)
    for method in METHODS:
        out = mrf.solve(U, ed, w, 1e3, init=torch.zeros(5, dtype=torch.int64), method=method)
        assert out[2] == 1
        assert torch.isfinite(torch.tensor(score((U, ed, w, 1e3), out)))
    assert torch.equal(mrf.alpha_expansion(U, ed, w, 1e3), torch.ones(5, dtype=torch.int64))


# --------------------------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------------------------


def _good():
    U = torch.zeros(3, 2, dtype=F64)
    return {"unary": U, "edges": torch.tensor([[0, 1], [1, 2]]),
            "weights": torch.ones(2, dtype=F64), "beta": 1.0}


def _nan_unary():
    U = torch.zeros(3, 2, dtype=F64)
    U[1, 0] = math.nan
    return U


def _pos_inf_unary():
    U = torch.zeros(3, 2, dtype=F64)
    U[2, 1] = math.inf
    return U


def _dead_unary():
    U = torch.zeros(3, 2, dtype=F64)
    U[1] = -math.inf
    return U


BAD = [
    ({"unary": torch.zeros(3, dtype=F64)}, r"unary must be .*\(S, A\).*shape \(3,\)"),
    ({"unary": torch.zeros(0, 2, dtype=F64)}, r"unary must be a non-empty"),
    ({"unary": _nan_unary()}, r"unary\[1, 0\] \(state 1, label 0\) is NaN"),
    ({"unary": _pos_inf_unary()}, r"unary\[2, 1\] \(state 2, label 1\) is \+inf"),
    ({"unary": _dead_unary()}, r"unary\[1\] \(state 1\) is -inf for every label"),
    ({"edges": torch.tensor([0, 1])}, r"edges must be an \(E, 2\)"),
    ({"edges": torch.tensor([[0, 1], [1, 3]])}, r"edges\[1\] = \(1, 3\) refers to state 3"),
    ({"edges": torch.tensor([[0, 1], [-1, 2]])}, r"edges\[1\] .* refers to state -1"),
    ({"edges": torch.tensor([[0, 1], [2, 2]])}, r"edges\[1\] = \(2, 2\) is a self-loop"),
    ({"edges": torch.tensor([[0.0, 1.0], [1.0, 2.0]])}, r"edges must hold integers"),
    ({"weights": torch.ones(3, dtype=F64)}, r"weights must have shape \(E,\) = \(2,\)"),
    ({"weights": torch.tensor([1.0, -0.5])}, r"weights\[1\] \(edge 1 = \(1, 2\)\) .* negative"),
    ({"weights": torch.tensor([math.inf, 1.0])}, r"weights\[0\] .* not finite"),
    ({"beta": -1.0}, r"beta must be a finite number >= 0, got -1"),
    ({"beta": math.nan}, r"beta must be a finite number >= 0"),
    ({"beta": "big"}, r"beta must be a finite number >= 0"),
]


@pytest.mark.parametrize("change, message", BAD)
@pytest.mark.parametrize("method", METHODS)
def test_bad_problems_raise_model_error(change, message, method):
    kwargs = {**_good(), **change}
    with pytest.raises(ModelError, match=message):
        mrf.solve(**kwargs, method=method)


@pytest.mark.parametrize("init, message", [
    (torch.tensor([0, 1]), r"init must be an \(S,\) = \(3,\) integer labeling"),
    (torch.tensor([0, 2, 1]), r"init\[1\] = 2 \(state 1\) is not a label in 0..1"),
    (torch.tensor([0.0, 1.0, 0.0]), r"init must hold integers"),
])
def test_bad_init_raises_model_error(init, message):
    for method in METHODS:
        with pytest.raises(ModelError, match=message):
            mrf.solve(**_good(), init=init, method=method)


def test_bad_labels_and_settings_raise_model_error():
    with pytest.raises(ModelError, match=r"labels\[0\] = -1"):
        mrf.potts_score(**_good(), labels=torch.tensor([-1, 0, 0]))
    with pytest.raises(ModelError, match=r"unknown method 'graphcut'; choose one of 'icm'"):
        mrf.solve(**_good(), method="graphcut")
    with pytest.raises(ModelError, match=r"max_sweeps must be a positive integer"):
        mrf.icm(**_good(), max_sweeps=0)
    with pytest.raises(ModelError, match=r"max_cycles must be a positive integer"):
        mrf.alpha_expansion(**_good(), max_cycles=1.5)
    with pytest.raises(ModelError, match=r"damping must be in \[0, 1\)"):
        mrf.max_product_bp(**_good(), damping=1.0)
    with pytest.raises(ModelError, match=r"max_iter must be a positive integer"):
        mrf.max_product_bp(**_good(), max_iter=-3)

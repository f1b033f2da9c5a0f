"""The benchmark harness's own arithmetic (bench/ is not the library, but its numbers are
reported): estimator errors, shares of a problem, and the float64 patch of pomegranate."""

import math

import numpy as np
import pytest
import torch

import pgm
from bench._timing import Timing
from bench.estimators import Estimate, errors
from bench.peer_rows import Share
from bench.problems import gridworld


def test_errors_scalar_and_array():
    e = errors(Estimate(1.3, 0.3, {"ESS": 10.0}), Estimate(1.0, 0.4))
    assert e["|error|"] == pytest.approx(0.3)
    assert e["error / stderr"] == pytest.approx(0.3 / 0.5)  # sqrt(0.3^2 + 0.4^2) = 0.5
    assert e["ESS"] == 10.0
    a = errors(Estimate(np.array([0.1, 0.5, 0.0]), np.array([0.1, 0.2, 0.0])),
               Estimate(np.array([0.0, 0.9, 0.0])))
    assert a["max |error|"] == pytest.approx(0.4)
    # the zero-stderr entry is left out of the RMS: sqrt((1^2 + 2^2) / 2)
    assert a["RMS error / stderr"] == pytest.approx(math.sqrt(2.5))
    assert "RMS error / stderr" not in errors(Estimate(np.ones(2)), Estimate(np.zeros(2)))


def test_share_scales_time_and_reruns_ours_on_the_share():
    p = gridworld(4, 6, 20, seed=3)
    share = Share.of(p, n=2, T=5)
    assert (share.n, share.T, share.scale, share.whole) == (2, 5, 12.0, False)
    t = share.timing(Timing(0.5, [0.5]))
    assert t.seconds == pytest.approx(6.0) and "x12" in t.extrapolated
    log_init, log_trans, log_obs, _ = p.potentials()
    direct = pgm.log_likelihood(log_init, log_trans, log_obs[:2, :5].contiguous())
    assert share.ours_log_lik == pytest.approx(float(direct.sum()), rel=1e-12)
    whole = Share.of(p, n=100)  # clipped to the problem: the whole, timing unscaled
    assert whole.whole and whole.ours_log_lik is None
    assert whole.timing(Timing(0.5, [0.5])).extrapolated is None


def test_pomegranate_sparse_float64_patch():
    pytest.importorskip("pomegranate")
    from bench.peers import pomegranate_peer

    p = gridworld(5, 3, 40, seed=1)
    ours = float(pgm.log_likelihood(*p.potentials()).sum())
    share = Share.of(p)
    diffs = {}
    for kind in ("sparse", "sparse32", "dense"):
        out = pomegranate_peer(kind, "forward").prepare(share)()
        diffs[kind] = abs(float(out.sum()) - ours) / abs(ours)
    assert diffs["sparse"] < 1e-12 and diffs["dense"] < 1e-12
    assert diffs["sparse32"] > 1e-9  # stock SparseHMM computes its messages in float32
    from pomegranate.hmm import sparse_hmm

    assert sparse_hmm.torch is torch  # the patch is undone after each call

"""The evidence study's pieces: the reliability summary, and one calibration task."""

import math

import numpy as np
import pytest

from experiments.evidence_study import report, tasks

pytestmark = pytest.mark.usefixtures("torch_single_thread")


def test_reliability_of_calibrated_and_overconfident_forecasts():
    rng = np.random.default_rng(0)
    p = rng.uniform(size=20000)
    calibrated = report.reliability(p, rng.uniform(size=p.size) < p)
    assert calibrated["ece"] < 0.02 and sum(b["n"] for b in calibrated["bins"]) == p.size
    for b in calibrated["bins"]:
        assert abs(b["observed"] - b["predicted"]) < 4 * b["stderr"] + 1e-3
    sharp = np.clip(1.5 * (p - 0.5) + 0.5, 0, 1)  # the same events, stated too confidently
    over = report.reliability(sharp, rng.uniform(size=p.size) < p)
    assert over["ece"] > 0.05 and over["log_score"] < calibrated["log_score"]
    assert calibrated["brier"] == pytest.approx(np.mean(p * (1 - p)), abs=0.01)


def test_calibration_task_records_exact_posterior_probabilities():
    world = {"height": 1, "width": 3, "slip": 0.1, "p_correct": 0.8}
    specs = [{"prior": "goal", "goal": 0, "beta": 1.0}, {"prior": "goal", "goal": 2, "beta": 1.0}]
    recs = tasks.calibration_task("goals", world, specs, truth=1, seeds=[0, 1], n_traj=2,
                                  length=4)
    assert [r["seed"] for r in recs] == [0, 1]
    for r in recs:
        l0, l1 = r["log_evidence"]
        assert r["p0"] == pytest.approx(1 / (1 + math.exp(l1 - l0)), abs=1e-12)
        assert 0 <= r["plugin_p0"] <= 1

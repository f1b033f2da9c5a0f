"""The ``pgm`` command line under interruption and bad input.

* ``pgm fit --output`` saves the best fit so far after every restart; Ctrl-C keeps that file,
  prints one line saying where it is and exits 130; the restart-by-restart fit gives exactly
  what one ``inference.em(..., n_restarts=k)`` call gives;
* exit codes: 0 success, 2 usage error, 1 model or data error with one ``pgm: error:`` line on
  stderr (``--verbose``: the traceback), 130 interrupted.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import inference
from cli import experts
from cli.main import main
from inference.results import load_fit
from models import Demonstrations, GridWorld, NeighborNoise, PolicyRecognition

pytestmark = pytest.mark.usefixtures("torch_single_thread")





def problem(path):
    demos = Demonstrations.load(path)
    from models import model_from_description

    return model_from_description(demos.meta["model"]), demos


# ----------------------------------------------------------------------------- restarts
def test_on_restart_reports_each_restart_and_changes_nothing():
    """em(on_restart=...) (the CLI's checkpoints) gives the result of a plain call, bit for bit,
    on a problem whose restarts end at different optima (the last restart is the best one
    here), and reports the best result so far after every restart."""
    env = GridWorld(3, 4, slip=0.2)
    model = PolicyRecognition(env, NeighborNoise(env, 0.5))
    demos = model.simulate(experts.random_policy(env, 0), 3, 8, seed=0)
    kwargs = dict(n_restarts=4, seed=3, max_iter=2, soft_iter=2, polish=False)
    whole = inference.em(model, demos, **kwargs)
    seen = []
    parts = inference.em(model, demos, on_restart=lambda best, done: seen.append(
        (done, best.log_posterior, list(best.restarts))), **kwargs)
    assert len(set(whole.restarts)) > 1  # the kicks matter: the restarts differ
    assert torch.equal(parts.policy, whole.policy) and torch.equal(parts.initial, whole.initial)
    for name in ("log_likelihood", "log_posterior", "history", "soft_history", "restarts",
                 "n_iter", "converged", "seed"):
        assert getattr(parts, name) == getattr(whole, name), name
    assert [done for done, _, _ in seen] == [1, 2, 3, 4]
    assert [r for _, _, r in seen] == [whole.restarts[:k] for k in range(1, 5)]
    assert all(b <= a for (_, a, _), (_, b, _) in zip(seen[1:], seen, strict=False))


def test_ctrl_c_on_the_second_restart_keeps_the_first(tmp_path, cli, monkeypatch, data_file):
    output = tmp_path / "fit.json"
    real_em = inference.em

    def em(*args, on_restart, **kwargs):
        def interrupted(best, done):  # Ctrl-C while the second restart runs
            if done == 2:
                raise KeyboardInterrupt
            on_restart(best, done)
        return real_em(*args, on_restart=interrupted, **kwargs)

    monkeypatch.setattr(inference, "em", em)
    code, out, err = cli("fit", str(data_file), "--restarts", "3", "--seed", "3",
                         "--output", str(output), "--quiet")
    assert code == 130 and out == ""
    assert err.count("\n") == 1 and str(output) in err and "1 of 3 restarts" in err
    record = load_fit(output)
    model, demos = problem(data_file)
    first = real_em(model, demos, n_restarts=1, seed=3)
    assert torch.equal(record.policy, first.policy)
    assert record.log_posterior == first.log_posterior and record.restarts == first.restarts
    assert record.extra["partial"] == {"restarts_done": 1, "restarts_requested": 3}
    assert record.seed == 3 and "accuracy" in record.extra
    assert [p.name for p in tmp_path.iterdir()] == ["fit.json"]  # no temporary files


def test_ctrl_c_before_any_restart_finishes(tmp_path, cli, monkeypatch, data_file):
    output = tmp_path / "fit.json"
    output.write_text("the previous run's file\n")

    def em(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(inference, "em", em)
    code, _, err = cli("fit", str(data_file), "--output", str(output), "-q")
    assert code == 130 and err == "pgm: interrupted\n"
    assert output.read_text() == "the previous run's file\n"  # untouched
    code, _, err = cli("fit", str(data_file), "-q")  # no --output
    assert code == 130 and err == "pgm: interrupted\n"


def test_complete_fit_file_matches_em(tmp_path, cli, data_file):
    output = tmp_path / "fit.json"
    code, out, err = cli("fit", str(data_file), "--restarts", "3", "--seed", "3",
                         "--max-iter", "30", "--output", str(output), "-q")
    assert code == 0, err
    record = load_fit(output)
    model, demos = problem(data_file)
    whole = inference.em(model, demos, n_restarts=3, seed=3, max_iter=30)
    assert torch.equal(record.policy, whole.policy) and record.restarts == whole.restarts
    assert record.history == whole.history and "partial" not in record.extra
    assert record.extra["source"] == str(data_file)
    assert set(record.extra["accuracy"]) == {"all", "visited", "unvisited"}
    assert record.model_description == demos.meta["model"]
    assert f"{record.log_likelihood:.3f}" in out


def test_demo_fit_json_loads(tmp_path, cli):
    code, _, err = cli("demo", "--size", "3", "--trajectories", "2", "--length", "6",
                       "--restarts", "1", "--output-dir", str(tmp_path), "-q")
    assert code == 0, err
    record = load_fit(tmp_path / "fit.json")
    demos = Demonstrations.load(tmp_path / "demos.npz")
    assert record.extra["goal"] == demos.meta["goal"]
    assert record.extra["true_policy"] == demos.meta["true_policy"]
    assert isinstance(record.model().env, GridWorld)


# ----------------------------------------------------------------------------- exit codes
def one_error_line(code, out, err, *needles):
    assert code == 1, err
    assert err.startswith("pgm: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize("content", [
    b"\xff\xfe\x00binary", b"[[1, 2], [3]]", b'[1, "a"]', b"[1e400]", b"[99999999999999999999999]",
    b"[true, false]", b"{\"policy\": {\"a\": 1}}", b"[" * 50_000, b"1" * 5000,
])
def test_bad_policy_files_are_one_line_errors(tmp_path, cli, content):
    policy = tmp_path / "policy.json"
    policy.write_bytes(content)
    one_error_line(*cli("simulate", "--height", "2", "--width", "2", "--policy",
                        str(policy), "--output", str(tmp_path / "d.npz"), "-q"), "policy.json")


def test_bad_goal_in_the_data_is_a_one_line_error_before_fitting(tmp_path, cli, monkeypatch,
                                                                 data_file):
    demos = Demonstrations.load(data_file)
    bad = tmp_path / "goal.npz"
    Demonstrations(demos.observations, demos.states, demos.actions,
                   meta={**demos.meta, "goal": "abc"}).save(bad)
    monkeypatch.setattr(inference, "em", None)  # must not be reached
    one_error_line(*cli("fit", str(bad), "--plot", str(tmp_path / "p.png"), "-q"),
                   "meta['goal']")


def test_fit_errors_are_one_line(tmp_path, cli, data_file):
    one_error_line(*cli("fit", str(data_file), "--output",
                        str(tmp_path / "missing" / "fit.json")), "does not exist")
    text = tmp_path / "demos.txt"
    text.write_text("hello")
    one_error_line(*cli("fit", str(text)), "demos.txt")
    one_error_line(*cli("fit", str(tmp_path)), "directory")
    demos = Demonstrations.load(data_file)
    wrong = tmp_path / "wrong.npz"
    Demonstrations([np.array([0, 99])], meta=demos.meta).save(wrong)  # symbol out of range
    one_error_line(*cli("fit", str(wrong), "-q"), "observation 99")


def test_verbose_error_shows_the_traceback(tmp_path, cli):
    policy = tmp_path / "policy.json"
    policy.write_text("[1, 2")
    code, _, err = cli("--verbose", "simulate", "--height", "2", "--width", "2",
                       "--policy", str(policy), "--output", str(tmp_path / "d.npz"))
    assert code == 1 and "Traceback" in err and "ModelError" in err


@pytest.mark.parametrize("argv", [
    ["fit", "demos.npz", "--restarts", "0"],
    ["fit", "demos.npz", "--engine", "exact"],
    ["simulate", "--height", "3", "--width", "3", "--slip", "2"],
    ["simulate", "--env", "frozenlake", "--height", "3"],
    ["render", "--length", "-1"],
    ["nonsense"],
])
def test_more_usage_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "usage:" in capsys.readouterr().err


def test_success_exits_0(tmp_path, capsys):
    assert main(["--version"]) == 0
    assert main(["fit", "--help"]) == 0
    capsys.readouterr()


# ----------------------------------------------------------------------------- known bugs
@pytest.mark.parametrize("header", ["[" * 100_000, "1" * 5000, "[1, 2]"])
def test_corrupt_csv_metadata_is_a_one_line_error(tmp_path, cli, header):
    bad = tmp_path / "demos.csv"
    bad.write_text(f"# pgm {header}\ntrajectory,time,observation\n0,0,1\n")
    one_error_line(*cli("fit", str(bad)), "demos.csv")


@pytest.mark.parametrize("observation", ["exact", {"kind": "neighbor_noise", "p_correct": "x"}])
def test_corrupt_model_description_is_a_one_line_error(tmp_path, cli, data_file, observation):
    demos = Demonstrations.load(data_file)
    meta = json.loads(json.dumps(demos.meta))
    meta["model"]["observation"] = observation
    bad = tmp_path / "demos.npz"
    Demonstrations(demos.observations, meta=meta).save(bad)
    one_error_line(*cli("fit", str(bad)), "observation")

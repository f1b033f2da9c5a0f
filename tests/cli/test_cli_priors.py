"""`pgm fit --prior ...`: MAP-EM from the command line."""

from __future__ import annotations

import json

import pytest

from cli.main import main


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("priors") / "d.npz"
    assert main(["simulate", "--height", "5", "--width", "5", "--obs", "neighbor",
                 "--policy", "goal:4,4", "--trajectories", "3", "--length", "10",
                 "--output", str(path), "--quiet"]) == 0
    return path


def accuracy(path):
    return json.loads(path.read_text())["accuracy"]


def test_goal_prior_generalises_where_ml_cannot(demos_file, tmp_path):
    ml, goal = tmp_path / "ml.json", tmp_path / "goal.json"
    assert main(["fit", str(demos_file), "--restarts", "2", "--output", str(ml), "--quiet"]) == 0
    assert main(["fit", str(demos_file), "--restarts", "2", "--prior", "goal", "--goal", "4,4",
                 "--output", str(goal), "--quiet"]) == 0
    assert accuracy(goal)["unvisited"] > accuracy(ml)["unvisited"]
    assert accuracy(goal)["unvisited"] >= 0.9


def test_potts_prior_with_cross_validated_beta(demos_file, tmp_path, capsys):
    out = tmp_path / "potts.json"
    assert main(["fit", str(demos_file), "--restarts", "2", "--prior", "potts",
                 "--cv", "0,1", "--folds", "3", "--output", str(out)]) == 0
    assert "beta" in capsys.readouterr().out
    assert json.loads(out.read_text())["result"]["log_posterior"] is not None


@pytest.mark.parametrize("flags, message", [
    (["--prior", "categorical"], "--action-probs"),
    (["--prior", "goal"], "--goal"),
    (["--prior", "goal", "--goal", "9,9"], "outside"),
])
def test_bad_prior_options_exit_1_with_one_line(demos_file, capsys, flags, message):
    assert main(["fit", str(demos_file), "--restarts", "1", "--quiet", *flags]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]

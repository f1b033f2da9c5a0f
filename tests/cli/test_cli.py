"""Tests of the ``pgm`` command line (:mod:`cli`): demo, simulate -> fit, render, errors.

Commands run in-process through ``cli.main.main(argv)``; one subprocess checks
``python -m cli --help``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from cli import experts
from cli.main import demo_layout, main
from cli.plots import plot_policies
from models import Demonstrations, GridWorld, model_from_description
from pgm.errors import ModelError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def simulate(cli, path, *extra: str) -> None:
    """A 4x4 grid with a wall, an expert heading for (3, 3): 10 trajectories x 20 steps."""
    code, _, err = cli("simulate", "--height", "4", "--width", "4", "--walls", "1,1",
                       "--slip", "0.05", "--obs", "neighbor", "--p-correct", "0.85",
                       "--policy", "goal:3,3", "--trajectories", "10", "--length", "20",
                       "--seed", "1", "--output", str(path), "--quiet", *extra)
    assert code == 0, err


# ----------------------------------------------------------------------------- demo
def test_demo_writes_plot_data_and_fit(tmp_path, cli):
    out_dir = tmp_path / "out"
    code, out, err = cli("demo", "--size", "4", "--trajectories", "6", "--length", "20",
                         "--restarts", "1", "--seed", "0", "--output-dir", str(out_dir),
                         "--quiet")
    assert code == 0, err
    for label in ("log-likelihood, fit", "log-likelihood, true policy", "accuracy, all states",
                  "accuracy, visited states", "accuracy, unvisited states", "EM iterations",
                  "restarts", "wall time"):
        assert label in out
    assert "wrote" not in out  # --quiet: the table only
    assert (out_dir / "policy.png").read_bytes()[:8] == PNG_MAGIC

    fit = json.loads((out_dir / "fit.json").read_text())
    model = model_from_description(fit["model"])
    walls, goal = demo_layout(4)
    assert isinstance(model.env, GridWorld) and list(map(tuple, fit["model"]["environment"]
                                                         ["walls"])) == walls
    assert len(fit["result"]["policy"]["data"]) == model.n_states == 16 - len(walls)
    result = fit["result"]
    assert result["seed"] == 0 and result["n_iter"] >= 1 and result["seconds"] > 0
    assert result["history"] and result["log_posterior"] <= result["log_likelihood"]
    assert fit["accuracy"]["visited"] >= 0.8
    assert fit["true_policy"] == experts.goal_policy(model.env, goal).tolist()

    demos = Demonstrations.load(out_dir / "demos.npz")
    assert len(demos) == 6 and demos.states is not None
    assert demos.meta["model"] == fit["model"]
    assert demos.meta["true_policy"] == fit["true_policy"]


def test_demo_chatter_without_quiet(tmp_path, cli):
    code, out, _ = cli("demo", "--size", "3", "--trajectories", "2", "--length", "8",
                       "--restarts", "1", "--output-dir", str(tmp_path))
    assert code == 0
    assert "wrote" in out and str(tmp_path / "fit.json") in out


# ----------------------------------------------------------------------------- simulate / fit
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_simulate_then_fit_from_the_file_alone(tmp_path, suffix, cli):
    data = tmp_path / f"demos{suffix}"
    simulate(cli, data)
    demos = Demonstrations.load(data)
    env = model_from_description(demos.meta["model"]).env
    assert demos.meta["true_policy"] == experts.goal_policy(env, (3, 3)).tolist()
    assert demos.meta["goal"] == [3, 3]

    fit_json, plot = tmp_path / "fit.json", tmp_path / "policy.svg"
    code, out, err = cli("fit", str(data), "--restarts", "2", "--output", str(fit_json),
                         "--plot", str(plot), "--quiet")
    assert code == 0, err
    assert "accuracy, visited states" in out
    fit = json.loads(fit_json.read_text())
    assert fit["model"] == demos.meta["model"]
    assert fit["accuracy"]["visited"] >= 0.8
    assert len(fit["result"]["restarts"]) == 2
    assert plot.read_text().lstrip().startswith("<?xml")


def test_fit_without_truth_reports_no_accuracy(tmp_path, cli):
    data = tmp_path / "demos.npz"
    simulate(cli, data)
    demos = Demonstrations.load(data)
    meta = {"model": demos.meta["model"]}  # no true policy, no states
    Demonstrations(demos.observations, meta=meta).save(data)
    code, out, err = cli("fit", str(data), "--restarts", "1", "--engine", "enum",
                         "--learn-initial", "--max-iter", "3", "--quiet")
    assert code == 0, err
    assert "log-likelihood, fit" in out and "accuracy" not in out


def test_simulate_other_observations_and_policy_file(tmp_path, cli):
    policy_file = tmp_path / "policy.json"
    policy_file.write_text(json.dumps({"policy": [4] * 9}))  # a fit.json-like object: all stay
    code, _, err = cli("simulate", "--height", "3", "--width", "3", "--stay", "--obs",
                       "gaussian", "--sigma", "0.3", "--policy", str(policy_file),
                       "--trajectories", "2", "--length", "5", "--output",
                       str(tmp_path / "g.csv"), "-q")
    assert code == 0, err
    demos = Demonstrations.load(tmp_path / "g.csv")
    assert not demos.discrete and demos.meta["true_policy"] == [4] * 9
    assert all(bool((s == s[0]).all()) for s in demos.states)  # the agent never moves

    code, _, err = cli("simulate", "--height", "3", "--width", "3", "--obs", "exact",
                       "--policy", "random", "--output", str(tmp_path / "e.npz"), "-q")
    assert code == 0, err
    demos = Demonstrations.load(tmp_path / "e.npz")
    assert all(torch.equal(y, s) for y, s in zip(demos.observations, demos.states, strict=True))


def test_simulate_gymnasium_frozenlake(tmp_path, cli):
    pytest.importorskip("gymnasium")
    data = tmp_path / "fl.npz"
    code, _, err = cli("simulate", "--env", "frozenlake", "--obs", "exact",
                       "--trajectories", "3", "--length", "10", "--output", str(data), "-q")
    assert code == 0, err
    assert Demonstrations.load(data).meta["model"]["environment"]["kind"] == "gymnasium"
    code, out, err = cli("fit", str(data), "--restarts", "1", "-q")
    assert code == 0, err
    assert "FrozenLake" in out


# ----------------------------------------------------------------------------- render
def test_render_dot(tmp_path, cli):
    path = tmp_path / "figure31.dot"
    code, out, err = cli("render", "--length", "2", "--output", str(path))
    assert code == 0, err
    assert out.strip() == str(path)
    source = path.read_text()
    assert source.startswith("digraph") and "s_1" in source and "a_0" in source


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz's dot is not installed")
def test_render_png(tmp_path, cli):
    path = tmp_path / "figure31.png"
    code, out, err = cli("render", "--output", str(path))
    assert code == 0, err
    assert path.read_bytes()[:8] == PNG_MAGIC and out.strip() == str(path)


# ----------------------------------------------------------------------------- errors
def test_bad_file_is_one_line_without_traceback(tmp_path, cli):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"this is not a zip archive")
    code, out, err = cli("fit", str(bad))
    assert code == 1 and out == ""
    assert err.startswith("pgm: error: ") and err.count("\n") == 1
    assert "Traceback" not in err

    code, _, err = cli("fit", str(tmp_path / "missing.csv"))
    assert code == 1 and err.count("\n") == 1 and "missing.csv" in err


def test_verbose_shows_the_traceback(tmp_path, cli):
    code, _, err = cli("--verbose", "fit", str(tmp_path / "missing.npz"))
    assert code == 1 and "Traceback" in err and "ModelError" in err


def test_fit_needs_a_model_description(tmp_path, cli):
    data = tmp_path / "plain.npz"
    Demonstrations([np.array([0, 1, 2]), np.array([3, 3])]).save(data)
    code, _, err = cli("fit", str(data))
    assert code == 1 and err.count("\n") == 1
    assert "model description" in err and "pgm simulate" in err


@pytest.mark.parametrize("argv", [
    ["demo", "--bogus"],
    ["demo", "--size", "zero"],
    ["simulate", "--walls", "1;2", "--height", "3", "--width", "3"],
    ["simulate", "--output", "x.npz"],  # gridworld without --height / --width
    ["fit"],
    [],
])
def test_usage_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "usage:" in capsys.readouterr().err


def test_model_errors_exit_1(tmp_path, cli):
    code, _, err = cli("simulate", "--height", "3", "--width", "3", "--policy",
                       "goal:5,5", "--output", str(tmp_path / "d.npz"))
    assert code == 1 and "outside" in err and err.count("\n") == 1
    code, _, err = cli("render", "--output", str(tmp_path / "figure.txt"))
    assert code == 1 and ".dot" in err


def test_keyboard_interrupt_exits_130(monkeypatch, cli, tmp_path):
    import models

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(models.PolicyRecognition, "simulate", interrupted)
    code, _, err = cli("render", "--output", str(tmp_path / "f.dot"))
    assert code == 130 and err.strip() == "pgm: interrupted"


def test_python_dash_m_cli_help():
    done = subprocess.run([sys.executable, "-m", "cli", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    for command in ("demo", "simulate", "fit", "render"):
        assert command in done.stdout


# ----------------------------------------------------------------------------- helpers
def test_goal_policy_reaches_the_goal_around_walls():
    env = GridWorld(4, 5, walls=[(0, 2), (1, 2), (2, 2)])
    goal = (0, 4)
    policy = experts.goal_policy(env, goal)
    moves = experts.deterministic_moves(env)
    target = env.state_of(*goal)
    for start in range(env.n_states):
        s = start
        for _ in range(env.n_states):
            if s == target:
                break
            s = moves[s][int(policy[s])]
        assert s == target, f"state {start} does not reach the goal"
    assert moves[target][int(policy[target])] == target  # stays at the goal (bumps)
    assert int(experts.goal_policy(GridWorld(2, 2, stay=True), (1, 1))[3]) == 4  # "stay"


def test_goal_policy_errors():
    with pytest.raises(ModelError, match="cannot reach"):
        experts.goal_policy(GridWorld(3, 3, walls=[(0, 1), (1, 0)]), (2, 2))
    with pytest.raises(ModelError, match="wall"):
        experts.goal_policy(GridWorld(3, 3, walls=[(1, 1)]), (1, 1))


def test_plot_single_panel(tmp_path):
    env = GridWorld(3, 4, walls=[(1, 1)], stay=True)
    policy = torch.arange(env.n_states) % env.n_actions
    path = plot_policies(env, None, policy, None, tmp_path / "p.png")
    assert path.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ModelError):
        plot_policies(env, policy, policy[:-1], None, tmp_path / "q.png")

"""Fixtures of the command-line tests: ``cli`` runs ``pgm`` in-process, ``data_file`` is a
small simulated demonstrations file with its model description."""

from __future__ import annotations

import pytest

from cli.main import main


@pytest.fixture
def cli(capsys):
    """``cli(*argv)`` runs ``main(argv)``: (exit status, stdout, stderr)."""
    def run(*argv) -> tuple[int, str, str]:
        code = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err
    return run


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    """Simulated demonstrations (3x4 grid, slip 0.2, 3 trajectories of 8 steps) whose restarts
    end at different optima."""
    path = tmp_path_factory.mktemp("cli") / "demos.npz"
    code = main(["simulate", "--height", "3", "--width", "4", "--slip", "0.2", "--obs",
                 "neighbor", "--p-correct", "0.5", "--policy", "random", "--trajectories", "3",
                 "--length", "8", "--seed", "4", "--output", str(path), "--quiet"])
    assert code == 0
    return path

"""The command line must not destroy data, let data choose code, or start work it cannot
finish: outputs are checked before the fit, data files never name a module, sizes are capped
when the command line is parsed, options that do not apply are refused, and whatever escapes
is one line."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time

import pytest

import inference
import models
from inference.results import load_fit
from models import Demonstrations

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture
def no_fit(monkeypatch):
    """Make any EM run fail the test: what is checked must be checked before the fit."""
    def em(*args, **kwargs):
        raise AssertionError("the fit started")

    monkeypatch.setattr(inference, "em", em)
    monkeypatch.setattr(inference, "cross_validate", em)


def one_line(err: str, *needles: str) -> None:
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def with_meta(source, target, **meta) -> None:
    demos = Demonstrations.load(source)
    Demonstrations(demos.observations, demos.states, demos.actions,
                   meta={**demos.meta, **meta}).save(target)


# ----------------------------------------------------------------------------- outputs
def test_the_output_cannot_be_the_input(tmp_path, cli, data_file, no_fit):
    """Regression: `pgm fit in.npz --output in.npz` replaced the data with JSON, status 0."""
    before = data_file.read_bytes()
    code, _, err = cli("fit", data_file, "--output", data_file)
    assert code == 1 and data_file.read_bytes() == before
    one_line(err, "must end in .json")
    alias = tmp_path / "fit.json"
    alias.symlink_to(data_file)
    code, _, err = cli("fit", data_file, "--output", alias)
    assert code == 1 and data_file.read_bytes() == before
    one_line(err, "same file as the input")


def test_a_device_is_never_replaced(cli, data_file, tmp_path, no_fit):
    """Regression: as root, `--output /dev/null` renamed a regular file over the device."""
    code, _, err = cli("fit", data_file, "--output", "/dev/null", "--quiet")
    assert code == 1 and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    (tmp_path / "null.json").symlink_to("/dev/null")
    code, _, err = cli("fit", data_file, "--output", tmp_path / "null.json")
    assert code == 1 and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    one_line(err, "character device")
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    code, _, err = cli("simulate", "--height", "2", "--width", "2", "--output", fifo)
    assert code == 1 and stat.S_ISFIFO(os.stat(fifo).st_mode)
    one_line(err, "FIFO")


def test_two_outputs_cannot_be_one_file(tmp_path, cli, data_file, no_fit):
    code, _, err = cli("fit", data_file, "--output", tmp_path / "p.png", "--plot",
                       tmp_path / "p.png")
    assert code == 1
    (tmp_path / "plot.png").symlink_to(tmp_path / "fit.json")
    code, _, err = cli("fit", data_file, "--output", tmp_path / "fit.json", "--plot",
                       tmp_path / "plot.png")
    assert code == 1
    one_line(err, "are the same file")


def test_the_directory_is_checked_before_the_fit(tmp_path, cli, data_file, no_fit):
    code, _, err = cli("fit", data_file, "--output", tmp_path / "missing" / "fit.json")
    assert code == 1
    one_line(err, "does not exist")
    code, _, err = cli("fit", data_file, "--plot", tmp_path / "missing" / "p.png")
    assert code == 1
    one_line(err, "does not exist")
    code, _, err = cli("fit", data_file, "--output", "/sys/pgm-fit.json")  # read-only, even
    assert code == 1                                                        # for root
    one_line(err, "/sys is not writable")


def test_a_replaced_fit_keeps_its_mode_and_stale_temporaries_go(tmp_path, cli, data_file):
    output = tmp_path / "fit.json"
    output.write_text("{}")
    output.chmod(0o600)
    stale = tmp_path / ".fit.json.4999999-abcd1234.tmp"  # left by a `kill -9` (pid > pid_max)
    stale.write_text("half")
    code, _, err = cli("fit", data_file, "--restarts", "1", "--output", output, "-q")
    assert code == 0, err
    assert stat.S_IMODE(output.stat().st_mode) == 0o600
    assert sorted(os.listdir(tmp_path)) == ["fit.json"]
    link = tmp_path / "link.json"
    link.symlink_to(output)
    code, out, err = cli("fit", data_file, "--restarts", "1", "--output", link)
    assert code == 0 and link.is_symlink() and "a symbolic link" in out
    assert load_fit(output).extra["source"] == str(data_file)


def test_sigterm_keeps_the_best_fit_so_far(tmp_path, data_file):
    """Regression: SIGTERM killed a fit without the message and checkpoint of Ctrl-C."""
    output = tmp_path / "fit.json"
    job = subprocess.Popen([sys.executable, "-m", "cli", "fit", str(data_file), "--restarts",
                            "1000", "--output", str(output), "--quiet"],
                           stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(2400):
            if output.exists() or job.poll() is not None:
                break
            time.sleep(0.05)
        job.send_signal(signal.SIGTERM)
        _, err = job.communicate(timeout=120)
    finally:
        if job.poll() is None:
            job.kill()
    assert job.returncode == 143, err
    one_line(err, "terminated (SIGTERM) after", "of 1000 restarts", str(output))
    record = load_fit(output)
    assert record.extra["partial"]["restarts_requested"] == 1000
    assert sorted(os.listdir(tmp_path)) == ["fit.json"]


# ----------------------------------------------------------------------------- data and code
def test_a_data_file_never_imports_a_module(tmp_path, cli, data_file, no_fit):
    """Regression: {"kind": "gymnasium", "id": "this:Taxi-v4"} imported the module `this`."""
    pytest.importorskip("gymnasium")
    had = "this" in sys.modules
    bad = tmp_path / "bad.npz"
    model = dict(Demonstrations.load(data_file).meta["model"])
    model["environment"] = {"kind": "gymnasium", "id": "this:Taxi-v4"}
    with_meta(data_file, bad, model=model)
    code, out, err = cli("fit", bad)
    assert code == 1 and ("this" in sys.modules) == had and "Zen" not in out
    one_line(err, "module part")


@pytest.mark.parametrize("kwarg, needle", [
    ("no_such_key=1", "TypeError"), ("map_name=9x9", "9x9"), ('desc=["SFF","FG"]', "same"),
    ("max_episode_steps=-5", "could not make"), ("map_name=42", "could not make"),
])
def test_bad_gymnasium_kwargs_are_one_line(tmp_path, cli, kwarg, needle):
    pytest.importorskip("gymnasium")
    code, _, err = cli("simulate", "--env", "frozenlake", "--obs", "exact", "--gym-kwarg",
                       kwarg, "--output", tmp_path / "d.npz")
    assert code == 1 and not (tmp_path / "d.npz").exists()
    one_line(err, needle)


def test_a_taxi_passenger_cannot_be_fickle(tmp_path, cli):
    pytest.importorskip("gymnasium")
    code, _, err = cli("simulate", "--env", "taxi", "--obs", "exact", "--gym-kwarg",
                       "fickle_passenger=true", "--output", tmp_path / "d.npz")
    assert code == 1
    one_line(err, "fickle_passenger=True is not supported")


# ----------------------------------------------------------------------------- the true policy
@pytest.mark.parametrize("policy, needle", [
    ([True] * 12, "meta['true_policy'][0] = true"), ([0] * 11 + [4], "[11] = 4"),
    ([0] * 11, "list of 12 integer actions"), ("up", "list of 12"),
])
def test_a_bad_true_policy_is_refused_before_the_fit(tmp_path, cli, data_file, no_fit, policy,
                                                     needle):
    """Regression: booleans were accepted as actions, and the checks came after the fit."""
    bad = tmp_path / "bad.npz"
    with_meta(data_file, bad, true_policy=policy)
    code, _, err = cli("fit", bad)
    assert code == 1
    one_line(err, needle)


def test_a_true_policy_that_cannot_explain_the_data_is_reported(tmp_path, cli):
    """Regression: a complete, saved fit then failed with a message that blamed the data."""
    data, output = tmp_path / "d.npz", tmp_path / "fit.json"
    assert cli("simulate", "--height", "2", "--width", "3", "--obs", "exact", "--policy",
               "goal:1,2", "--trajectories", "3", "--length", "6", "--output", data)[0] == 0
    with_meta(data, data, true_policy=[0] * 6)  # always "up": the data move right and down
    code, out, err = cli("fit", data, "--restarts", "1", "--output", output, "--quiet")
    assert code == 0, err
    one_line(err, "warning: meta['true_policy'] cannot explain these data")
    assert "-inf (cannot explain the data)" in out
    assert load_fit(output).extra["true_policy"] == [0] * 6


def test_true_actions_out_of_range_are_refused(tmp_path, cli, data_file, no_fit):
    demos = Demonstrations.load(data_file)
    actions = [a.clone() for a in demos.actions]
    actions[1][2] = 9
    Demonstrations(demos.observations, demos.states, actions, meta=demos.meta).save(
        tmp_path / "bad.npz")
    code, _, err = cli("fit", tmp_path / "bad.npz")
    assert code == 1
    one_line(err, "trajectory 1, step 2: true action 9")


# ----------------------------------------------------------------------------- sizes
@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--trajectories", "1000000000"], "--trajectories"),
    (["simulate", "--length", "1e20"], "--length"),
    (["simulate", "--length", "10000000"], "--length"),
    (["simulate", "--trajectories", "1000", "--length", "100000"], "steps, more than"),
    (["simulate", "--seed", str(2**64)], "--seed"),
    (["simulate", "--seed", "1.5"], "--seed"),
    (["simulate", "--seed", "abc"], "--seed"),
    (["simulate", "--height", "1_0"], "--height"),
    (["--threads", "1000000", "render"], "--threads"),
    (["--threads", "10000", "render"], "--threads"),
    (["render", "--length", "1000"], "--length"),
    (["demo", "--size", "1000"], "--size"),
    (["fit", "x.npz", "--restarts", "1000000000"], "--restarts"),
    (["fit", "x.npz", "--restarts", "1e9"], "--restarts"),
    (["fit", "x.npz", "--prior", "crp", "--alpha", "1e308"], "--alpha"),
    (["fit", "x.npz", "--prior", "potts", "--beta", "nan"], "--beta"),
])
def test_sizes_and_numbers_are_checked_when_parsing(cli, argv, needle):
    base = ["--height", "3", "--width", "3"] if argv[0] == "simulate" else []
    code, _, err = cli(*argv, *base)
    assert code == 2 and needle in err and "Traceback" not in err, err


def test_folds_and_regions_are_checked_against_the_data(cli, data_file, no_fit):
    code, _, err = cli("fit", data_file, "--prior", "potts", "--cv", "0,1", "--folds", "4")
    assert code == 1
    one_line(err, "--folds 4 is more than the 3 trajectories")
    code, _, err = cli("fit", data_file, "--prior", "regions", "--regions", "13")
    assert code == 1
    one_line(err, "--regions 13 is more than the 12 states")


def test_a_plot_too_large_is_refused_before_the_fit(tmp_path, cli, no_fit):
    data = tmp_path / "big.npz"
    assert cli("simulate", "--height", "51", "--width", "50", "--trajectories", "1", "--length",
               "2", "--output", data)[0] == 0
    code, _, err = cli("fit", data, "--plot", tmp_path / "p.png")
    assert code == 1
    one_line(err, "PLOT_MAX_CELLS")


# ----------------------------------------------------------------------------- options
@pytest.mark.parametrize("argv, needle", [
    (["--beta", "2"], "--beta does not apply to --prior uniform"),
    (["--cv", "0,1"], "--cv does not apply to --prior uniform"),
    (["--prior", "categorical", "--action-probs", ".25,.25,.25,.25", "--beta", "1"],
     "--beta does not apply to --prior categorical"),
    (["--prior", "goal", "--goal", "1,1", "--goals", "1,1;2,2"], "not both"),
    (["--prior", "goal", "--goal", "1,1", "--solver", "bp"], "--solver does not apply"),
    (["--prior", "potts", "--folds", "3"], "--folds applies only with --cv"),
    (["--prior", "potts", "--cv", "0,1", "--beta", "2"], "--cv chooses beta"),
    (["--prior", "potts", "--alpha", "2"], "--alpha does not apply"),
    (["--goal", "1,1"], "--goal does not apply"),
])
def test_options_that_do_not_apply_are_refused(cli, data_file, no_fit, argv, needle):
    """Regression: they were ignored (with ML, --cv even ran the cross-validation)."""
    code, _, err = cli("fit", data_file, *argv)
    assert code == 2 and needle in err, err


@pytest.mark.parametrize("argv, needle", [
    (["--obs", "exact", "--p-correct", "0.5"], "--p-correct applies only to --obs neighbor"),
    (["--obs", "neighbor", "--sigma", "1"], "--sigma applies only to --obs gaussian"),
])
def test_simulate_options_that_do_not_apply(tmp_path, cli, argv, needle):
    code, _, err = cli("simulate", "--height", "3", "--width", "3", *argv, "--output",
                       tmp_path / "d.npz")
    assert code == 2 and needle in err and not (tmp_path / "d.npz").exists()


def test_negative_values_need_no_equals_sign(cli, data_file, no_fit):
    """Regression: `--goal -1,-1` was an argparse error ('expected one argument')."""
    code, _, err = cli("fit", data_file, "--prior", "goal", "--goal", "-1,-1")
    assert code == 1
    one_line(err, "(-1, -1) is outside")
    code, _, err = cli("fit", data_file, "--prior", "potts", "--beta", "-1e-3", "--restarts",
                       "-2")
    assert code == 2 and "expected an integer in 1..1000, got -2" in err


@pytest.mark.parametrize("error, needle", [
    (RuntimeError("boom"), "pgm: internal error: RuntimeError: boom"),
    (MemoryError(), "pgm: error: not enough memory"),
    (KeyError("x"), "pgm: internal error: KeyError"),
])
def test_any_other_exception_is_one_line(tmp_path, cli, monkeypatch, error, needle):
    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(models.PolicyRecognition, "simulate", fail)
    code, _, err = cli("simulate", "--height", "2", "--width", "2", "--output",
                       tmp_path / "d.npz")
    assert code == 1
    one_line(err, needle)
    code, _, err = cli("simulate", "--height", "2", "--width", "2", "--output",
                       tmp_path / "d.npz", "--verbose")
    assert code == 1 and "Traceback" in err


def test_warnings_are_one_line(tmp_path, cli, data_file):
    missing = tmp_path / "missing.npz"
    demos = Demonstrations.load(data_file)
    Demonstrations([y * 0 - 1 for y in demos.observations], meta=demos.meta).save(missing)
    code, _, err = cli("fit", missing, "--restarts", "1", "--quiet")
    assert code == 0
    assert "pgm: warning:" in err and "every observation is missing" in err
    assert json.dumps(err).count("\\n") >= 1 and "UserWarning" not in err

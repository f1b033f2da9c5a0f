"""The new options keep the rules of the safety issue: an option that does not apply to the
method or prior is refused (status 2, naming the option, the value and what is accepted), sizes
are capped before any work, outputs never replace an input or a non-regular file, and an
interrupted or failed run leaves the previous output intact."""

from __future__ import annotations

import os
import stat

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import inference

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture
def no_work(monkeypatch):
    """Any EM, VB or sampling run fails the test: what is checked must be checked first."""
    def fail(*args, **kwargs):
        raise AssertionError("the work started")

    for name in ("em", "vb", "sample_posterior", "cross_validate"):
        monkeypatch.setattr(inference, name, fail)


def one_line(err: str, *needles: str) -> None:
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


@pytest.mark.parametrize("argv, needle", [
    (["--method", "vb"], "give --prior dirichlet[:ALPHA]"),
    (["--method", "vb", "--prior", "potts"], "not --prior potts"),
    (["--method", "vb", "--prior", "dirichlet", "--restarts", "3"],
     "--restarts does not apply to --method vb"),
    (["--method", "vb", "--prior", "dirichlet", "--seed", "3"], "--seed does not apply"),
    (["--method", "gibbs", "--engine", "enum"], "--engine does not apply to --method gibbs"),
    (["--method", "gibbs", "--learn-initial"], "--learn-initial does not apply"),
    (["--method", "gibbs", "--prior", "potts", "--cv", "0,1"], "--cv does not apply"),
    (["--samples", "10"], "--samples does not apply to --method em (only to gibbs)"),
    (["--chains", "2"], "--chains does not apply"),
    (["--prior", "dirichlet", "--restarts", "3"], "--restarts does not apply to --prior"),
    (["--prior", "dirichlet", "--beta", "1"], "--beta does not apply to --prior dirichlet"),
    (["--prior", "potts:1"], "takes no ':VALUE'"),
    (["--prior", "dirichlet:abc"], "ALPHA in [1e-06, 1e+06]"),
    (["--prior", "dirichlet:0"], "got '0'"),
    (["--prior", "dirichlet:inf"], "dirichlet:ALPHA"),
    (["--prior", "bogus"], "accepted: uniform, categorical"),
    (["--method", "gibbs", "--sampler", "blocked"], "--sampler blocked samples stochastic"),
    (["--method", "gibbs", "--prior", "dirichlet", "--sampler", "augmented"],
     "--sampler augmented samples deterministic"),
    (["--method", "mcmc"], "invalid choice: 'mcmc'"),
    (["--method", "gibbs", "--samples", "0"], "expected an integer in 1..1000000"),
])
def test_fit_options_that_do_not_apply_or_are_malformed(cli, data_file, no_work, argv, needle):
    code, _, err = cli("fit", data_file, *argv)
    assert code == 2 and needle in err and "Traceback" not in err, err


@pytest.mark.parametrize("argv, needle", [
    (["--prior", "potts", "--cv", "0,1"], "--cv does not apply to pgm sample"),
    (["--chains", "65"], "expected an integer in 1..64"),
    (["--sampler", "blocked"], "--sampler blocked"),
    (["--restarts", "2"], "unrecognized arguments: --restarts"),
])
def test_sample_options_that_do_not_apply_or_are_malformed(cli, data_file, no_work, argv,
                                                          needle):
    code, _, err = cli("sample", data_file, *argv)
    assert code == 2 and needle in err and "Traceback" not in err, err


def test_too_many_draws_are_refused_before_sampling(cli, data_file, no_work):
    code, _, err = cli("sample", data_file, "--samples", "1000000", "--chains", "64")
    assert code == 1
    one_line(err, "--samples 1000000 x --chains 64", "values to keep")


@pytest.mark.parametrize("command", [["sample"], ["fit", "--method", "gibbs"],
                                     ["fit", "--method", "vb", "--prior", "dirichlet"]])
def test_outputs_never_replace_the_input_or_a_device(tmp_path, cli, data_file, no_work,
                                                     command):
    before = data_file.read_bytes()
    code, _, err = cli(*command[:1], data_file, *command[1:], "--output", data_file)
    assert code == 1 and data_file.read_bytes() == before
    one_line(err)  # pgm sample also writes .npz: refused as the input itself
    assert "must end in .json" in err or "same file as the input" in err, err
    alias = tmp_path / "alias.json"
    alias.symlink_to(data_file)
    code, _, err = cli(*command[:1], data_file, *command[1:], "--output", alias)
    assert code == 1 and data_file.read_bytes() == before
    one_line(err, "same file as the input")
    code, _, err = cli(*command[:1], data_file, *command[1:], "--output", "/dev/null")
    assert code == 1 and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    code, _, err = cli(*command[:1], data_file, *command[1:], "--output", tmp_path / "p.png",
                       "--plot", tmp_path / "p.png")
    assert code == 1 and not (tmp_path / "p.png").exists()


def test_an_interrupted_sample_keeps_the_previous_output(tmp_path, cli, data_file,
                                                         monkeypatch):
    output = tmp_path / "s.json"
    output.write_text("previous")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(inference, "sample_posterior", interrupted)
    code, _, err = cli("sample", data_file, "--output", output)
    assert code == 130 and output.read_text() == "previous"
    one_line(err, "interrupted")
    assert sorted(os.listdir(tmp_path)) == ["s.json"]


def test_a_failed_write_keeps_the_previous_output_and_no_temporary(tmp_path, cli, data_file,
                                                                    monkeypatch):
    """The samples are written atomically: a failure while the temporary file is being
    written leaves the previous output as it was and removes the temporary."""
    import inference.results.files as files
    from pgm.errors import ModelError

    class Unwritable(str):
        def encode(self, *args, **kwargs):
            raise ModelError("disk full on purpose")

    monkeypatch.setattr(files, "_dumps", lambda record: Unwritable("{}"))
    output = tmp_path / "s.json"
    output.write_text("previous")
    code, _, err = cli("sample", data_file, "--samples", "20", "--chains", "1", "--quiet",
                       "--output", output)
    assert code == 1 and output.read_text() == "previous"
    assert sorted(os.listdir(tmp_path)) == ["s.json"]
    last = err.strip().splitlines()[-1]
    assert "disk full on purpose" in last and "Traceback" not in err, err


def test_help_describes_every_new_option(cli):
    code, out, _ = cli("fit", "--help")
    assert code == 0
    for needle in ("--method", "vb: variational Bayes", "--model", "mixture:K",
                   "dirichlet[:ALPHA]", "--samples", "--sampler"):
        assert needle in out
    code, out, _ = cli("sample", "--help")
    assert code == 0 and "--chains" in out and "--prior" in out
    code, out, _ = cli("report", "--help")
    assert code == 0 and "--states" in out and "--import" in out
    code, out, _ = cli("--help")
    assert code == 0 and "sample" in out and "report" in out


@settings(max_examples=50, deadline=None)
@given(st.floats(1e-6, 1e6))
def test_dirichlet_alpha_parses_back_exactly(alpha):
    from cli.priors import prior_choice

    assert prior_choice(f"dirichlet:{alpha!r}") == ("dirichlet", alpha)
    assert prior_choice("dirichlet") == ("dirichlet", None)

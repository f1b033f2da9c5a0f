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


@pytest.fixture
def pomegranate():
    """pomegranate imported, with torch's thread count restored afterwards (importing it starts
    numba's OpenMP pool, which resets torch's intra-op threads)."""
    n = torch.get_num_threads()
    yield pytest.importorskip("pomegranate")
    torch.set_num_threads(n)


def test_pomegranate_sparse_float64_patch(pomegranate):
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


def test_pomegranate_dense_needs_double(pomegranate):
    """Why bench casts DenseHMM with .double(): its dtype follows a float32 buffer, so its
    backward pass (and the marginals) ran in float32."""
    from pomegranate.distributions import Categorical
    from pomegranate.hmm import DenseHMM

    p = gridworld(5, 3, 40, seed=2)
    ours = pgm.forward_backward(*p.potentials()).state_marginals
    S = p.init.shape[0]
    diffs = []
    for cast in (False, True):
        m = DenseHMM([Categorical(np.full((1, 2), 0.5)) for _ in range(S)],
                     edges=p.dense_probs(), starts=p.init, ends=np.ones(S))
        m = m.double() if cast else m
        _, r, _, _, _ = m.forward_backward(emissions=p.log_obs)
        diffs.append(float((r.exp() - ours).abs().max()))
    assert diffs[0] > 1e-9 and diffs[1] < 1e-12


def test_a_missing_peer_is_skipped_with_a_note():
    from bench.harness import Config, Result
    from bench.peer_rows import Peer, run_peer

    p = gridworld(3, 1, 5)
    r = Result("W1", Config(repeat=1), p.label)
    case = r.case("log-likelihood", Timing(1.0, [1.0]), "auto", 0.0)
    peer = Peer("absent peer", lambda share: (lambda: 0.0), package="no_such_package_q7")
    assert run_peer(r, [case], peer, Share.of(p), Config(repeat=1)) is None
    assert case["peers"] == []
    assert r.data["skipped"] == [
        "absent peer: no_such_package_q7 not installed (pip install '.[bench-peers]')"]


def test_sections_parse_and_a_failed_section_is_reported_not_hidden():
    from bench.sections import parse_sections, section_markdown

    assert parse_sections("variants, samplers") == ["variants", "samplers"]
    assert parse_sections("none") == []
    with pytest.raises(ValueError, match="unknown section"):
        parse_sections("variants,nope")
    text = section_markdown({"name": "variants", "command": "python -m bench.variants",
                             "error": "exit 1\nTraceback: boom"})
    assert "Not measured" in text and "boom" in text
    ok = section_markdown({"name": "samplers", "command": "python -m bench.samplers",
                           "seconds": 3.0, "markdown": "| a |\n|---|\n| 1 |"})
    assert ok.startswith("## posterior samplers") and "(3 s)" in ok and ok.endswith("| 1 |")


def test_gpu_rows_run_on_a_given_device_and_say_not_measured_without_one(monkeypatch):
    """G1's code runs on the CPU here (the scan and torch's loops against numba: marginals
    equal); with no CUDA device its rows are recorded as not measured, and the targets table
    says so."""
    from bench.harness import Config
    from bench.report import targets
    from bench.workloads_gpu import g1

    data = g1(Config(quick=True, repeat=1), device="cpu")
    assert [c["engine"] for c in data["cases"]] == [
        f"{b} backend on cpu" for _ in range(2) for b in ("torch", "scan")]
    for case in data["cases"]:
        assert case["peers"][0]["checks"]["max |marginal diff|"] < 1e-12
        assert case["peers"][0]["rel_diff"] < 1e-12
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    none = g1(Config(quick=True, repeat=1))
    assert none["cases"] == [] and none["metrics"] == {"measured": False}
    assert all("not measured: no CUDA device" in s for s in none["skipped"])
    row = [t for t in targets({"G1": none}) if t[0].startswith("GPU")]
    assert row == [["GPU: the torch and scan backends on CUDA (issue 16, item 4)",
                    "not measured: no CUDA device on this machine", "not measured"]]


@pytest.mark.slow
def test_first_call_row_times_a_cold_and_a_warm_demo():
    """C1 runs pgm demo in fresh processes; an empty numba cache compiles every kernel first."""
    from bench.harness import Config
    from bench.report import targets
    from bench.workloads_start import c1

    data = c1(Config(quick=True, repeat=1))
    warm, cold = data["metrics"]["warm_seconds"], data["metrics"]["cold_seconds"]
    assert cold > warm + 1.0  # compiling the kernels takes seconds
    row = [t for t in targets({"C1": data}) if t[0].startswith("No first-call")]
    assert row[0][2] == "met"


def test_bad_paths_are_refused_before_measuring_and_output_directories_are_made(
        tmp_path, monkeypatch, capsys):
    import bench.__main__ as cli

    def measure(*args):
        raise AssertionError("measured although a path was bad")

    monkeypatch.setattr(cli, "_measure", measure)
    quick = ["--only", "none", "--sections", "none"]
    cases = [(["--notes", str(tmp_path / "missing.md")], "missing.md is not a file"),
             (["--output", str(tmp_path)], "it exists and is a directory"),
             (["--save-json", str(tmp_path)], "--save-json: cannot write")]
    for extra, message in cases:
        with pytest.raises(SystemExit) as e:
            cli.main(quick + extra)
        assert e.value.code == 2 and message in capsys.readouterr().err
    notes = tmp_path / "notes.md"
    notes.write_text("## my notes\n")
    with pytest.raises(SystemExit):
        cli.main(quick + ["--notes", str(notes), "--output", str(notes)])
    assert "same file as the input" in capsys.readouterr().err
    assert notes.read_text() == "## my notes\n"
    monkeypatch.undo()
    raw, out = tmp_path / "new" / "dir" / "raw.json", tmp_path / "other" / "B.md"
    assert cli.main(quick + ["--save-json", str(raw), "--output", str(out), "--notes",
                             str(notes)]) == 0
    assert '"rounds": [{}]' in raw.read_text()
    assert out.read_text().rstrip().endswith("## my notes")

"""``pgm fit --method em|vb|gibbs``, ``--prior dirichlet:ALPHA``, ``pgm sample`` and ``pgm report``.

References: the API call each command stands for (same numbers), the MAP-EM fixed point
``pi[s] ∝ C[s] + alpha - 1``, and exact posterior marginals by enumerating all 4^4 tables of a
2x2 grid (the sampled marginals within 5 Monte Carlo standard errors, from the reported ESS).
"""

from __future__ import annotations

import itertools
import json

import pytest
import torch

import inference
from inference.results import load
from models import Demonstrations, model_from_description
from models.priors import Dirichlet, Potts

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """2x2 grid (S = A = 4, 256 deterministic tables), noisy sensor, 3 trajectories x 6."""
    from cli.main import main

    path = tmp_path_factory.mktemp("methods") / "tiny.npz"
    assert main(["simulate", "--height", "2", "--width", "2", "--slip", "0.1", "--obs",
                 "neighbor", "--p-correct", "0.7", "--policy", "goal:1,1", "--trajectories",
                 "3", "--length", "6", "--seed", "2", "--output", str(path), "--quiet"]) == 0
    return path


def model_and_demos(path):
    demos = Demonstrations.load(path)
    return model_from_description(demos.meta["model"]), demos


def exact_marginals(model, demos, prior) -> tuple[torch.Tensor, float]:
    """(S, A) P(pi_s = a | y) and the largest log p(y, pi), enumerating every table."""
    S, A = model.n_states, model.n_actions
    tables = torch.tensor(list(itertools.product(range(A), repeat=S)))
    log_joint = model.score(demos, tables).sum(-1) + prior.log_prob_many(tables, A)
    weights = torch.softmax(log_joint, 0)
    marginals = torch.zeros(S, A, dtype=torch.float64)
    for s in range(S):
        marginals[s].index_add_(0, tables[:, s], weights)
    return marginals, float(log_joint.max())


# ----------------------------------------------------------------------------- em, dirichlet
def test_fit_dirichlet_is_stochastic_map_em(tiny, tmp_path, cli):
    out = tmp_path / "dir.json"
    code, stdout, err = cli("fit", tiny, "--prior", "dirichlet:2", "--output", out)
    assert code == 0, err
    assert "MAP-EM" in stdout and "fitted action probabilities" in stdout
    loaded = load(out)
    assert loaded.kind == "em" and loaded.prior == {"kind": "dirichlet", "alpha": 2.0}
    policy = loaded.policy
    model, demos = model_and_demos(tiny)
    assert policy.shape == (model.n_states, model.n_actions) and policy.is_floating_point()
    api = inference.em(model, demos, Dirichlet(2.0))
    assert torch.equal(policy, api.policy)
    # the MAP fixed point: pi[s] ∝ C[s] + (alpha - 1), C the expected action counts at pi
    counts = inference.expected_counts(model, demos, policy).action_counts + 1.0
    assert torch.allclose(policy, counts / counts.sum(-1, keepdim=True), atol=1e-4)


def test_fit_vb_matches_inference_vb_and_reads_back(tiny, tmp_path, cli):
    out = tmp_path / "vb.json"
    code, stdout, err = cli("fit", tiny, "--method", "vb", "--prior", "dirichlet:1.5",
                            "--output", out)
    assert code == 0, err
    assert "ELBO" in stdout
    model, demos = model_and_demos(tiny)
    api = inference.vb(model, demos, Dirichlet(1.5))
    loaded = load(out)
    assert loaded.kind == "vb" and torch.equal(loaded.concentration, api.concentration)
    assert loaded.elbo == api.elbo and loaded.extra["accuracy"]["all"] >= 0
    code, report, err = cli("report", out)
    assert code == 0 and "result kind" in report and "vb" in report and "ELBO" in report, err


# ----------------------------------------------------------------------------- sampling
def test_sample_potts_marginals_match_enumeration(tiny, tmp_path, cli):
    """The brief's command on a tiny file: R-hat and ESS printed, marginals = exact."""
    out = tmp_path / "s.json"
    code, stdout, err = cli("sample", tiny, "--prior", "potts", "--beta", "1", "--samples",
                            "2000", "--chains", "2", "--seed", "0", "--output", out)
    assert code == 0, err
    for needle in ("max R-hat", "min ESS", "action marginals", "log posterior, mode"):
        assert needle in stdout
    loaded = load(out)
    assert loaded.kind == "samples" and loaded.policies.shape == (2, 2000, 4)
    model, demos = model_and_demos(tiny)
    prior = Potts(model.env.neighbors, 1.0)
    exact, best = exact_marginals(model, demos, prior)
    tolerance = 5 * loaded.result.marginal_stderr() + 1e-3
    assert ((loaded.action_marginals - exact).abs() <= tolerance).all(), \
        (loaded.action_marginals, exact)
    mode = torch.tensor(loaded.extra["posterior_mode"])
    mode_lp = float(model.score(demos, mode[None]).sum() + prior.log_prob_many(mode[None], 4))
    assert mode_lp == pytest.approx(best, abs=1e-9)  # 4000 draws over 256 tables find the MAP


def test_fit_gibbs_equals_pgm_sample_and_reproduces_per_seed(tiny, tmp_path, cli):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    flags = ["--samples", "200", "--chains", "2", "--seed", "3", "--quiet"]
    assert cli("fit", tiny, "--method", "gibbs", *flags, "--output", a)[0] == 0
    assert cli("sample", tiny, *flags, "--output", b)[0] == 0
    assert torch.equal(load(a).policies, load(b).policies)
    code, report, err = cli("report", a, "--states", "2")
    assert code == 0 and "samples" in report and "R-hat" in report, err


def test_sample_npz_holds_the_same_draws_as_the_json(tiny, tmp_path, cli):
    import numpy as np

    flags = ["--samples", "150", "--chains", "2", "--seed", "4", "--quiet"]
    a, b = tmp_path / "a.json", tmp_path / "b.npz"
    assert cli("sample", tiny, *flags, "--output", a)[0] == 0
    assert cli("sample", tiny, *flags, "--output", b)[0] == 0
    ref = load(a)
    with np.load(b) as f:
        assert np.array_equal(f["policies"], ref.policies.numpy())
        assert np.array_equal(f["log_likelihood"], ref.log_likelihood.numpy())
        assert np.allclose(f["action_marginals"], ref.action_marginals.numpy(), rtol=0,
                           atol=1e-15)
        meta = json.loads(str(f["meta"]))
    assert meta["kind"] == "samples" and meta["seed"] == 4 and meta["prior"]["kind"]
    assert meta["extra"]["posterior_mode"] == ref.extra["posterior_mode"]
    code, _, err = cli("sample", tiny, *flags, "--output", tmp_path / "c.txt")
    assert code == 1 and ".npz" in err, err  # refused before sampling, naming the suffixes


def test_sample_dirichlet_draws_stochastic_tables(tiny, tmp_path, cli):
    out = tmp_path / "d.json"
    code, _, err = cli("sample", tiny, "--prior", "dirichlet", "--samples", "100", "--chains",
                       "2", "--quiet", "--output", out)
    assert code == 0, err
    loaded = load(out)
    assert loaded.policies.shape == (2, 100, 4, 4) and loaded.method == "blocked"
    assert torch.allclose(loaded.policies.sum(-1), torch.ones(2, 100, 4, dtype=torch.float64))
    assert torch.allclose(loaded.action_marginals.sum(-1), torch.ones(4, dtype=torch.float64))


def test_gibbs_plot_draws_the_marginals(tiny, tmp_path, cli):
    plot = tmp_path / "m.png"
    code, _, err = cli("fit", tiny, "--method", "gibbs", "--samples", "50", "--chains", "1",
                       "--quiet", "--plot", plot)
    assert code == 0, err
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_reads_an_em_fit(tiny, tmp_path, cli):
    out = tmp_path / "em.json"
    assert cli("fit", tiny, "--restarts", "1", "--quiet", "--output", out)[0] == 0
    code, report, err = cli("report", out)
    assert code == 0 and "deterministic, 4" in report and "accuracy, all states" in report, err
    assert "action probabilities" not in report  # a deterministic fit has none


def test_report_errors_are_one_line(tiny, tmp_path, cli):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "policy-recognition result", "kind": "em"}))
    for path in (bad, tiny, tmp_path / "missing.json"):
        code, _, err = cli("report", path)
        assert code == 1 and err.count("\n") == 1 and "Traceback" not in err, err

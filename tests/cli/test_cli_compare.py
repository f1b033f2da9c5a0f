"""``pgm compare``: the table from a candidates TOML file, and errors naming the candidate and
the key."""

import json

import pytest

import inference
from cli.compare import read_candidates
from models import Demonstrations, model_from_description

pytestmark = pytest.mark.usefixtures("torch_single_thread")

CANDIDATES = """
[candidates.uniform]
prior = "uniform"

[candidates."goal 1,2"]
prior = "goal"
goal = [1, 2]
beta = 3.0

[candidates."goal 0,0"]
prior = "goal"
goal = "0,0"
beta = 3.0

[candidates.noisy]
obs = "neighbor"
p_correct = 0.5

[candidates.smooth]
prior = "potts"
beta = 1.0
method = "exact"
"""


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    from cli.main import main

    path = tmp_path_factory.mktemp("cmp") / "d.npz"
    assert main(["simulate", "--height", "2", "--width", "3", "--slip", "0.1", "--obs",
                 "neighbor", "--p-correct", "0.9", "--policy", "goal:1,2", "--trajectories",
                 "6", "--length", "6", "--seed", "1", "--output", str(path), "--quiet"]) == 0
    return path


def _toml(tmp_path, text, name="c.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_compare_prints_the_table_ranked_by_evidence(cli, tiny_file, tmp_path):
    toml = _toml(tmp_path, CANDIDATES)
    out_json = tmp_path / "cmp.json"
    code, out, err = cli("compare", tiny_file, "--candidates", toml, "--method", "exact",
                         "--output", out_json, "--quiet")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].split()[:2] == ["candidate", "method"]
    assert lines[2].startswith("goal 1,2")  # the generating goal heads the table
    assert "best: goal 1,2" in out
    # the printed numbers are inference.compare's on the same candidates
    demos = Demonstrations.load(tiny_file)
    base = model_from_description(demos.meta["model"])
    cands, methods = read_candidates(toml, base)
    assert methods["smooth"] == "exact" and methods["uniform"] is None
    ref = inference.compare(cands, demos, method="exact")
    saved = inference.load(out_json).result
    assert saved.log_evidence == pytest.approx(ref.log_evidence, abs=1e-9)
    assert f"{ref.log_evidence['noisy']:.2f}" in out
    assert json.loads(out_json.read_text())["kind"] == "comparison"


def test_candidate_models_follow_the_keys(tiny_file, tmp_path):
    base = model_from_description(Demonstrations.load(tiny_file).meta["model"])
    cands, _ = read_candidates(_toml(tmp_path, """
[candidates.slippery]
slip = 0.3
[candidates.mix]
model = "mixture"
policies = 2
[candidates.stoch]
prior = "dirichlet"
alpha = 2.0
"""), base)
    assert cands["slippery"][0].env.describe()["slip"] == 0.3
    assert cands["slippery"][0].observation.describe()["p_correct"] == 0.9
    assert cands["mix"][0].n_policies == 2
    assert cands["stoch"][1].describe()["kind"] == "dirichlet"


@pytest.mark.parametrize("text, message", [
    ('[candidates.a]\nprior = "pots"', "key 'prior' of candidate 'a': is 'pots'; choose one"),
    ('[candidates.a]\nbta = 1.0', "key 'bta' of candidate 'a': is not a candidate key"),
    ('[candidates.a]\nprior = "potts"\nbeta = "high"', "key 'beta' of candidate 'a': is "
     "'high', not a number"),
    ('[candidates.a]\nprior = "goal"', "candidate 'a': prior 'goal': .*needs goal"),
    ('[candidates.a]\nprior = "uniform"\nbeta = 2.0', "candidate 'a': prior 'uniform': beta "
     "does not apply"),
    ('[candidates.a]\np_correct = 1.5', "key 'p_correct' of candidate 'a': expected a "
     "probability"),
    ('[candidates.a]\nobs = "exact"\np_correct = 0.7', "key 'p_correct' of candidate 'a': "
     "applies with obs = 'neighbor' only"),
    ('[candidates.a]\nprior = "dirichlet"\nbeta = 1.0', "key 'beta' of candidate 'a': does "
     "not apply to prior 'dirichlet'"),
    ('[candidates.a]\npolicies = 2', "key 'policies' of candidate 'a': applies with model"),
    ('[other]\nx = 1', "no \\[candidates.NAME\\] tables"),
    ('[candidates.a\nprior = 1', "is not a TOML file"),
])
def test_errors_name_the_candidate_and_the_key(cli, tiny_file, tmp_path, text, message):
    code, out, err = cli("compare", tiny_file, "--candidates", _toml(tmp_path, text))
    assert code == 1
    assert err.startswith("pgm: error: ")
    import re

    assert re.search(message, err), err


def test_missing_candidates_file_and_option(cli, tiny_file, tmp_path):
    code, _, err = cli("compare", tiny_file, "--candidates", tmp_path / "none.toml")
    assert code == 1 and "none.toml" in err
    code, _, err = cli("compare", tiny_file)
    assert code == 2 and "--candidates" in err


def test_folds_and_plot(cli, tiny_file, tmp_path):
    toml = _toml(tmp_path, '[candidates.u]\n[candidates.g]\nprior = "goal"\ngoal = "1,2"\n')
    plot = tmp_path / "cmp.png"
    code, out, err = cli("compare", tiny_file, "--candidates", toml, "--folds", "2", "--plot",
                         plot, "--quiet")
    assert code == 0, err
    assert "held-out (2 folds)" in out and plot.stat().st_size > 0
    code, _, err = cli("compare", tiny_file, "--candidates", toml, "--folds", "7")
    assert code == 1 and "--folds 7 is more than the 6 trajectories" in err

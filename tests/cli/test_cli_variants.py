"""``pgm fit --model SPEC`` and files whose model description names a variant: each fit is the
same as the API's ``inference.em`` on ``models.variants.from_spec``'s model, and the accuracy
against a (K, S) true policy is taken under the best permutation of the policies' labels."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import inference
from cli.common import match_labels
from inference.results import load
from models import Demonstrations, GridWorld, NeighborNoise, model_from_description
from models.planning import shortest_path_policy
from models.variants import MixturePolicy, from_spec

pytestmark = pytest.mark.usefixtures("torch_single_thread")


@pytest.fixture(scope="module")
def mixture_file(tmp_path_factory):
    """Two experts (to opposite corners of a 3x3 grid), 8 trajectories x 10 steps, the
    description naming the mixture and meta['true_policy'] its (2, S) policies."""
    env = GridWorld(3, 3, slip=0.1)
    model = MixturePolicy(env, NeighborNoise(env, 0.9), 2)
    true = torch.stack([shortest_path_policy(env, (2, 2)), shortest_path_policy(env, (0, 0))])
    demos = model.simulate(true, 8, 10, seed=1)
    path = tmp_path_factory.mktemp("variants") / "mixture.npz"
    Demonstrations(demos.observations, demos.states, demos.actions,
                   meta={**demos.meta, "true_policy": true.tolist()}).save(path)
    return path


def test_a_file_naming_a_mixture_is_fitted_as_one(mixture_file, tmp_path, cli):
    out = tmp_path / "fit.json"
    code, stdout, err = cli("fit", mixture_file, "--restarts", "2", "--output", out)
    assert code == 0, err
    assert "mixture weights" in stdout and "accuracy, all states" in stdout
    loaded = load(out)
    assert loaded.model_description["kind"] == "mixture" and loaded.policy.shape == (2, 9)
    demos = Demonstrations.load(mixture_file)
    api = inference.em(model_from_description(demos.meta["model"]), demos, n_restarts=2,
                       seed=0)
    assert torch.equal(loaded.policy, api.policy)
    assert loaded.log_likelihood == pytest.approx(api.log_likelihood, rel=1e-12)
    fitted, true = match_labels(api.policy, torch.tensor(loaded.extra["true_policy"]))
    assert loaded.extra["accuracy"]["all"] == pytest.approx(float((fitted == true).double()
                                                                  .mean()))


@pytest.mark.parametrize("spec, kind", [("mixture:2", "mixture"), ("switching:2", "switching"),
                                        ("policy_recognition", "policy_recognition")])
def test_model_spec_fits_the_variant_the_api_builds(data_file, tmp_path, cli, spec, kind):
    out = tmp_path / "fit.json"
    code, _, err = cli("fit", data_file, "--model", spec, "--restarts", "1", "--max-iter", "20",
                       "--quiet", "--output", out)
    assert code == 0, err
    loaded = load(out)
    assert loaded.model_description["kind"] == kind
    demos = Demonstrations.load(data_file)
    base = model_from_description(demos.meta["model"])
    model = from_spec(spec, base.env, base.observation, base.initial)
    api = inference.em(model, demos, n_restarts=1, max_iter=20, seed=0)
    assert torch.equal(loaded.policy, api.policy)
    if kind != "policy_recognition":  # a (K, S) fit and one (S,) true policy: no accuracy
        assert "accuracy" not in loaded.extra and "is one policy" in err


@pytest.mark.parametrize("spec, needle", [
    ("bogus", "accepted: policy_recognition"), ("mixture:1", "integer >= 2"),
    ("mixture:x", "integer >= 2"), ("switching", "integer >= 2"),
])
def test_unknown_or_malformed_spec_is_one_line_naming_the_accepted_forms(data_file, cli, spec,
                                                                         needle):
    code, _, err = cli("fit", data_file, "--model", spec)
    assert code == 1 and err.count("\n") == 1 and "--model" in err and needle in err, err


def test_match_labels_takes_the_best_permutation():
    true = torch.tensor([[0, 1, 2], [3, 3, 3]])
    fitted, flat = match_labels(true.flip(0), true)
    assert torch.equal(fitted, true.reshape(-1)) and torch.equal(flat, true.reshape(-1))
    one = torch.tensor([1, 2, 0])
    fitted, flat = match_labels(one.flip(0), one)  # one policy: nothing to permute
    assert torch.equal(fitted, one.flip(0)) and torch.equal(flat, one)


def test_plot_of_a_model_of_several_policies_is_refused_before_the_fit(data_file, tmp_path,
                                                                        cli):
    code, _, err = cli("fit", data_file, "--model", "mixture:2", "--plot", tmp_path / "p.png")
    assert code == 1 and "--plot" in err and not (tmp_path / "p.png").exists()


def test_simulate_a_mixture_then_fit_it_from_the_file_alone(tmp_path, cli):
    data, out = tmp_path / "m.npz", tmp_path / "fit.json"
    code, _, err = cli("simulate", "--height", "3", "--width", "3", "--model", "mixture:2",
                       "--policy", "goal:2,2", "--policy", "goal:0,0", "--trajectories", "6",
                       "--length", "8", "--quiet", "--output", data)
    assert code == 0, err
    demos = Demonstrations.load(data)
    env = GridWorld(3, 3)
    assert demos.meta["model"]["kind"] == "mixture"
    assert demos.meta["true_policy"] == [shortest_path_policy(env, (2, 2)).tolist(),
                                         shortest_path_policy(env, (0, 0)).tolist()]
    code, _, err = cli("fit", data, "--restarts", "1", "--quiet", "--output", out)
    assert code == 0, err
    assert load(out).model_description["kind"] == "mixture" and "accuracy" in load(out).extra


def test_simulate_policy_counts_must_match_the_model(tmp_path, cli):
    base = ["simulate", "--height", "3", "--width", "3", "--output", tmp_path / "x.npz"]
    code, _, err = cli(*base, "--model", "switching:3", "--policy", "goal:2,2", "--policy",
                       "random")
    assert code == 1 and "give --policy 3 times" in err
    code, _, err = cli(*base, "--policy", "goal:2,2", "--policy", "random")
    assert code == 2 and "--policy given 2 times" in err
    assert not (tmp_path / "x.npz").exists()


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 4), st.integers(1, 5), st.integers(2, 4), st.randoms(use_true_random=False))
def test_matched_accuracy_ignores_the_fitted_labels(K, S, A, rng):
    """Relabelling the fitted policies never changes the matched accuracy, and a relabelled
    truth is matched back exactly."""
    true = torch.tensor([[rng.randrange(A) for _ in range(S)] for _ in range(K)])
    fitted = torch.tensor([[rng.randrange(A) for _ in range(S)] for _ in range(K)])
    order = list(range(K))
    rng.shuffle(order)

    def accuracy(f):
        a, b = match_labels(f, true)
        return float((a == b).double().mean())

    assert accuracy(fitted[order]) == accuracy(fitted)
    assert torch.equal(match_labels(true[order], true)[0], true.reshape(-1))

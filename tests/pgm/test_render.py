"""Tests of :mod:`pgm.render`: the drawn network is the program's factorisation, with parameter
nodes, a conceptual plate and a layout direction on request."""

from __future__ import annotations

import contextlib
import re
import shutil

import pyro
import pyro.distributions as dist
import pytest
import torch

import pgm
from pgm import ModelError

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ENUM = {"enumerate": "parallel"}


def hmm(y: torch.Tensor, trans: torch.Tensor, emit: torch.Tensor) -> None:
    """A hidden Markov chain with a plate over sequences, dropped for a single one (B = 1)."""
    B, T = y.shape
    plate = contextlib.nullcontext() if B == 1 else pyro.plate("sequences", B, dim=-1)
    yt = y[0] if B == 1 else y.T
    with plate:
        x = pyro.sample("x_0", dist.Categorical(torch.ones(len(trans)) / len(trans)), infer=ENUM)
        pyro.sample("y_0", dist.Categorical(emit[x]), obs=yt[0])
        for t in pyro.markov(range(1, T)):
            x = pyro.sample(f"x_{t}", dist.Categorical(trans[x]), infer=ENUM)
            pyro.sample(f"y_{t}", dist.Categorical(emit[x]), obs=yt[t])


@pytest.fixture
def args():
    trans = torch.tensor([[0.9, 0.1], [0.2, 0.8]])
    emit = torch.tensor([[0.7, 0.3], [0.1, 0.9]])
    return trans, emit


def edges(graph) -> set[tuple[str, str]]:
    return {(a.strip('"'), b.strip('"')) for a, b in re.findall(r"(\S+) -> (\S+)", graph.source)}


def cluster_members(graph, name: str) -> set[str]:
    body = graph.source.split(f"subgraph cluster_{name} {{")[1].split("}")[0]
    return set(re.findall(r"^\s*(\w+) \[label", body, flags=re.M))


def test_edges_are_the_factorisation(args):
    graph = pgm.render.network(hmm, torch.tensor([[0, 1, 1]]), *args)
    T = 3
    expected = {(f"x_{t}", f"y_{t}") for t in range(T)} | {(f"x_{t}", f"x_{t + 1}")
                                                            for t in range(T - 1)}
    assert edges(graph) == expected
    shaded = set(re.findall(r"(\w+) \[label=\w+ fillcolor=gray", graph.source))
    assert shaded == {f"y_{t}" for t in range(T)}


def test_left_to_right_by_default_and_on_request(args):
    y = torch.tensor([[0, 1]])
    assert "rankdir=LR" in pgm.render.network(hmm, y, *args).source
    assert "rankdir=TB" in pgm.render.network(hmm, y, *args, rankdir="TB").source
    with pytest.raises(ModelError, match="rankdir"):
        pgm.render.network(hmm, y, *args, rankdir="sideways")


def test_a_single_sequence_gets_its_conceptual_plate(args):
    y = torch.tensor([[0, 1, 0]])
    plain = pgm.render.network(hmm, y, *args)
    assert "cluster" not in plain.source  # the traced run declared no plate (B = 1)
    drawn = pgm.render.network(hmm, y, *args, plate="sequences")
    sites = {f"{v}_{t}" for v in "xy" for t in range(3)}
    assert cluster_members(drawn, "sequences") == sites
    assert edges(drawn) == edges(plain)  # the plate adds no dependence


def test_a_declared_plate_is_drawn_and_not_duplicated(args):
    y = torch.tensor([[0, 1, 0], [1, 1, 0]])
    graph = pgm.render.network(hmm, y, *args)
    assert cluster_members(graph, "sequences") == {f"{v}_{t}" for v in "xy" for t in range(3)}
    same = pgm.render.network(hmm, y, *args, plate="sequences")
    assert same.source == graph.source
    with pytest.raises(ModelError, match="already declares"):
        pgm.render.network(hmm, y, *args, plate="trajectories")


def test_parameter_nodes_point_at_their_sites_outside_the_plate(args):
    y = torch.tensor([[0, 1, 0]])
    graph = pgm.render.network(hmm, y, *args, parameters={"θ": "x_*", "φ": ["y_0", "y_2"]},
                               plate="sequences")
    got = edges(graph)
    assert {("θ", f"x_{t}") for t in range(3)} <= got
    assert {(a, b) for a, b in got if a == "φ"} == {("φ", "y_0"), ("φ", "y_2")}
    assert "θ" not in cluster_members(graph, "sequences")
    assert re.search(r'"θ" \[label="θ" fillcolor=white shape=plain', graph.source)


@pytest.mark.parametrize("parameters, message", [
    ({"θ": "z_*"}, "matches no sample site"),
    ({"θ": ["x_0", "x_9"]}, "'x_9' matches no sample site"),
    ({"x_0": "y_0"}, "must be a new"),
    ({"": "y_0"}, "must be a new"),
])
def test_bad_parameters_are_refused(args, parameters, message):
    with pytest.raises(ModelError, match=message):
        pgm.render.network(hmm, torch.tensor([[0, 1, 0]]), *args, parameters=parameters)


def test_render_writes_dot_with_the_options(tmp_path, args):
    path = pgm.render.render(hmm, tmp_path / "hmm.dot", torch.tensor([[0, 1]]), *args,
                             parameters={"θ": "x_*"}, plate="sequences")
    source = path.read_text()
    assert source.startswith("digraph") and "cluster_sequences" in source
    assert '"θ" -> x_1' in source and "rankdir=LR" in source
    with pytest.raises(ModelError, match=".dot"):
        pgm.render.render(hmm, tmp_path / "hmm.txt", torch.tensor([[0, 1]]), *args)


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz's dot is not installed")
def test_render_writes_a_png(tmp_path, args):
    path = pgm.render.render(hmm, tmp_path / "hmm.png", torch.tensor([[0, 1]]), *args,
                             plate="sequences")
    assert path.read_bytes()[:8] == PNG_MAGIC

"""The site's hook (``docs/hooks/pgm_site.py``) on small inputs: the navigation it expands, the
links it rewrites, the pages it adds, and the executed copies it accepts as fresh."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest
from sitetools import ROOT, require_module
from sitetools import notebooks as pgm_notebooks


@pytest.fixture(scope="module")
def hook():
    require_module("mkdocs", "docs")
    return importlib.import_module("pgm_site")


def notebook(path: Path, heading: str) -> Path:
    cells = [{"cell_type": "markdown", "metadata": {}, "source": [f"# {heading}\n", "text"]},
             {"cell_type": "code", "metadata": {}, "source": ["1"], "outputs": [],
              "execution_count": None}]
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4,
                                "nbformat_minor": 5}), encoding="utf-8")
    return path


def test_a_starred_entry_lists_the_pages_in_order_with_titles(hook, tmp_path):
    added = {"tutorials/index.md": tmp_path / "README.md",
             "tutorials/02_b.ipynb": notebook(tmp_path / "02_b.ipynb", "Tutorial 02 — Bees"),
             "tutorials/10_c.ipynb": notebook(tmp_path / "10_c.ipynb", "Cats"),
             "studies/x.md": tmp_path / "x.md", "studies/y.md": tmp_path / "y.md"}
    for name in ("README.md", "x.md", "y.md"):
        (tmp_path / name).write_text("# Same title\n", encoding="utf-8")
    nav = [{"Home": "index.md"}, {"Tutorials": ["tutorials/index.md", "tutorials/*.ipynb"]},
           {"Studies": ["studies/*.md"]}]
    expanded = hook.expand_nav(nav, added, {"index.md", "tutorials/index.md"})
    assert expanded == [
        {"Home": "index.md"},
        {"Tutorials": ["tutorials/index.md", {"02 · Bees": "tutorials/02_b.ipynb"},
                       {"10 · Cats": "tutorials/10_c.ipynb"}]},
        {"Studies": [{"Same title (x)": "studies/x.md"}, {"Same title (y)": "studies/y.md"}]}]


def test_links_point_into_the_site_or_name_the_file(hook):
    source = ROOT / "experiments" / "results" / "study.md"
    by_source = {(ROOT / "BENCHMARKS.md").resolve(): "benchmarks.md",
                 (ROOT / "experiments" / "results" / "other.md").resolve(): "studies/other.md"}
    text = ("See [the benchmarks](../../BENCHMARKS.md#w1), [other](other.md), "
            "[the runner](../README.md), [pgm/chain.py](../../pgm/chain.py), "
            "[a site](https://example.org/x.md) and [here](#setup).")
    out, images = hook.rewrite_links(text, source, "studies/study.md", by_source)
    assert out == ("See [the benchmarks](../benchmarks.md#w1), [other](other.md), "
                   "the runner (`experiments/README.md`), `pgm/chain.py`, "
                   "[a site](https://example.org/x.md) and [here](#setup).")
    assert images == {}


def test_an_image_beside_a_page_is_added_with_it(hook, tmp_path):
    (tmp_path / "plot.png").write_bytes(b"\x89PNG")
    out, images = hook.rewrite_links("![a plot](plot.png) ![gone](missing.png)",
                                     tmp_path / "study.md", "studies/study.md", {})
    assert out.startswith("![a plot](plot.png) ")
    assert images == {"studies/plot.png": (tmp_path / "plot.png").resolve()}


def test_every_tutorial_and_study_is_added(hook):
    added = hook.pages()
    for source in pgm_notebooks.sources():
        assert added[f"tutorials/{source.name}"] == source
    for study in (ROOT / "experiments" / "results").glob("*.md"):
        assert added[f"studies/{study.name}"] == study
    assert added["benchmarks.md"] == ROOT / "BENCHMARKS.md"


def test_reference_pages_name_the_packages_and_their_modules(hook):
    page = hook.reference_page("models")
    assert page.startswith("# models\n\n::: models\n")
    for module in ("priors", "protocol", "chains", "registry"):
        assert f"::: models.{module}\n" in page


def test_an_executed_copy_is_fresh_only_for_the_content_it_ran(tmp_path, monkeypatch):
    monkeypatch.setenv(pgm_notebooks.BUILD_VARIABLE, str(tmp_path / "build"))
    source = notebook(tmp_path / "01_a.ipynb", "A")
    assert not pgm_notebooks.is_fresh(source)  # no copy yet
    copy = pgm_notebooks.executed_copy(source)
    copy.parent.mkdir(parents=True)
    data = json.loads(source.read_text(encoding="utf-8"))
    data["metadata"][pgm_notebooks.KEY] = {"source_sha256": pgm_notebooks.digest(source)}
    copy.write_text(json.dumps(data), encoding="utf-8")
    assert copy == tmp_path / "build" / "tutorials" / "01_a.ipynb"
    assert pgm_notebooks.is_fresh(source)
    notebook(source, "A, edited")
    assert not pgm_notebooks.is_fresh(source)

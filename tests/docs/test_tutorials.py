"""The tutorials: each notebook runs top to bottom, once, in a fresh kernel.

One test per ``tutorials/*.ipynb`` (a new notebook is a new test). A failure names the
notebook and the cell and shows the cell's source and traceback; a notebook has
``$PGM_NOTEBOOK_TIMEOUT`` seconds in all (default 300). The executed copies are written to
``build/tutorials/``, from where the documentation site shows them. The notebooks assert their
own claims, so running them is their test.
"""

from __future__ import annotations

import json

import pytest
import sitetools
from sitetools import notebooks as pgm_notebooks

SOURCES = pgm_notebooks.sources()
IDS = [source.stem for source in SOURCES]


@pytest.mark.parametrize("source", SOURCES, ids=IDS)
def test_tutorial_runs(source, notebook_runs):
    outcome = notebook_runs(source)
    if outcome.error:
        pytest.fail(outcome.error, pytrace=False)
    executed = json.loads(outcome.copy.read_text(encoding="utf-8"))
    assert executed["metadata"][pgm_notebooks.KEY]["status"] == "ok"
    assert pgm_notebooks.is_fresh(source)
    code = [c for c in executed["cells"] if c["cell_type"] == "code" and "".join(c["source"])]
    unrun = [i for i, c in enumerate(code) if c["execution_count"] is None]
    assert not unrun, f"code cells {unrun} of {source.name} did not run"


@pytest.mark.parametrize("source", SOURCES, ids=IDS)
def test_tutorial_is_stored_without_outputs(source):
    """The repository keeps notebooks without outputs: the test run makes them."""
    cells = json.loads(source.read_text(encoding="utf-8"))["cells"]
    kept = [i for i, c in enumerate(cells)
            if c["cell_type"] == "code" and (c.get("outputs") or c.get("execution_count"))]
    assert not kept, (f"{source.name}: cells {kept} hold outputs or execution counts; clear "
                      f"them before committing (jupyter nbconvert --clear-output --inplace)")


def small_notebook(path, *codes: str):
    cells = [{"id": "c0", "cell_type": "markdown", "metadata": {}, "source": "# A test"}]
    cells += [{"id": f"c{i + 1}", "cell_type": "code", "metadata": {}, "source": code,
               "outputs": [], "execution_count": None} for i, code in enumerate(codes)]
    path.write_text(json.dumps({"cells": cells, "metadata": {"kernelspec": {
        "name": "python3", "display_name": "Python 3", "language": "python"}},
        "nbformat": 4, "nbformat_minor": 5}), encoding="utf-8")
    return path


def test_a_failure_names_the_cell_and_shows_its_traceback(tmp_path, monkeypatch):
    sitetools.require_module("nbclient", "docs")
    monkeypatch.setenv(pgm_notebooks.BUILD_VARIABLE, str(tmp_path / "build"))
    source = small_notebook(tmp_path / "01_bad.ipynb", "x = 1",
                            "def f():\n    raise ValueError('boom')\nf()", "y = 2")
    outcome = pgm_notebooks.run(source)
    assert outcome.error.startswith(f"{source}, cell 2 failed:")
    assert "raise ValueError('boom')" in outcome.error  # the cell's source
    assert "ValueError: boom" in outcome.error and "\x1b[" not in outcome.error
    executed = json.loads(outcome.copy.read_text(encoding="utf-8"))
    assert executed["metadata"][pgm_notebooks.KEY]["status"] == "error"
    assert executed["cells"][1]["execution_count"] == 1  # outputs up to the failure are kept
    assert executed["cells"][3]["execution_count"] is None


def test_a_notebook_stops_at_its_time_limit(tmp_path, monkeypatch):
    sitetools.require_module("nbclient", "docs")
    monkeypatch.setenv(pgm_notebooks.BUILD_VARIABLE, str(tmp_path / "build"))
    source = small_notebook(tmp_path / "01_slow.ipynb", "import time", "time.sleep(60)")
    outcome = pgm_notebooks.run(source, limit=3)
    assert outcome.seconds < 40
    assert outcome.error.startswith(f"{source}, cell 2: the notebook ran past its time limit "
                                    f"of 3 s")
    assert "time.sleep(60)" in outcome.error

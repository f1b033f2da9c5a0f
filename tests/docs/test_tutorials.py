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

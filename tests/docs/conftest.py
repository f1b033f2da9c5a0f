"""Fixtures of the documentation tests: each tutorial executed once, the site built once.

``notebook_runs(source)`` executes a tutorial the first time it is asked for (in a fresh
kernel, writing its executed copy to ``build/tutorials/``) and remembers the outcome, so the
per-notebook tests and the site build share one execution. ``built_site`` builds the site
strictly into a temporary folder from those executed copies (the build itself executes
nothing).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest
from sitetools import ROOT, require_module
from sitetools import notebooks as pgm_notebooks

#: Seconds the site build may take.
BUILD_TIMEOUT = 600


@pytest.fixture(scope="session")
def notebook_runs():
    """``run(source) -> pgm_notebooks.Outcome``: each notebook executed at most once."""
    done: dict[Path, pgm_notebooks.Outcome] = {}

    def run(source: Path) -> pgm_notebooks.Outcome:
        require_module("nbclient", "docs")
        if source not in done:
            start = time.monotonic()
            try:
                done[source] = pgm_notebooks.execute(source)
            except Exception:  # the kernel did not start, the file is not a notebook, ...
                done[source] = pgm_notebooks.Outcome(
                    source, pgm_notebooks.executed_copy(source), time.monotonic() - start,
                    f"{source.relative_to(ROOT)} could not be executed:\n"
                    f"{traceback.format_exc()}")
        return done[source]

    return run


@dataclass(frozen=True)
class Site:
    """A strict build of the site: its folder, the build's exit code and output, its time."""

    path: Path
    returncode: int
    output: str
    seconds: float


@pytest.fixture(scope="session")
def built_site(notebook_runs, tmp_path_factory) -> Site:
    """``mkdocs build --strict`` into a temporary folder, after every tutorial has run (the
    build fails if a notebook has no executed copy of its current content)."""
    require_module("mkdocs", "docs")
    for source in pgm_notebooks.sources():
        notebook_runs(source)  # failures are the tutorial tests' to report
    path = tmp_path_factory.mktemp("site")
    env = dict(os.environ, PGM_DOCS_REQUIRE_OUTPUTS="1", NO_MKDOCS_2_WARNING="1")
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(path)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=BUILD_TIMEOUT)
    return Site(path, done.returncode, done.stdout + done.stderr, time.monotonic() - start)


"""Fixtures of the documentation tests: each tutorial executed once, the site built once.

``notebook_runs(source)`` executes a tutorial the first time it is asked for (in a fresh
kernel, writing its executed copy to ``build/tutorials/``; the notebooks the session needs run
two at a time) and remembers the outcome, so the per-notebook tests and the site build share
one execution. ``built_site`` builds the site
strictly into a temporary folder from those executed copies (the build itself executes
nothing).
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
from sitetools import ROOT, require_module
from sitetools import notebooks as pgm_notebooks

#: Seconds the site build may take.
BUILD_TIMEOUT = 600
#: Notebooks executed at once (``$PGM_NOTEBOOK_WORKERS``; default: up to 2, one per core).
WORKERS = int(os.environ.get("PGM_NOTEBOOK_WORKERS") or min(2, os.cpu_count() or 1))


def _wanted(items) -> list[Path]:
    """The notebooks the selected tests need: every one if the site is built, else those of
    the selected tutorial tests."""
    if any("built_site" in item.fixturenames for item in items):
        return pgm_notebooks.sources()
    specs = [getattr(item, "callspec", None) for item in items
             if "notebook_runs" in item.fixturenames]
    return list(dict.fromkeys(spec.params["source"] for spec in specs
                              if spec is not None and "source" in spec.params))


@pytest.fixture(scope="session")
def notebook_runs(request):
    """``run(source) -> pgm_notebooks.Outcome``: each notebook executed at most once. The first
    call starts every notebook the selected tests need, :data:`WORKERS` at a time (each in
    its own kernel, numbered order), and waits for the one asked for."""
    futures: dict[Path, Future] = {}
    pool = ProcessPoolExecutor(WORKERS, mp_context=multiprocessing.get_context("spawn"))

    def run(source: Path) -> pgm_notebooks.Outcome:
        require_module("nbclient", "docs")
        for path in [*_wanted(request.session.items), source]:
            if path not in futures:
                futures[path] = pool.submit(pgm_notebooks.run, path)
        return futures[source].result()

    yield run
    pool.shutdown(cancel_futures=True)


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


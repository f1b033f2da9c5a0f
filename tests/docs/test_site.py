"""The documentation site: ``mkdocs build --strict`` from the executed tutorials, its pages, and
its index rendered by a real browser (Debian's headless Chromium).

The build (the ``built_site`` fixture) executes nothing: it shows the copies that the tutorial
tests executed (``build/tutorials/``), and fails if one is missing or stale.
"""

from __future__ import annotations

import importlib
import inspect
import json
import re
import subprocess

import numpy as np
import pytest
from matplotlib.image import imread
from sitetools import chromium, require
from sitetools import notebooks as pgm_notebooks

WIDTH, HEIGHT = 1280, 900
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--hide-scrollbars",
                  "--virtual-time-budget=5000")


@pytest.fixture(scope="module")
def site(built_site):
    if built_site.returncode != 0:
        pytest.fail(f"mkdocs build --strict failed ({built_site.returncode}):\n"
                    f"{built_site.output[-6000:]}", pytrace=False)
    return built_site.path


def page(site, name: str) -> str:
    path = site / name
    assert path.is_file(), f"the site has no {name}"
    return path.read_text(encoding="utf-8")


def test_strict_build_succeeds(site, built_site):
    assert (site / "index.html").is_file()
    assert "WARNING" not in built_site.output


def test_every_tutorial_is_shown_with_its_outputs(site):
    for source in pgm_notebooks.sources():
        html = page(site, f"tutorials/{source.stem}.html")
        executed = json.loads(pgm_notebooks.executed_copy(source).read_text(encoding="utf-8"))
        outputs = [o for c in executed["cells"] if c["cell_type"] == "code"
                   for o in c.get("outputs", [])]
        shown = html.count('class="jp-OutputArea-child')
        assert outputs, f"{source.name}: the executed copy has no outputs"
        assert shown == len(outputs), f"{source.name}: {shown} of {len(outputs)} outputs shown"
        assert (site / "tutorials" / source.name).is_file()  # the download link's notebook
        assert f'href="{source.name}" download' in html


def test_navigation_lists_the_tutorials_in_order(site):
    html = page(site, "index.html")
    linked = re.findall(r'href="tutorials/(\d[^"/]*)\.html"', html)
    expected = [source.stem for source in pgm_notebooks.sources()]
    assert list(dict.fromkeys(linked)) == expected


def test_added_pages_are_built(site):
    for name in ("benchmarks.html", "testing.html", "studies/index.html",
                 "tutorials/index.html", "reference/pgm.html", "how-to/index.html"):
        page(site, name)
    results = sorted((pgm_notebooks.ROOT / "experiments" / "results").glob("*.md"))
    for result in results:
        page(site, f"studies/{result.stem}.html")


@pytest.mark.parametrize("package", ["pgm", "models", "inference"])
def test_api_reference_documents_every_public_function_and_class(site, package):
    """Each function and class a package exports under its own name has an entry (an anchor
    ``package.name``) in the reference; aliases under other names are skipped."""
    module = importlib.import_module(package)
    html = page(site, f"reference/{package}.html")
    anchors = set(re.findall(r'id="([^"]+)"', html))
    named = [name for name in module.__all__
             if (inspect.isfunction(obj := getattr(module, name)) or inspect.isclass(obj))
             and obj.__name__ == name]
    assert named
    missing = [name for name in named if f"{package}.{name}" not in anchors]
    assert not missing, f"reference/{package}.html lacks {missing}"


def run_chromium(site, *args: str) -> subprocess.CompletedProcess:
    exe = chromium()
    require(exe is not None, "Chromium is not installed (Debian: apt-get install chromium)")
    profile = site.parent / f"{site.name}-chromium"
    return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args,
                           (site / "index.html").as_uri()], capture_output=True, text=True,
                          timeout=120)


def test_index_renders_in_chromium(site):
    shot = site.parent / f"{site.name}-index.png"
    done = run_chromium(site, f"--screenshot={shot}", f"--window-size={WIDTH},{HEIGHT}")
    assert shot.is_file(), f"Chromium wrote no screenshot ({done.returncode}): {done.stderr}"
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pixels = imread(shot)[..., :3]  # (H, W, 3) floats in [0, 1]
    assert pixels.shape == (HEIGHT, WIDTH, 3)
    colours, counts = np.unique((pixels * 255).round().astype(int).reshape(-1, 3), axis=0,
                                return_counts=True)
    assert len(colours) > 50, f"the screenshot has {len(colours)} colours: blank?"
    background = counts.max() / counts.sum()  # the commonest colour: the page's background
    assert background < 0.95, f"{background:.1%} of the screenshot is one colour: blank?"
    header = pixels[:40, WIDTH // 2]  # the theme's header bar is drawn (indigo, not white)
    assert (header.mean(-1) < 0.6).all(), "the page's header bar is missing"


def test_index_dom_has_the_site(site):
    done = run_chromium(site, "--dump-dom")
    assert done.returncode == 0, done.stderr
    dom = done.stdout
    assert "<title>" in dom and "policy-recognition" in dom
    for label in ("Getting started", "Tutorials", "How-to guides", "API reference"):
        assert label in dom, f"the rendered index has no {label!r}"

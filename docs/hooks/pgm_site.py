"""MkDocs hook: the pages that live outside ``docs/``, and the navigation that follows them.

* The tutorials (``tutorials/*.ipynb``, rendered by mkdocs-jupyter from their executed copies,
  see ``pgm_notebooks.py``), the benchmarks, the testing notes and the studies
  (``experiments/results/*.md``) are added to the site from where they live (:data:`PAGES`).
* A navigation entry with a ``*`` (``tutorials/*.ipynb``) expands to every added page it
  matches, in file-name order, so a new notebook or study appears without editing mkdocs.yml.
* The API reference pages (``reference/pgm.md`` ...) are generated: each package and its
  submodules (:data:`REFERENCE` and those its ``__all__`` names), rendered by mkdocstrings.
* Relative links in an added Markdown file are rewritten for its place in the site: to the
  page or image they point at, or, for a repository file that is not part of the site, to its
  path as code.
* MathJax is served from the site (the mathematics renders offline), and a notebook's page
  links its executed copy for download.

Set ``PGM_DOCS_REQUIRE_OUTPUTS=1`` to fail the build when a notebook has no executed copy made
from its current content (the test run does); otherwise such a notebook is shown without
outputs, and the build says so.
"""

from __future__ import annotations

import ast
import fnmatch
import json
import logging
import os
import posixpath
import re
from pathlib import Path

import pgm_notebooks
from mkdocs.exceptions import PluginError
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

log = logging.getLogger("mkdocs.hooks.pgm_site")
ROOT = pgm_notebooks.ROOT
#: (glob in the repository, site folder or file): the pages added from outside docs/.
PAGES = (
    ("tutorials/README.md", "tutorials/index.md"),
    ("tutorials/[0-9]*.ipynb", "tutorials/"),
    ("experiments/README.md", "studies/index.md"),
    ("experiments/results/*.md", "studies/"),
    ("BENCHMARKS.md", "benchmarks.md"),
    ("TESTING.md", "testing.md"),
)
#: package -> its submodules documented in the API reference, beside every module its
#: ``__all__`` names (those that exist).
REFERENCE = {
    "pgm": ("enum", "render", "mrf"),
    "models": ("priors", "protocol", "chains", "registry"),
    "inference": ("results",),
}
#: MathJax 2.7 (from the jupyter-server-mathjax package) is served from the site itself, so the
#: notebooks' and pages' mathematics renders offline; config/local/pgm.js configures it.
MATHJAX = "assets/mathjax"
MATHJAX_SKIP = ("localization/", "jax/output/SVG/", "LICENSE")
MATHJAX_CONFIG = r"""MathJax.Hub.Config({
  tex2jax: {inlineMath: [["$", "$"], ["\\(", "\\)"]], displayMath: [["$$", "$$"], ["\\[", "\\]"]],
            processEscapes: true, processEnvironments: true},
  "HTML-CSS": {availableFonts: [], webFont: "STIX-Web", imageFont: null},
  messageStyle: "none"
});
MathJax.Ajax.loadComplete("[MathJax]/config/local/pgm.js");
"""
IMAGES = (".png", ".svg", ".jpg", ".jpeg", ".gif")
REQUIRE_VARIABLE = "PGM_DOCS_REQUIRE_OUTPUTS"
_LINK = re.compile(r"(!?)\[([^\]\n]*)\]\(([^)\s]+)\)")
_TUTORIAL = re.compile(r"^Tutorial\s+\d+\s*[—–:-]\s*")


def pages() -> dict[str, Path]:
    """Site path -> repository file of every added page, in file-name order per pattern."""
    out = {}
    for pattern, target in PAGES:
        for path in sorted(ROOT.glob(pattern)):
            out[target + path.name if target.endswith("/") else target] = path
    return out


def heading(path: Path) -> str | None:
    """The first level-one heading of a Markdown file or notebook."""
    if path.suffix == ".ipynb":
        cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
        text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
    else:
        text = path.read_text(encoding="utf-8")
    found = re.search(r"^#\s+(.+?)\s*$", text, re.M)
    return found.group(1) if found else None


def titles(paths: list[Path]) -> list[str | None]:
    """Navigation titles: a notebook's number and heading (``01 · The story``), a page's
    heading (with its file name where two pages share one)."""
    out = []
    for path in paths:
        text = heading(path)
        if text and path.suffix == ".ipynb":
            text = f"{path.name.split('_', 1)[0]} · {_TUTORIAL.sub('', text)}"
        out.append(text)
    return [f"{t} ({p.stem})" if t and out.count(t) > 1 else t
            for t, p in zip(out, paths, strict=True)]


def public_names(package: str) -> list[str]:
    """The ``__all__`` of a package's ``__init__.py``, read without importing it."""
    tree = ast.parse((ROOT / package / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__"
                                                for t in node.targets):
            return [str(v) for v in ast.literal_eval(node.value)]
    return []


def reference_page(package: str) -> str:
    """The Markdown of a package's API reference page: the package, then its submodules."""
    modules = [m for m in dict.fromkeys((*REFERENCE[package], *public_names(package)))
               if (ROOT / package / f"{m}.py").is_file()
               or (ROOT / package / m / "__init__.py").is_file()]
    blocks = [f"::: {package}\n    options:\n      show_root_heading: false",
              *(f"::: {package}.{m}" for m in modules)]
    return f"# {package}\n\n" + "\n\n".join(blocks) + "\n"


# ---------------------------------------------------------------------------- navigation
def on_config(config):
    """Expand every navigation entry that holds a ``*``; load MathJax on every page."""
    if config.nav:
        added = pages()
        config.nav = expand_nav(config.nav, added, _listed(config.nav))
    config.extra_javascript.append(
        f"{MATHJAX}/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full,local/pgm")
    return config


def _listed(nav) -> set[str]:
    """The plain page paths the navigation names."""
    if isinstance(nav, str):
        return {nav}
    if isinstance(nav, list):
        return set().union(*(_listed(item) for item in nav)) if nav else set()
    if isinstance(nav, dict):
        return set().union(*(_listed(v) for v in nav.values()))
    return set()


def expand_nav(nav, added: dict[str, Path], listed: set[str]):
    """``nav`` with each entry holding a ``*`` replaced by the pages of ``added`` (site path
    -> file) it matches that ``listed`` (the paths named elsewhere) does not hold, titled."""
    if isinstance(nav, dict):
        return {k: expand_nav(v, added, listed) for k, v in nav.items()}
    if not isinstance(nav, list):
        return nav
    out = []
    for item in nav:
        if isinstance(item, str) and "*" in item:
            uris = [uri for uri in fnmatch.filter(added, item) if uri not in listed]
            for uri, name in zip(uris, titles([added[u] for u in uris]), strict=True):
                out.append({name: uri} if name else uri)
        else:
            out.append(expand_nav(item, added, listed))
    return out


# ---------------------------------------------------------------------------- files
@event_priority(100)  # before mkdocs-jupyter turns notebooks into pages
def on_files(files: Files, config) -> Files:
    """Add :func:`pages` (and the images their Markdown shows) to the site's files."""
    added = pages()
    by_source = {path.resolve(): uri for uri, path in added.items()}
    stale = []
    for uri, path in added.items():
        if path.suffix == ".ipynb":  # a real File: mkdocs-jupyter wraps no generated one
            base = ROOT
            if pgm_notebooks.is_fresh(path):
                base = pgm_notebooks.build_dir()  # build/tutorials/NAME.ipynb
            else:
                stale.append(path.name)
            files.append(File(uri, str(base), config.site_dir, config.use_directory_urls))
        else:
            text, images = rewrite_links(path.read_text(encoding="utf-8"), path, uri, by_source)
            files.append(File.generated(config, uri, content=text))
            for image_uri, image in images.items():
                if files.get_file_from_path(image_uri) is None:
                    files.append(File.generated(config, image_uri, abs_src_path=str(image)))
    _add_mathjax(files, config)
    for package in REFERENCE:
        files.append(File.generated(config, f"reference/{package}.md",
                                    content=reference_page(package)))
    if stale:
        message = (f"{len(stale)} notebook(s) have no executed copy made from their current "
                   f"content in {pgm_notebooks.executed_dir()} and are shown without outputs: "
                   f"{', '.join(stale)} (run `pytest tests/docs/test_tutorials.py` first)")
        if os.environ.get(REQUIRE_VARIABLE):
            raise PluginError(message)
        log.info(message)
    return files


def on_page_content(html: str, page, config, files) -> str:
    """A notebook's page starts with a link to download it (the executed copy, beside it)."""
    if page.file.src_uri.endswith(".ipynb"):
        name = posixpath.basename(page.file.src_uri)
        html = (f'<p class="pgm-download"><a href="{name}" download>Download this notebook'
                f"</a> (with its outputs; the repository keeps it without them, in "
                f"<code>tutorials/</code>).</p>\n{html}")
    return html


def _add_mathjax(files: Files, config) -> None:
    """MathJax's files under :data:`MATHJAX` (a warning, failing a strict build, without it)."""
    try:
        import jupyter_server_mathjax
    except ImportError:
        log.warning("jupyter-server-mathjax is not installed (pip install -e '.[docs]'): the "
                    "mathematics will not render")
        return
    static = Path(jupyter_server_mathjax.__file__).parent / "static"
    for path in sorted(static.rglob("*")):
        relative = path.relative_to(static).as_posix()
        if path.is_file() and not relative.startswith(MATHJAX_SKIP):
            files.append(File.generated(config, f"{MATHJAX}/{relative}",
                                        abs_src_path=str(path)))
    files.append(File.generated(config, f"{MATHJAX}/config/local/pgm.js",
                                content=MATHJAX_CONFIG))


def rewrite_links(text: str, path: Path, uri: str, by_source: dict[Path, str]):
    """``text`` (the Markdown of ``path``, shown at ``uri``) with its relative links pointing
    into the site, and the images it shows (site path -> repository file)."""
    images = {}
    here = posixpath.dirname(uri)

    def replace(match: re.Match) -> str:
        bang, label, target = match.groups()
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith(("#", "/")):
            return match.group(0)
        link, _, anchor = target.partition("#")
        file = (path.parent / link).resolve()
        if file in by_source:
            new = posixpath.relpath(by_source[file], here)
            return f"{bang}[{label}]({new}{'#' + anchor if anchor else ''})"
        image_uri = posixpath.normpath(posixpath.join(here, link))
        if file.is_file() and file.suffix.lower() in IMAGES and not image_uri.startswith(".."):
            images[image_uri] = file
            return f"{bang}[{label}]({link})"
        shown = file.relative_to(ROOT).as_posix() if file.is_relative_to(ROOT) else link
        return f"`{shown}`" if label.strip("`") == shown else f"{label} (`{shown}`)"

    return _LINK.sub(replace, text), images

"""Drawing declared Pyro models as Bayesian networks (``pyro.render_model``).

Building the graph needs only the ``graphviz`` Python package; writing PNG/SVG/PDF needs
Graphviz's ``dot`` binary (Debian: ``apt-get install graphviz``). A ``pyro.markov`` loop is
drawn unrolled, so render a short horizon.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pyro

from .errors import ModelError

__all__ = ["network", "render"]

FORMATS = ("png", "svg", "pdf", "dot")


def network(model_fn: Callable, *args, **kwargs):
    """The ``graphviz.Digraph`` of a Pyro model's sample sites (shaded = observed)."""
    return pyro.render_model(model_fn, model_args=args, model_kwargs=kwargs,
                             render_distributions=False)


def render(model_fn: Callable, path: str | Path, *args, **kwargs) -> Path:
    """Write the network of ``model_fn(*args, **kwargs)`` to ``path`` (.png, .svg, .pdf, .dot).

    Returns the written path. Raises ModelError for an unknown suffix, or when Graphviz's
    ``dot`` is missing for an image format.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        raise ModelError(f"cannot render to {path.name!r}: use one of "
                         f"{', '.join('.' + f for f in FORMATS)}")
    graph = network(model_fn, *args, **kwargs)
    if fmt == "dot":
        path.write_text(graph.source)
        return path
    if shutil.which("dot") is None:
        raise ModelError("Graphviz's 'dot' program is needed to write images (Debian/Ubuntu: "
                         "apt-get install graphviz; macOS: brew install graphviz); "
                         "render to a .dot file instead")
    graph.format = fmt
    written = graph.render(filename=path.with_suffix("").name, directory=str(path.parent),
                           cleanup=True)
    return Path(written)

"""Drawing declared Pyro models as Bayesian networks (after ``pyro.render_model``).

The graph comes from the model's trace (``pyro.infer.inspect.get_model_relations``): one node
per sample site (shaded = observed), an edge from each site to the sites whose distributions
it enters, and a box per plate. Two things a trace cannot show are added on request:

* **parameters** that the model takes as arguments (a policy, say), drawn as bare labels
  outside every plate with an edge to each site they enter;
* **a plate** that the model has conceptually but did not declare in this run (a program that
  drops its plate for a single trajectory, as Pyro cannot contract marginals over a plate of
  size one, pyro-ppl/pyro#3102).

Building the graph needs only the ``graphviz`` Python package; writing PNG/SVG/PDF needs
Graphviz's ``dot`` binary (Debian: ``apt-get install graphviz``). A ``pyro.markov`` loop is
drawn unrolled, so render a short horizon.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from pyro.infer.inspect import generate_graph_specification, get_model_relations, render_graph

from .errors import ModelError

__all__ = ["network", "render"]

FORMATS = ("png", "svg", "pdf", "dot")
RANKDIRS = ("LR", "TB", "RL", "BT")


def _matches(pattern: str, sites: Iterable[str]) -> list[str]:
    """The sites named ``pattern``, or starting with its stem if it ends in ``*``."""
    if pattern.endswith("*"):
        return [s for s in sites if s.startswith(pattern[:-1])]
    return [s for s in sites if s == pattern]


def _add_parameters(spec: dict, parameters: Mapping[str, Iterable[str] | str]) -> None:
    """Add each parameter as a bare node outside the plates, with edges to its child sites."""
    sites = list(spec["node_data"])
    for name, patterns in parameters.items():
        if not isinstance(name, str) or not name or name in spec["node_data"]:
            raise ModelError(f"parameter name {name!r} must be a new non-empty string (the "
                             f"model's sites: {', '.join(sites)})")
        patterns = [patterns] if isinstance(patterns, str) else list(patterns)
        children = []
        for pattern in patterns:
            found = _matches(str(pattern), sites)
            if not found:
                raise ModelError(f"parameter {name!r}: {pattern!r} matches no sample site of "
                                 f"the model (its sites: {', '.join(sites)})")
            children += [s for s in found if s not in children]
        spec["node_data"][name] = {"is_observed": False, "distribution": None}
        spec["plate_groups"][None].insert(0, name)
        spec["edge_list"] += [(name, child) for child in children]


def _add_plate(spec: dict, plate: str) -> None:
    """Put every sample site into ``plate`` when the trace declared no plate at all."""
    declared = [p for p in spec["plate_groups"] if p is not None]
    if plate in declared:
        return
    if declared:
        raise ModelError(f"the model already declares the plate(s) {declared}; plate={plate!r} "
                         f"is only for a model that declared none in this run")
    sample_sites = [s for s in spec["plate_groups"][None] if spec["node_data"][s]["distribution"]]
    spec["plate_groups"][None] = [s for s in spec["plate_groups"][None] if s not in sample_sites]
    spec["plate_groups"][plate] = sample_sites
    spec["plate_data"][plate] = {"parent": None}


def network(model_fn: Callable, *args, parameters: Mapping[str, Iterable[str] | str] | None = None,
            plate: str | None = None, rankdir: str = "LR", **kwargs):
    """The ``graphviz.Digraph`` of ``model_fn(*args, **kwargs)``'s sample sites.

    Args:
        model_fn, args, kwargs: the Pyro program and its arguments (traced once).
        parameters: ``{name: sites}``: a node per parameter (an argument of the model, not a
            site), with an edge to each of its ``sites`` (names, or prefixes ending in ``*``:
            ``{"π": "a_*"}`` points the policy at every action site). ModelError if a pattern
            matches no site.
        plate: label of a plate to draw around every sample site when the traced run declared
            none (a no-op when it declared this one; ModelError when it declared others).
        rankdir: graphviz layout direction, ``"LR"`` (time left to right) or ``"TB"``, ...

    Returns:
        A ``graphviz.Digraph`` (shaded nodes observed; plates as boxes, labelled by name).
    """
    if rankdir not in RANKDIRS:
        raise ModelError(f"rankdir must be one of {RANKDIRS}, got {rankdir!r}")
    relations = get_model_relations(model_fn, model_args=args, model_kwargs=kwargs)
    spec = generate_graph_specification(relations)
    if plate is not None:
        if not isinstance(plate, str) or not plate:
            raise ModelError(f"plate must be a non-empty label, got {plate!r}")
        _add_plate(spec, plate)
    if parameters:
        _add_parameters(spec, parameters)
    graph = render_graph(spec)
    graph.attr(rankdir=rankdir)
    return graph


def render(model_fn: Callable, path: str | Path, *args,
           parameters: Mapping[str, Iterable[str] | str] | None = None, plate: str | None = None,
           rankdir: str = "LR", **kwargs) -> Path:
    """Write the :func:`network` of ``model_fn(*args, **kwargs)`` to ``path`` (.png, .svg, .pdf,
    .dot); ``parameters``, ``plate`` and ``rankdir`` as for :func:`network`.

    Returns the written path. Raises ModelError for an unknown suffix, or when Graphviz's
    ``dot`` is missing for an image format.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        raise ModelError(f"cannot render to {path.name!r}: use one of "
                         f"{', '.join('.' + f for f in FORMATS)}")
    graph = network(model_fn, *args, parameters=parameters, plate=plate, rankdir=rankdir,
                    **kwargs)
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

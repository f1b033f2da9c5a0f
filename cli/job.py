"""What ``pgm fit`` and ``pgm sample`` prepare before any long work: the outputs checked, the
demonstrations loaded, the model rebuilt from the file's description (or built by ``--model
SPEC`` on the file's environment and sensor), the truth the file carries checked against it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from pgm.errors import ModelError

from .common import (
    PROG,
    check_outputs,
    import_modules,
    label,
    load_demos,
    true_log_likelihood,
    true_policy,
    with_import_hint,
)

__all__ = ["PLOT_SUFFIXES", "Job", "model_of", "prepare"]

PLOT_SUFFIXES = (".png", ".svg", ".pdf")


@dataclass
class Job:
    """A command's inputs, all checked: the model, the data, the truth and the plot's goal.

    Attributes:
        path: the demonstrations file; model: the model to fit (a ``models.PolicyModel``);
        demos: the demonstrations; true: ``meta['true_policy']`` as a tensor of the model's
        ``policy_shape``, or None; true_ll: its log-likelihood (-inf if it cannot explain the
        data); visited: (S,) bool states the true agent acted in, or None; goal: the
        ``meta['goal']`` cell for the plot, or None.
    """

    path: Path
    model: object
    demos: object
    true: torch.Tensor | None
    true_ll: float | None
    visited: torch.Tensor | None
    goal: tuple[int, int] | None


def _goal(meta: dict, path: Path) -> tuple[int, int] | None:
    """meta["goal"] as a (row, col) cell to mark on the plot, or None; ModelError if malformed."""
    goal = meta.get("goal")
    if goal is None:
        return None
    if not (isinstance(goal, list) and len(goal) == 2 and
            all(isinstance(v, int) and not isinstance(v, bool) for v in goal)):
        raise ModelError(f"{path}: meta['goal'] must be a [row, col] pair of integers, got "
                         f"{json.dumps(goal)[:60]}")
    return goal[0], goal[1]


def model_of(description, spec: str | None, path: Path):
    """The model of a file: rebuilt from its description (a variant if it names one), or, with
    ``spec`` (``--model``), :func:`models.variants.from_spec` on its environment, observation
    model and initial distribution."""
    from models import model_from_description
    from models.variants import from_spec

    if not description:
        raise ModelError(f"{path} carries no model description (meta['model']), so the model "
                         f"cannot be rebuilt; write the file with `{PROG} simulate`, or save "
                         f"Demonstrations with meta={{'model': model.describe()}}")
    try:
        model = model_from_description(description)
    except ModelError as exc:
        raise with_import_hint(exc) from exc
    if spec is None:
        return model
    try:
        return from_spec(spec, model.env, model.observation, getattr(model, "initial", None))
    except ModelError as exc:
        raise ModelError(f"--model: {exc}") from exc


def prepare(args, outputs: dict, plot_check=None) -> Job:
    """Import the ``--import`` modules, check ``outputs`` (option -> (path, suffixes)), load
    ``args.demos`` and its model
    (``args.model``: a spec or None), check the truth it carries; ``plot_check(model)`` (when
    given) raises ModelError if the plot cannot be drawn. ModelError before any long work."""
    import_modules(getattr(args, "imports", None))
    path = Path(args.demos)
    check_outputs(outputs, inputs=(path,))
    demos = load_demos(path)
    model = model_of(demos.meta.get("model"), getattr(args, "model", None), path)
    model.check(demos)
    demos.check_truth(model.n_states, model.n_actions)
    if plot_check is not None:
        if model.env.coords is None:
            raise ModelError(f"--plot needs an environment with (row, col) coordinates; "
                             f"{label(model.env)} has none")
        plot_check(model)
    true = true_policy(demos.meta, model)
    true_ll = None if true is None else true_log_likelihood(model, demos, true)
    visited = demos.visited(model.n_states) if demos.states is not None else None
    goal = _goal(demos.meta, path) if plot_check is not None else None
    return Job(path, model, demos, true, true_ll, visited, goal)

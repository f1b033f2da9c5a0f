"""Plain-text summary tables and the JSON record of a fit (written by
:func:`inference.results.save_fit`, read back by :func:`inference.results.load_fit`)."""

from __future__ import annotations

import math
import sys
from typing import Any, TextIO

import torch

from inference.em import EMResult
from inference.metrics import policy_accuracy
from inference.results import save_fit
from models.demonstrations import Demonstrations
from models.recognition import PolicyRecognition

__all__ = ["accuracy_rows", "format_table", "print_table", "summary_rows", "write_fit"]


def format_table(rows: list[tuple[str, str]], title: str | None = None) -> str:
    """Two aligned columns (label, value) under an optional title and a rule."""
    width = max((len(label) for label, _ in rows), default=0)
    lines = [f"{label:<{width}}  {value}" for label, value in rows]
    rule = "-" * max([len(line) for line in lines] + [len(title or "")])
    head = [title, rule] if title else [rule]
    return "\n".join(head + lines + [rule])


def print_table(rows: list[tuple[str, str]], title: str | None = None,
                file: TextIO | None = None) -> None:
    """Print :func:`format_table` to ``file`` (default stdout)."""
    print(format_table(rows, title), file=file or sys.stdout, flush=True)


def _accuracy(fitted, true, mask=None) -> str:
    if mask is None:
        mask = torch.ones(len(true), dtype=torch.bool)
    n = int(mask.sum())
    if n == 0:
        return "n/a (no such states)"
    acc = policy_accuracy(fitted, true, mask)
    hits = round(acc * n)
    return f"{acc:.3f}  ({hits}/{n})"


def accuracy_rows(fitted, true, visited=None) -> list[tuple[str, str]]:
    """Rows of accuracy on all states and, given a visited mask (S,), on visited / unvisited."""
    rows = [("accuracy, all states", _accuracy(fitted, true))]
    if visited is not None:
        rows += [("accuracy, visited states", _accuracy(fitted, true, visited)),
                 ("accuracy, unvisited states", _accuracy(fitted, true, ~visited))]
    return rows


def summary_rows(model: PolicyRecognition, demos: Demonstrations, result: EMResult,
                 true_policy=None, true_log_likelihood: float | None = None
                 ) -> list[tuple[str, str]]:
    """The rows of a fit's summary table.

    Log-likelihoods of the fit (and of ``true_policy`` if given: ``true_log_likelihood``, or
    computed here), accuracies when the true policy is known (on visited / unvisited states too
    when ``demos`` carries true states), EM iterations, restarts and wall time.
    """
    rows = [("log-likelihood, fit", f"{result.log_likelihood:.3f}")]
    if true_policy is not None:
        true_ll = true_log_likelihood
        if true_ll is None:
            true_ll = float(model.log_likelihood(demos, true_policy).sum())
        rows.append(("log-likelihood, true policy", f"{true_ll:.3f}" if math.isfinite(true_ll)
                     else "-inf (cannot explain the data)"))
        visited = demos.visited(model.n_states) if demos.states is not None else None
        rows += accuracy_rows(result.policy, true_policy, visited)
    iterations = f"{result.n_iter} hard"
    if result.soft_history:
        iterations += f" after {len(result.soft_history)} soft"
    iterations += " (best restart)" if result.converged else " (best restart, not converged)"
    finals = [v for v in result.restarts if math.isfinite(v)]
    restarts = f"{len(result.restarts)}"
    if len(result.restarts) > 1 and finals:
        top = max(finals)
        n_best = sum(1 for v in finals if v >= top - 1e-6 * (1 + abs(top)))
        restarts += f" ({n_best} reached the best)"
    rows += [
        ("EM iterations", iterations),
        ("restarts", restarts),
        ("wall time", f"{result.seconds:.2f} s"),
    ]
    return rows


def write_fit(path, model: PolicyRecognition, result: EMResult, prior=None, **extra: Any) -> None:
    """Write the fit's ``fit.json`` atomically with :func:`inference.results.save_fit`.

    ``extra`` entries (e.g. ``source``, ``true_policy``, ``accuracy``) are stored at the top
    level; :func:`inference.results.load_fit` reads the file back exactly.
    """
    save_fit(path, result, model, prior=prior, extra=extra)

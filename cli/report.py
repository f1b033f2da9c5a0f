"""Plain-text summary tables, the JSON record of a fit (written by :func:`inference.save`, read
back by :func:`inference.load`) and ``pgm report FILE.json``, which reads any result kind back
(an EM or MAP fit, a VB posterior, posterior samples) and prints its summary."""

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

__all__ = ["MARGINAL_ROWS", "accuracy_rows", "add_report_parser", "cmd_report", "format_table",
           "loaded_rows", "marginal_rows", "model_rows", "print_table", "summary_rows",
           "write_fit"]

#: States listed in a table of action marginals (the least certain first).
MARGINAL_ROWS = 10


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
    """Rows of accuracy on all states and, given a visited mask (S,), on visited / unvisited;
    (K, S) tables of K policies under the best label permutation (:func:`cli.common.matched`).
    An (S, A) stochastic table scores the probability it gives the true action."""
    from .common import matched

    fitted, true, visited = matched(fitted, true, visited)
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
    iterations = f"{result.n_iter}" + (" (stochastic table)" if result.stochastic else " hard")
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


def _state_name(env, s: int) -> str:
    cell = env.cell_of(s) if hasattr(env, "cell_of") else None
    return f"state {s} {tuple(cell)}" if cell is not None else f"state {s}"


def marginal_rows(marginals, model, limit: int = MARGINAL_ROWS) -> list[tuple[str, str]]:
    """Rows of (*policy_shape, A) action probabilities: the ``limit`` states whose most
    probable action is least certain, each with its (up to three) likeliest actions, then how
    many states put at least 0.99 on one action."""
    p = torch.as_tensor(marginals, dtype=torch.float64)
    A, S = model.n_actions, model.n_states
    flat = p.reshape(-1, A)
    names = list(getattr(model.env, "action_names", None) or range(A))
    top = flat.max(-1).values
    rows = []
    for i in torch.argsort(top, stable=True)[:limit].tolist():
        k, s = divmod(i, S)
        where = _state_name(model.env, s) if len(flat) == S else f"policy {k}, " \
            f"{_state_name(model.env, s)}"
        ranked = [a for a in flat[i].argsort(descending=True)[:3].tolist() if flat[i, a] >= 5e-3]
        rows.append((where, ", ".join(f"{names[a]} {float(flat[i, a]):.3f}" for a in ranked)))
    sure = int((top >= 0.99).sum())
    what = "states" if len(flat) == S else "(policy, state) pairs"
    rows.append((f"{what} with one action >= 0.99", f"{sure} of {len(flat)}"))
    return rows


def _numbers(values, digits: int = 3) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def model_rows(model) -> list[tuple[str, str]]:
    """Rows of what a fitted model learned beside the policy: mixture weights, the switch
    matrix of a switching policy, the dynamics parameters."""
    d = model.describe()
    rows = []
    if d.get("kind") == "mixture":
        rows.append(("mixture weights", _numbers(d["weights"])))
    if d.get("kind") == "switching":
        rows.append(("switch matrix rows", "; ".join(_numbers(r) for r in d["switch"])))
    if "theta" in d:
        rows.append(("dynamics theta", _numbers(d["theta"], 4)))
    return rows


def _common_rows(loaded) -> list[tuple[str, str]]:
    prior = loaded.prior
    rows = [("result kind", loaded.kind),
            ("model", str(loaded.model_description.get("kind", "policy_recognition"))),
            ("prior", "none (maximum likelihood)" if prior is None
             else str(prior.get("kind", "?")))]
    if "source" in loaded.extra:
        rows.append(("source", str(loaded.extra["source"])))
    return rows


def _kind_rows(loaded) -> list[tuple[str, str]]:
    r = loaded.result
    if loaded.kind == "em":
        shape = "x".join(str(n) for n in r.policy.shape)
        what = "stochastic" if r.stochastic else "deterministic"
        rows = [("policy", f"{what}, {shape}"),
                ("log-likelihood", f"{r.log_likelihood:.3f}"),
                ("log posterior", f"{r.log_posterior:.3f}"),
                ("EM iterations", f"{r.n_iter}" + ("" if r.converged else " (not converged)")),
                ("restarts", f"{len(r.restarts)}")]
        if "partial" in loaded.extra:
            rows.append(("partial", _json_text(loaded.extra["partial"])))
        return rows
    if loaded.kind == "vb":
        return [("ELBO (<= log evidence)", f"{r.elbo:.3f}"),
                ("VB iterations", f"{r.n_iter}" + ("" if r.converged else " (not converged)"))]
    if loaded.kind == "samples":
        d = r.summary()
        return [("sampler", f"{d['method']}, {d['chains']} chains x {d['draws']} draws"),
                ("max R-hat / min ESS", f"{d['max_rhat']:.3f} / {d['min_ess']:.0f}")]
    return []


def _json_text(value) -> str:
    import json

    return json.dumps(value)[:80]


def loaded_rows(loaded) -> list[tuple[str, str]]:
    """The summary rows of a result read by :func:`inference.load`: its kind, model and prior,
    the kind's own numbers, what the model learned, the stored accuracies."""
    rows = _common_rows(loaded) + _kind_rows(loaded) + model_rows(loaded.model())
    for key, value in (loaded.extra.get("accuracy") or {}).items():
        if isinstance(value, int | float) and math.isfinite(value):
            rows.append((f"accuracy, {key} states", f"{value:.3f}"))
    seconds = getattr(loaded.result, "seconds", None)
    if seconds is not None:
        rows.append(("wall time", f"{seconds:.2f} s"))
    return rows


def _marginals(loaded):
    """The (*shape, A) action probabilities of a result, or None for a deterministic fit."""
    r = loaded.result
    if loaded.kind == "samples":
        return r.action_marginals
    if loaded.kind == "vb" or (loaded.kind == "em" and r.stochastic):
        return r.policy
    return None


def cmd_report(args) -> int:
    """Print the summary of a result file (any kind) written by ``pgm fit`` or ``pgm sample``."""
    import inference
    from pgm.errors import ModelError

    from .common import import_modules, with_import_hint

    import_modules(args.imports)
    try:
        loaded = inference.load(args.result)
    except ModelError as exc:
        raise with_import_hint(exc) from exc
    print_table(loaded_rows(loaded), title=f"{args.result}")
    marginals = _marginals(loaded)
    if marginals is not None:
        print_table(marginal_rows(marginals, loaded.model(), args.states),
                    title="action probabilities, least certain states first")
    return 0


def add_report_parser(sub, common):
    """The ``report`` subcommand's parser."""
    from .args import bounded_int

    rep = sub.add_parser("report", parents=[common], help="summarise a result file",
                         description="Read a result file written by `pgm fit` or `pgm sample` "
                         "(any kind: em, vb, samples), validate it and print its summary.")
    rep.add_argument("result", help="result file (.json)")
    rep.add_argument("--states", type=bounded_int(1, 10**4), default=MARGINAL_ROWS,
                     help=f"states listed in the table of action probabilities (default "
                          f"{MARGINAL_ROWS})")
    from .common import add_import_argument

    add_import_argument(rep)
    rep.set_defaults(func=cmd_report, check=None, parser=rep)
    return rep

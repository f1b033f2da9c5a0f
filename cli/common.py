"""What the ``pgm`` commands share: console output, output checks, data loading, the true
policy of simulated data, titles and accuracy columns."""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import sys
from pathlib import Path

import torch

from pgm.errors import ImpossibleData, ModelError
from pgm.files import check_output, same_file

__all__ = ["PROG", "Console", "accuracies", "add_import_argument", "check_outputs",
           "import_modules", "label", "load_demos",
           "match_labels", "matched", "title", "true_log_likelihood", "true_policy", "warn",
           "wrote"]

PROG = "pgm"


class Console:
    """Chatter on stdout unless ``--quiet``; results always."""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def say(self, *parts) -> None:
        if not self.quiet:
            print(*parts, flush=True)


def warn(message: str) -> None:
    """One ``pgm: warning: ...`` line on stderr."""
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def check_outputs(outputs: dict[str, tuple[str | os.PathLike | None, tuple[str, ...]]],
                  inputs: tuple = ()) -> None:
    """Check before any work that each output (option -> (path or None, suffixes)) can be
    written, is none of the ``inputs`` and that no two outputs are the same file."""
    given = {opt: Path(p) for opt, (p, _) in outputs.items() if p is not None}
    for opt, (path, suffixes) in outputs.items():
        if path is not None:
            check_output(path, suffixes, what=opt, inputs=[i for i in inputs if i is not None])
    names = list(given)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if same_file(given[a], given[b]):
                raise ModelError(f"{a} and {b} are the same file ({given[a]}); one would "
                                 f"overwrite the other")


def wrote(path: str | os.PathLike) -> str:
    """"wrote PATH", saying so when PATH is a symbolic link (its target was written)."""
    path = Path(path)
    if path.is_symlink():
        return f"wrote {path} (a symbolic link: its target {path.resolve()} was written)"
    return f"wrote {path}"


def add_import_argument(parser) -> None:
    """``--import MODULE``: modules that register classes of your own (models.registry)."""
    parser.add_argument("--import", dest="imports", action="append", metavar="MODULE",
                        help="import this module (a dotted name on the Python path or in the "
                             "current directory, or a .py file) first, so that the "
                             "observation models, priors and models it registers with "
                             "models.registry can be named by the files (repeatable)")


_DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", re.ASCII)


def _import_file(path: Path):
    if not path.is_file():
        raise ModelError(f"--import {path}: no such Python file")
    name = f"pgm_import_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise


def import_modules(names) -> None:
    """Import each ``--import`` module (named on the command line, never by a data file);
    any failure is a ModelError naming it."""
    for name in names or ():
        try:
            if name.endswith(".py"):
                _import_file(Path(name))
                continue
            if not _DOTTED.fullmatch(name):
                raise ModelError(f"--import {name!r:.60}: expected a module name such as "
                                 f"my_sensors or a .py file")
            if "" not in sys.path and os.getcwd() not in sys.path:
                sys.path.append(os.getcwd())  # the `pgm` script's path lacks it
            importlib.import_module(name)
        except ModelError:
            raise
        except Exception as exc:  # the user's module failed: say which and why
            raise ModelError(f"--import {name}: {type(exc).__name__}: {exc}") from exc


#: What the registry's message about an unregistered kind gains on the command line.
IMPORT_HINT = ("; give the module that registers it with --import MODULE (or a .py file)")


def with_import_hint(exc: ModelError) -> ModelError:
    """``exc`` with :data:`IMPORT_HINT` when it names an unregistered kind."""
    if "registered kinds" in str(exc):
        return ModelError(f"{exc}{IMPORT_HINT}")
    return exc


def load_demos(path: Path):
    """Demonstrations from ``path``; file-format problems are ModelErrors."""
    from models import Demonstrations

    if path.is_dir():
        raise ModelError(f"{path} is a directory, not a demonstrations file (.npz or .csv)")
    return Demonstrations.load(path)


def _actions(values, where: str, n_states: int, n_actions: int) -> list[int]:
    """``values`` checked as a list of ``n_states`` integer actions in ``0..n_actions-1``."""
    if not isinstance(values, list) or len(values) != n_states:
        raise ModelError(f"{where} must be a list of {n_states} integer actions (one per "
                         f"state), got {json.dumps(values)[:60]}")
    for s, a in enumerate(values):
        if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < n_actions:
            raise ModelError(f"{where}[{s}] = {json.dumps(a)[:30]} is not an action of the "
                             f"model (an integer in 0..{n_actions - 1})")
    return values


def true_policy(meta: dict, model) -> torch.Tensor | None:
    """meta["true_policy"] as an int64 tensor of ``model.policy_shape`` ((S,), or (K, S) for a
    model of K policies), or None; ModelError naming it when it is not a list of integer
    actions of that shape. One (S,) policy for a model of K policies is not comparable: a
    warning, and None."""
    policy = meta.get("true_policy")
    if policy is None:
        return None
    where, S, A = "meta['true_policy']", model.n_states, model.n_actions
    K = getattr(model, "n_policies", 1)
    if K == 1:
        return torch.tensor(_actions(policy, where, S, A), dtype=torch.long)
    if isinstance(policy, list) and len(policy) == S and \
            not any(isinstance(row, list) for row in policy):
        _actions(policy, where, S, A)
        warn(f"{where} is one policy, but the model has {K}; accuracy is not reported")
        return None
    if not isinstance(policy, list) or len(policy) != K:
        raise ModelError(f"{where} must be a list of {K} policies (one per policy of the "
                         f"model), each a list of {S} actions, got {json.dumps(policy)[:60]}")
    return torch.tensor([_actions(row, f"{where}[{k}]", S, A) for k, row in enumerate(policy)],
                        dtype=torch.long)


def true_log_likelihood(model, demos, policy) -> float:
    """The log-likelihood of the data under the true policy: -inf, with a warning, when the
    true policy cannot explain them."""
    try:
        return float(model.log_likelihood(demos, policy).sum())
    except ImpossibleData as exc:
        warn(f"meta['true_policy'] cannot explain these data ({exc}); its log-likelihood is "
             f"-inf")
        return -float("inf")


def accuracies(fitted, true, visited) -> dict:
    """Accuracy of ``fitted`` against ``true`` on all, visited and unvisited states (for K
    policies under the best label permutation, :func:`matched`)."""
    from inference.metrics import policy_accuracy

    fitted, true, visited = matched(fitted, true, visited)
    acc = {"all": policy_accuracy(fitted, true)}
    if visited is not None:
        acc["visited"] = policy_accuracy(fitted, true, visited)
        acc["unvisited"] = policy_accuracy(fitted, true, ~visited)
    return acc


def matched(fitted, true, visited=None):
    """(fitted, true, visited) comparable state by state: unchanged for (S,) tables; for (K, S)
    tables of K policies flattened to K S entries, the fitted policies reordered by
    :func:`match_labels` (EM recovers policies up to their labels) and the (S,) ``visited``
    mask repeated for each policy."""
    K = 1 if torch.as_tensor(true).dim() == 1 else len(true)
    fitted, true = match_labels(fitted, true)
    if visited is not None and K > 1:
        visited = visited.repeat(K)
    return fitted, true, visited


#: Most policies whose label permutations :func:`match_labels` tries (8! = 40320).
MAX_MATCHED = 8


def match_labels(fitted, true) -> tuple[torch.Tensor, torch.Tensor]:
    """(fitted, true) as one (K S,) (or (K S, A)) table each, the fitted policies reordered by
    the permutation of their labels with the most states equal to the truth; (S,) tables are
    returned as they are. ModelError above :data:`MAX_MATCHED` policies."""
    from itertools import permutations

    fitted, true = torch.as_tensor(fitted), torch.as_tensor(true)
    if true.dim() == 1:
        return fitted, true
    K = true.shape[0]
    if K > MAX_MATCHED:
        raise ModelError(f"matching the labels of {K} policies tries {K}! orderings; at most "
                         f"{MAX_MATCHED} policies are matched")
    hard = fitted.argmax(-1) if fitted.is_floating_point() else fitted
    best = max(permutations(range(K)),
               key=lambda p: int((hard[list(p)] == true).sum()))
    fitted = fitted[list(best)]
    return fitted.reshape(-1, *fitted.shape[2:]), true.reshape(-1)


def label(env) -> str:
    """A short name of an environment for messages."""
    return env.name or repr(env)


def title(model, demos, method: str = "EM fit") -> str:
    """The title of a fit's summary table."""
    lengths = demos.lengths
    steps = (f"{int(lengths[0])} steps" if bool((lengths == lengths[0]).all())
             else f"{int(lengths.min())}..{int(lengths.max())} steps")
    return (f"{method}: {label(model.env)}, {model.n_states} states, {model.n_actions} actions, "
            f"{len(demos)} trajectories x {steps}")
